"""Fill, carry and dump events from the payload estimate and the implement motion; one record
per bucket. The same per-sample code runs in ``loadtwin serve`` (stream) and in
``loadtwin buckets`` (a log, sample by sample): batch = stream by construction.

The detector (:class:`BucketTracker`) sees, per sample, only what the service has: the time, the
estimator's per-sample payload ``payload_mass`` with its sigma and validity, and the arm and
implement angle readings. Its states:

``empty``
    The bucket is empty. A **fill** is detected when the per-sample estimate stays above
    ``fill_kg`` for ``fill_dwell_s``: a bucket record opens at the first sample above.
``filling``
    The load is still coming in (the bucket curling, the estimate rising). The **weighing
    window** opens when the implement has been quiet (``|θ̇4| < quiet_rate``) for
    ``settle_s``.
``loaded``
    Samples go into the window: all valid ones, and apart the *steady* ones (arm and implement
    both quiet: a carry hold). The window closes at the first sign of a dump: the implement
    tipping (``θ̇4 < -tip_rate``) or the estimate falling below ``dump_fraction`` of the
    window's mean.
``dumping``
    A **dump** is confirmed when the estimate stays below ``dump_fraction`` of the bucket
    weight (or below ``fill_kg``) for ``dump_dwell_s``: the bucket record closes, the state
    is ``empty`` again. If the estimate comes back without a dump (a jerk), the window
    reopens and the record is flagged ``interrupted``.

The bucket's **weight** is the mean of its steady window samples when they span at least
``min_weigh_s`` (method ``hold``), else the mean of all its window samples when they do
(method ``lift``: dynamic samples while the arm moves), else of whatever the window has
(method ``dynamic``, flagged ``short``). Its sigma combines the spread and the estimator's own
sigma, each divided by the square root of the number of independent samples
``T / corr_s`` (``corr_s`` is the correlation time of the estimator's per-sample error:
*assumed* 0.25 s, the order of its state filter's delay).

The **payload shown** never mixes two loads: after every event its average restarts. Until the
restarted window spans ``min_show_s``, it is an exponential average (time constant
``show_tau_s``) of the per-sample estimate, started at the event; then the window's mean.
Nor does it show an old load as the present one: once the estimate has not been valid for
``stale_s`` (a gap in the stream, a channel out of range) the payload shown is unknown (NaN)
until it is valid again, since a bucket may have been dumped or filled in the meantime. The
bucket's record keeps its weighing (and its ``invalid`` flag if the gap took too much of its
window).

Flags of a bucket record: ``short`` (window shorter than ``min_weigh_s``), ``unsettled`` (the
window's spread exceeds ``max_spread_sigma`` times the estimator's sigma: the bucket never
settled), ``interrupted`` (the estimate fell mid-carry and came back: a jerk), ``dump_in_lift``
(the dump came while the arm was still lifting, without the implement tipping),
``fill_in_lift`` (the load appeared while the arm was lifting: a jerk, or a load counted
twice), ``invalid``
(more than ``max_invalid_fraction`` of the window's samples were not valid estimates).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

__all__ = [
    "BUCKET_FLAGS",
    "EVENT_CODES",
    "BucketRecord",
    "BucketTracker",
    "WeighState",
    "WeighingConfig",
    "ZeroRefusedError",
]

State = Literal["empty", "filling", "loaded", "dumping"]

BUCKET_FLAGS: tuple[str, ...] = (
    "short",
    "unsettled",
    "interrupted",
    "dump_in_lift",
    "fill_in_lift",
    "invalid",
)
"""Quality flags a :class:`BucketRecord` may carry (module docstring)."""


EVENT_CODES: dict[str, int] = {"fill": 1, "weigh": 2, "tip": 3, "drop": 3, "resume": 4, "dump": 5}
"""Event codes in the result packet's ``event`` field (0: none)."""


class ZeroRefusedError(ValueError):
    """A zero (tare) that would make the scale wrong: a load in the bucket, no still empty
    reading, or a drift beyond the fill threshold."""


@dataclass(frozen=True)
class WeighingConfig:
    """Thresholds of the bucket detector (module docstring).

    Attributes:
        full_scale: The scale's full scale [kg] (the loader's rated payload).
        fill_kg: A fill is an estimate above this [kg]; None: 5 % of ``full_scale``.
        fill_dwell_s: How long the estimate must stay above ``fill_kg`` [s].
        dump_fraction: A dump is an estimate below this fraction of the bucket weight [-].
        dump_dwell_s: How long it must stay there [s].
        quiet_rate: Implement or arm rate below which it counts as still [rad/s].
        tip_rate: Implement rate (negative: tipping) that closes the window [rad/s].
        lift_rate: Arm rate above which the arm is lifting [rad/s].
        lift_span: Arm rise after the fill before a hold counts as steady [rad] (the bucket
            out of the pile, the load settled).
        settle_s: Quiet implement time after a fill before the window opens [s].
        min_weigh_s: Window length for a weighed bucket (hold or lift) [s].
        max_spread_sigma: Window spread beyond this times the estimator sigma: unsettled.
        max_invalid_fraction: More invalid samples than this in the window: invalid.
        corr_s: Correlation time of the per-sample estimate's error [s] (*assumed*).
        rate_tau_s: Time constant of the angle-rate filter [s].
        show_tau_s: Time constant of the shown payload just after an event [s].
        min_show_s: Window length after which the shown payload is the window mean [s].
        min_empty_s: Still, empty time that makes an empty reading, shown just after the next
            dump until a new one is taken [s].
        stale_s: How long after the last valid estimate the payload is still shown [s]; then
            it is unknown (NaN) until the estimate is valid again. Not valid: a gap in the
            stream, a channel out of range; the bucket may have been dumped or filled in the
            meantime (in a gap of the stream the angles do not show it either). The
            :class:`~loadtwin.realtime.pipeline.AssessmentPipeline` sets it to its ``hold_s``
            (the stability numbers use the last valid payload as long), so that the payload
            and the status go unknown together.
    """

    full_scale: float
    fill_kg: float | None = None
    fill_dwell_s: float = 0.25
    dump_fraction: float = 0.5
    dump_dwell_s: float = 0.15
    quiet_rate: float = 0.05
    tip_rate: float = 0.2
    lift_rate: float = 0.03
    lift_span: float = 0.1
    settle_s: float = 0.5
    min_weigh_s: float = 1.0
    max_spread_sigma: float = 3.0
    max_invalid_fraction: float = 0.2
    corr_s: float = 0.25
    rate_tau_s: float = 0.1
    show_tau_s: float = 0.15
    min_show_s: float = 1.0
    min_empty_s: float = 0.5
    stale_s: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.full_scale) and self.full_scale > 0):
            raise ValueError(f"full_scale must be a positive mass [kg], got {self.full_scale}")
        if self.fill_kg is not None and not (0 < self.fill_kg < self.full_scale):
            raise ValueError(f"fill_kg must be in (0, full_scale), got {self.fill_kg}")
        if not 0 < self.dump_fraction < 1:
            raise ValueError(f"dump_fraction must be in (0, 1), got {self.dump_fraction}")
        for name in (
            "fill_dwell_s",
            "dump_dwell_s",
            "settle_s",
            "min_weigh_s",
            "corr_s",
            "stale_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be >= 0 [s], got {v}")
        for name in ("rate_tau_s", "show_tau_s", "min_show_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0 [s], got {v}")

    @property
    def fill_threshold(self) -> float:
        """The fill threshold [kg]."""
        return self.fill_kg if self.fill_kg is not None else 0.05 * self.full_scale


@dataclass
class BucketRecord:
    """One bucket: when, how much, how it was weighed.

    Attributes:
        index: Bucket number in the run (from 1).
        t_start, t_end: Fill detected, dump confirmed [s] (``t_end`` NaN while open).
        weight_kg, sigma_kg: The weight and its standard uncertainty [kg].
        method: ``hold`` (steady carry), ``lift`` (dynamic samples while lifting) or
            ``dynamic`` (too short a window).
        flags: Quality flags (:data:`BUCKET_FLAGS`); an empty list is a clean weighing.
        window_s: Length of the samples the weight comes from [s].
        t_weigh_start, t_weigh_end: The weighing window [s].
    """

    index: int
    t_start: float
    t_end: float = math.nan
    weight_kg: float = math.nan
    sigma_kg: float = math.nan
    method: str = "dynamic"
    flags: list[str] = field(default_factory=list)
    window_s: float = 0.0
    t_weigh_start: float = math.nan
    t_weigh_end: float = math.nan

    @property
    def ok(self) -> bool:
        """Weighed without a flag."""
        return not self.flags

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready (NaN as None)."""
        d = asdict(self)
        return {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()
        }


@dataclass(frozen=True)
class WeighState:
    """The detector's output for one sample.

    Attributes:
        state: ``empty``, ``filling``, ``loaded`` or ``dumping``.
        shown_kg, shown_sigma_kg: The payload to show [kg] (its average restarts at every
            event; module docstring).
        steady: The sample is steady (arm and implement still) in an open window.
        bucket: The open bucket (a snapshot with its running weight), or None when empty.
        closed: The bucket record closed at this sample, or None.
        event: ``fill``, ``weigh`` (window opened), ``tip`` or ``drop`` (window closed: the
            implement tipping or the estimate falling), ``resume`` (no dump after all),
            ``dump`` or ``""``.
    """

    state: State
    shown_kg: float
    shown_sigma_kg: float
    steady: bool
    bucket: BucketRecord | None
    closed: BucketRecord | None
    event: str


class _Window:
    """Running sums of a weighing window (plain floats: the stream's cost per sample)."""

    __slots__ = ("dt", "inv", "n", "s", "sig2", "ss", "t0", "t1")

    def __init__(self) -> None:
        self.n = 0
        self.s = self.ss = self.sig2 = 0.0
        self.dt = 0.0
        self.inv = 0
        self.t0 = self.t1 = math.nan

    def add(self, t: float, m: float, sigma: float, dt: float) -> None:
        if self.n == 0:
            self.t0 = t
        self.t1 = t
        self.n += 1
        self.s += m
        self.ss += m * m
        self.sig2 += sigma * sigma if math.isfinite(sigma) else 0.0
        self.dt += dt

    @property
    def mean(self) -> float:
        return self.s / self.n if self.n else math.nan

    @property
    def sd(self) -> float:
        if self.n < 2:
            return math.nan
        mu = self.s / self.n
        return math.sqrt(max(self.ss / self.n - mu * mu, 0.0))

    def sigma(self, corr_s: float) -> float:
        """Uncertainty of the mean [kg]: spread and estimator sigma over √(T/corr_s)."""
        if self.n == 0:
            return math.nan
        n_eff = max(1.0, self.dt / corr_s) if corr_s > 0 else float(self.n)
        sd = self.sd if self.n >= 2 else 0.0
        sig = math.sqrt(self.sig2 / self.n)
        return math.sqrt(sd * sd + sig * sig) / math.sqrt(n_eff)


class BucketTracker:
    """Streaming bucket detector (module docstring); one instance per stream.

    Args:
        config: The thresholds.

    Attributes:
        buckets: Every closed bucket record, oldest first.
    """

    def __init__(self, config: WeighingConfig) -> None:
        self.config = config
        self.buckets: list[BucketRecord] = []
        self.tare_kg = 0.0
        self._armed = True
        self._show = _Window()
        self._empty: tuple[float, float] | None = None  # the last empty reading (kg, sigma)
        self.reset()

    def zero(self) -> float:
        """Tare: the current empty reading becomes zero for every later sample (a scale's
        zero key). Returns the tare [kg].

        Raises:
            ZeroRefusedError: A load is in the bucket (``state`` not ``empty``), or no empty
                reading standing still of ``min_show_s`` since the last event.
        """
        if self.state != "empty":
            raise ZeroRefusedError(
                f"zero refused: the bucket is {self.state} (dump the load first)"
            )
        sh = self._show
        if not (self._armed and sh.dt >= self.config.min_show_s):
            raise ZeroRefusedError(
                f"zero refused: needs {self.config.min_show_s:g} s of empty bucket standing "
                f"still (have {sh.dt:.2f} s)"
            )
        if abs(sh.mean) > self.config.fill_threshold:
            raise ZeroRefusedError(
                f"zero refused: the empty reading {sh.mean:.0f} kg is beyond the fill "
                f"threshold {self.config.fill_threshold:.0f} kg (recalibrate instead)"
            )
        self.tare_kg += sh.mean
        self._show = _Window()
        self._empty = (0.0, sh.sigma(self.config.corr_s))
        self._ema = math.nan
        return self.tare_kg

    def reset(self) -> None:
        """Forget the current state (a source restart); closed buckets are kept."""
        self.state: State = "empty"
        self._t_prev = math.nan
        self._f = [math.nan, math.nan]  # filtered arm, implement angle [rad]
        self._w = [0.0, 0.0]  # their rates [rad/s]
        self._w_arm = self._w_imp = 0.0
        self._above_since = math.nan
        self._below_since = math.nan
        self._quiet_since = math.nan
        self._open: BucketRecord | None = None
        self._all = _Window()  # the weighing window, every valid sample
        self._steady = _Window()  # its steady samples
        self._invalid = 0
        self._show = _Window()  # the shown payload's window (restarts at every event)
        self._ema = math.nan
        self._ema_sigma = math.nan
        self._t_good = math.nan  # the last valid estimate [s]
        self._armed = True
        self._interrupted = self._tipped = self._lifted = False
        self._imp_weigh = math.nan
        self._arm_fill = math.nan
        self._empty = None
        self._empty_next: tuple[float, float] | None = None

    @property
    def open_bucket(self) -> BucketRecord | None:
        """The bucket being weighed, or None."""
        return self._open

    def loaded(self) -> bool:
        """A load is in the bucket (what a zero must refuse)."""
        return self.state != "empty"

    # ----------------------------------------------------------------------------- stream
    def update(
        self,
        t: float,
        mass: float,
        sigma: float,
        valid: bool,
        arm_angle: float,
        implement_angle: float,
    ) -> WeighState:
        """One sample: time [s], per-sample payload estimate and sigma [kg], its validity,
        arm and implement angle readings [rad] → :class:`WeighState`."""
        cfg = self.config
        dt = t - self._t_prev if math.isfinite(self._t_prev) else 0.0
        if dt < 0:  # the source restarted
            self.reset()
            dt = 0.0
        self._rates(t, dt, arm_angle, implement_angle)
        mass -= self.tare_kg
        good = valid and math.isfinite(mass)
        fill = cfg.fill_threshold
        w_imp, w_arm = self._w_imp, self._w_arm
        quiet_imp = abs(w_imp) < cfg.quiet_rate
        event = ""
        closed: BucketRecord | None = None
        steady = False
        state = self.state

        if state == "empty":
            if good and mass > fill:
                if not math.isfinite(self._above_since):
                    self._above_since = t
                    sh = self._show  # the empty reading up to here (not the fill's ramp)
                    if sh.dt >= cfg.min_empty_s:
                        self._empty_next = (sh.mean, sh.sigma(cfg.corr_s))
                if t - self._above_since >= cfg.fill_dwell_s:
                    self._open = BucketRecord(
                        index=len(self.buckets) + 1, t_start=self._above_since
                    )
                    if w_arm > cfg.lift_rate:  # a load appearing while the arm lifts: a jerk
                        self._open.flags.append("fill_in_lift")
                    self.state = "filling"
                    self._arm_fill = self._f[0]
                    self._quiet_since = t if quiet_imp else math.nan
                    event = "fill"
            else:
                self._above_since = math.nan
        elif state == "filling":
            if good and mass < fill:  # emptied (or a transient) before it settled
                if self._stayed_low(t):
                    closed, event = self._close(t, w_arm, w_imp), "dump"
            else:
                self._below_since = math.nan
                if quiet_imp:
                    if not math.isfinite(self._quiet_since):
                        self._quiet_since = t
                    if t - self._quiet_since >= cfg.settle_s:
                        self.state, event = "loaded", "weigh"
                else:
                    self._quiet_since = math.nan
        elif state == "loaded":
            ref = self._all.mean
            low = good and math.isfinite(ref) and mass < cfg.dump_fraction * ref
            if w_imp < -cfg.tip_rate or low:
                self.state, self._below_since = "dumping", (t if low else math.nan)
                event = "tip" if not low else "drop"
            elif good:
                self._all.add(t, mass, sigma, dt)
                self._imp_weigh = implement_angle
                if not self._lifted and self._f[0] > self._arm_fill + cfg.lift_span:
                    self._lifted = True  # out of the pile: a hold from here on weighs
                steady = self._lifted and quiet_imp and abs(w_arm) < cfg.quiet_rate
                if steady:
                    self._steady.add(t, mass, sigma, dt)
            else:
                self._invalid += 1
        elif state == "dumping":
            ref = self._all.mean if self._all.n else math.nan
            low = good and ((math.isfinite(ref) and mass < cfg.dump_fraction * ref) or mass < fill)
            if low:
                if self._stayed_low(t):
                    closed, event = self._close(t, w_arm, w_imp), "dump"
            else:
                self._below_since = math.nan
                # the load is still there: resume once the implement is back where it weighed
                back = not math.isfinite(self._imp_weigh) or (
                    implement_angle >= self._imp_weigh - 2 * cfg.quiet_rate
                )
                if good and back and w_imp > -cfg.tip_rate:
                    self.state, event = "loaded", "resume"
                    self._interrupted = True

        if w_imp < -cfg.tip_rate and self._open is not None:
            self._tipped = True
        if event == "fill" and self._empty_next is not None:
            self._empty, self._empty_next = self._empty_next, None
        if event in ("fill", "weigh", "dump"):
            self._restart_show(armed=event != "dump")
        if good:
            self._t_good = t
            if not self._armed and mass < fill:
                self._armed = True  # after a dump: the empty reading starts here
            a = 1.0 - math.exp(-dt / cfg.show_tau_s) if dt > 0 else 1.0
            self._ema = mass if not math.isfinite(self._ema) else self._ema + a * (mass - self._ema)
            self._ema_sigma = sigma
            still = quiet_imp and abs(w_arm) < cfg.quiet_rate
            if self._armed and still and self.state in ("empty", "filling"):
                self._show.add(t, mass, sigma, dt)  # an empty reading is taken standing still
        snap = self._snapshot() if self._open is not None else None
        if not t - self._t_good <= cfg.stale_s:  # no valid estimate lately: unknown
            shown, shown_sigma = math.nan, math.nan
        elif self.state == "loaded" and snap is not None and snap.window_s >= cfg.min_show_s:
            shown, shown_sigma = snap.weight_kg, snap.sigma_kg
        elif self.state == "empty" and self._show.dt >= cfg.min_show_s:
            shown, shown_sigma = self._show.mean, self._show.sigma(cfg.corr_s)
        elif self.state == "empty" and self._empty is not None:
            shown, shown_sigma = self._empty  # just dumped: the scale's last empty reading
        else:
            shown, shown_sigma = self._ema, self._ema_sigma
        return WeighState(self.state, shown, shown_sigma, steady, snap, closed, event)

    # ---------------------------------------------------------------------------- helpers
    def _rates(self, t: float, dt: float, arm: float, imp: float) -> None:
        """Arm and implement rates [rad/s]: each angle through a first-order filter, its
        derivative through a second one (both ``rate_tau_s``): sensor noise differentiated
        over one sample would swamp the motion."""
        self._t_prev = t
        a = 1.0 - math.exp(-dt / self.config.rate_tau_s) if dt > 0 else 0.0
        for k, x in ((0, arm), (1, imp)):
            if not math.isfinite(x):
                continue
            f = self._f[k]
            if not math.isfinite(f):
                self._f[k] = x
                continue
            f_new = f + a * (x - f)
            self._f[k] = f_new
            self._w[k] += a * ((f_new - f) / dt - self._w[k])
        self._w_arm, self._w_imp = self._w

    def _stayed_low(self, t: float) -> bool:
        """The estimate is low at ``t``: True once it has been for ``dump_dwell_s``."""
        if not math.isfinite(self._below_since):
            self._below_since = t
        return t - self._below_since >= self.config.dump_dwell_s

    def _close(self, t: float, w_arm: float, w_imp: float) -> BucketRecord:
        cfg = self.config
        rec = self._snapshot()
        rec.t_end = t
        if w_arm > cfg.lift_rate or not self._tipped:  # a real dump tips the implement
            rec.flags.append("dump_in_lift")
        self.buckets.append(rec)
        self._open = None
        self.state = "empty"
        self._all, self._steady = _Window(), _Window()
        self._invalid = 0
        self._interrupted = self._tipped = self._lifted = False
        self._imp_weigh = math.nan
        self._above_since = self._below_since = self._quiet_since = math.nan
        return rec

    def _restart_show(self, *, armed: bool = True) -> None:
        self._show = _Window()
        self._ema = math.nan
        self._armed = armed

    def _snapshot(self) -> BucketRecord:
        """The open bucket with its weight so far."""
        cfg = self.config
        assert self._open is not None
        rec = BucketRecord(index=self._open.index, t_start=self._open.t_start)
        win, method = self._all, "dynamic"
        if self._steady.dt >= cfg.min_weigh_s:
            win, method = self._steady, "hold"
        elif self._all.dt >= cfg.min_weigh_s:
            method = "lift"
        rec.method = method
        rec.weight_kg = win.mean
        rec.sigma_kg = win.sigma(cfg.corr_s)
        rec.window_s = win.dt
        rec.t_weigh_start, rec.t_weigh_end = win.t0, win.t1
        flags = [f for f in self._open.flags if f == "fill_in_lift"]
        if self._all.dt < cfg.min_weigh_s:
            flags.append("short")
        sig = math.sqrt(win.sig2 / win.n) if win.n else math.nan
        if win.n >= 2 and math.isfinite(sig) and sig > 0 and win.sd > cfg.max_spread_sigma * sig:
            flags.append("unsettled")
        if self._interrupted:
            flags.append("interrupted")
        n_all = self._all.n + self._invalid
        if n_all and self._invalid / n_all > cfg.max_invalid_fraction:
            flags.append("invalid")
        rec.flags = flags
        return rec
