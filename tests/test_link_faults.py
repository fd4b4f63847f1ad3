"""The link under faults: one test per row of issue 15's "Why", measured on the result packets.

The real pipeline (the dynamic estimator calibrated on a 30 s twin run, the stability
assessment) is fed through :func:`loadtwin.realtime.faults.inject` / ``feed`` (deterministic,
a simulated receiver clock) with the twin's ``tuerlinckx2025`` run (475 kg, 12 s at 1 kHz);
the "before" figures use the service configured as it was (no reordering, no bridging, no lag
limit, any sender, every forward jump followed). Each test prints its figures (``-s``).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from loadtwin.io.schema import SENSOR_NAMES
from loadtwin.machine import load_machine
from loadtwin.realtime.faults import GENUINE, SPOOFER, Arrival, FaultPlan, feed, inject
from loadtwin.realtime.link import LinkConfig, SourceGate, sign
from loadtwin.realtime.packets import Fault, ResultPacket, Status, encode_sensor
from loadtwin.realtime.pipeline import AssessmentPipeline
from loadtwin.realtime.service import Service, ServiceUpdate
from loadtwin.realtime.stream import SequenceTracker, StuckDetector

pytest.importorskip("mujoco")

MACHINE = load_machine()
TRUE_KG = 475.0
SETTLE_T = 2.0  # [s] results before this are the estimator's start-up, not the link's


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    from loadtwin.estimation import make_estimator
    from loadtwin.twin import simulate

    d = tmp_path_factory.mktemp("link")
    cal = simulate("calibration", MACHINE, seed=0, duration=30.0)
    make_estimator("dynamic", MACHINE).calibrate(cal.df, 0.0).save(d / "cal.json")
    log = simulate("tuerlinckx2025", MACHINE, seed=0, duration=12.0).df
    out: dict[str, object] = {
        "cal": d / "cal.json",
        "t": log["t"].to_numpy(float),
        "vals": log[list(SENSOR_NAMES)].to_numpy(float),
    }
    out["clean"] = results(feed(new_service(out), inject(packets(out), FaultPlan())))
    return out


def pipeline(data: dict[str, object]) -> AssessmentPipeline:
    from loadtwin.estimation import load_calibration

    return AssessmentPipeline(MACHINE, load_calibration(data["cal"], MACHINE))  # type: ignore[arg-type]


def new_service(data: dict[str, object], **kw: object) -> Service:
    return Service(pipeline(data), **kw)  # type: ignore[arg-type]


def old_service(data: dict[str, object]) -> Service:
    """The service as it was on the landed main (for the "before" figures)."""
    return Service(
        pipeline(data),
        tracker=SequenceTracker(max_jump=2**31 - 1, confirm=2),
        link=LinkConfig(reorder_window=0, bridge_max=0, lag_s=1e9, max_age_s=1e9),
        gate=SourceGate(pin=False),
        stuck=None,
    )


def packets(data: dict[str, object], vals: np.ndarray | None = None) -> list[tuple[float, bytes]]:
    t = data["t"]
    v = data["vals"] if vals is None else vals
    return [(float(t[i]), encode_sensor(i, t[i], v[i])) for i in range(len(t))]  # type: ignore[arg-type,index]


def results(updates: list[ServiceUpdate]) -> list[ResultPacket]:
    return [u.result for u in updates if not u.result.is_tick]


def valid_fraction(res: list[ResultPacket], ref: list[ResultPacket], t0: float = SETTLE_T) -> float:
    """Of the samples after t0 whose result is valid in the clean run ``ref``, the fraction
    whose result (real or bridged) is valid in ``res``: what the link costs."""
    want = {r.seq for r in ref if r.t >= t0 and Fault.INVALID_ESTIMATE not in r.faults}
    got = {r.seq for r in res if Fault.INVALID_ESTIMATE not in r.faults}
    return len(want & got) / len(want)


def payload_error(res: list[ResultPacket], t0: float = SETTLE_T) -> float:
    """Mean of (payload_mass - true) over the valid results after t0 [kg]."""
    m = [r.payload_mass for r in res if r.t >= t0 and Fault.INVALID_ESTIMATE not in r.faults]
    return float(np.mean(m)) - TRUE_KG


# ------------------------------------------------------------------ loss and reordering


def test_loss_and_adjacent_swaps_cost_only_those_samples(data: dict[str, object]) -> None:
    pk = packets(data)
    clean: list[ResultPacket] = data["clean"]  # type: ignore[assignment]
    plan = FaultPlan(drop=0.01, swap=0.01, seed=1)
    svc = new_service(data)
    faulty = results(feed(svc, inject(pk, plan)))
    before = results(feed(old_service(data), inject(pk, FaultPlan(drop=0.001, seed=1))))
    f_faulty, f_before = (valid_fraction(r, clean) for r in (faulty, before))
    f_clean = sum(Fault.INVALID_ESTIMATE not in r.faults for r in clean) / len(clean)
    e_clean, e_faulty = payload_error(clean), payload_error(faulty)
    c = svc.counters()
    print(
        f"\nvalid results: clean run {f_clean:.4f} of all; of those, valid with 1 % loss + "
        f"1 % swaps {f_faulty:.4f} "
        f"(bridged {c.bridged}, reordered {c.reordered}, lost {c.lost}, late {c.late}); "
        f"before, 0.1 % loss: {f_before:.4f}\n"
        f"payload error: clean {e_clean:+.2f} kg, faulty {e_faulty:+.2f} kg"
    )
    assert f_faulty >= 0.99
    assert abs(e_faulty - e_clean) <= 1.0
    assert c.bridged >= c.lost > 0 and c.reordered > 0 and c.late == 0
    assert f_before < 0.9  # the failure this fixes: 0.1 % loss cost 1.4 s per packet
    # the bridged results are flagged and their sigma widened
    br = [r for r in faulty if r.bridged]
    assert len(br) == c.bridged and all(r.payload_sigma > 0 for r in br)


# ------------------------------------------------------------------ lag


def test_lag_is_shed_flagged_and_never_shown_ok(data: dict[str, object]) -> None:
    pk = packets(data)
    # the service needs 1.5 ms per packet for a 1 kHz stream: it falls behind
    svc = new_service(data)
    res = results(feed(svc, inject(pk, FaultPlan()), cost=1.5e-3))
    old = results(feed(old_service(data), inject(pk, FaultPlan()), cost=1.5e-3))
    ages = np.array([r.age for r in res])
    old_ages = np.array([r.age for r in old])
    old_ok_old = sum(1 for r in old if r.age > 0.2 and r.status is not Status.UNKNOWN)
    c = svc.counters()
    print(
        f"\nslow service (1.5 ms/packet at 1 kHz): max age {ages.max() * 1e3:.0f} ms, "
        f"shed {c.shed}, lagging-flagged {sum(r.lagging for r in res)}/{len(res)}; "
        f"before: max age {old_ages.max():.2f} s, {old_ok_old} results older than 0.2 s "
        "not unknown"
    )
    assert c.shed > 0
    assert ages.max() <= 0.1 + 2 * 1.5e-3  # shed at 0.1 s: never further behind
    for r in res:
        if r.age > 0.2:
            assert r.status is Status.UNKNOWN and Fault.LAG in r.faults
        if r.age > 0.1:
            assert r.lagging
    assert old_ages.max() > 2.0 and old_ok_old > 0


def test_receiver_pause_is_shed_and_flagged(data: dict[str, object]) -> None:
    pk = packets(data)
    svc = new_service(data)
    res = results(feed(svc, inject(pk, FaultPlan()), pause_at=5.0, pause_s=0.5))
    old = results(feed(old_service(data), inject(pk, FaultPlan()), pause_at=5.0, pause_s=0.5))
    after = [r for r in res if 5.0 <= r.t < 5.6]
    old_ok = sum(1 for r in old if r.age > 0.2 and r.status is not Status.UNKNOWN)
    print(
        f"\nreceiver paused 0.5 s: shed {svc.counters().shed}, max age "
        f"{max(r.age for r in res) * 1e3:.0f} ms; before: {old_ok} results older than 0.2 s "
        "shown with a status"
    )
    assert svc.counters().shed > 300
    assert all(r.lagging for r in after)
    assert all(r.status is Status.UNKNOWN for r in res if r.age > 0.2)
    assert old_ok > 100


def test_network_stall_turns_stale(data: dict[str, object]) -> None:
    svc = new_service(data)
    ups = feed(svc, inject(packets(data), FaultPlan(stall_at=5.0, stall_s=0.5)))
    ticks = [u.result for u in ups if u.result.is_tick and u.recv_time + u.result.age >= 5.2]
    assert ticks and all(Fault.STALE in r.faults and r.status is Status.UNKNOWN for r in ticks)
    assert svc.counters().stale_events == 2  # the stall and the end of the run


# ------------------------------------------------------------------ trusted source


def _spoof(seq: int, t: float, vals: np.ndarray, at: float, src: tuple[str, int]) -> Arrival:
    return Arrival(at, encode_sensor(seq, t, vals), src)


def test_spoofed_packets_neither_blank_nor_take_over(data: dict[str, object]) -> None:
    pk = packets(data)
    t, vals = data["t"], data["vals"]
    n_res = len(data["clean"])  # type: ignore[arg-type]
    rows: list[str] = []

    def run(
        make: Callable[[], Service], spoof: list[Arrival]
    ) -> tuple[Service, list[ResultPacket]]:
        s = make()
        return s, results(feed(s, inject(pk, FaultPlan(), spoofed=spoof)))

    # (a) one packet seq + 900, from the genuine sender's address (a forged source)
    one = [_spoof(3000 + 900, 3.0, vals[3000], 3.0005, GENUINE)]  # type: ignore[index]
    s, r = run(lambda: new_service(data), one)
    _, r_old = run(lambda: old_service(data), one)
    rows.append(f"one seq+900 packet: results {len(r)} (before {len(r_old)}) of {n_res}")
    assert len(r) == n_res and s.counters().rejected_jumps == 1 and s.counters().late == 0
    assert len(r_old) < n_res - 800

    # (b) 2 forged packets per second with random sequence numbers
    rng = np.random.default_rng(5)
    forged = [  # random sequence numbers, a stale time stamp
        _spoof(int(rng.integers(0, 2**32)), 0.0, vals[0], k * 0.5 + 0.25, GENUINE)  # type: ignore[index]
        for k in range(24)
    ]
    s, r = run(lambda: new_service(data), forged)
    _, r_old = run(lambda: old_service(data), forged)
    v_new, v_old, v_clean = (
        sum(Fault.INVALID_ESTIMATE not in x.faults for x in rs)
        for rs in (r, r_old, data["clean"])  # type: ignore[attr-defined]
    )
    rows.append(f"2 forged/s: valid results {v_new} (before {v_old}) of {v_clean} in the clean run")
    assert len(r) == n_res and v_new == v_clean and s.counters().rejected_jumps == 24
    assert v_old < 0.5 * v_clean

    # (c) a second sender running ahead of the genuine one, with a heavier load
    kcap = SENSOR_NAMES.index("p_arm_cap")
    ahead = []
    for i in range(1000, 12000):
        v = np.array(vals[i], dtype=float)  # type: ignore[index]
        v[kcap] *= 1.5
        ahead.append(
            _spoof(i + 100, float(t[i + 100 if i + 100 < 12000 else i]), v, float(t[i]), SPOOFER)
        )  # type: ignore[index]
    clean_by_seq = {x.seq: x.payload_mass for x in data["clean"]}  # type: ignore[attr-defined]

    def taken_over(rs: list[ResultPacket]) -> int:
        return sum(
            1
            for x in rs
            if x.seq in clean_by_seq and abs(x.payload_mass - clean_by_seq[x.seq]) > 50.0
        )

    s, r = run(lambda: new_service(data), ahead)
    _, r_old = run(lambda: old_service(data), ahead)
    heavy_new, heavy_old = taken_over(r), taken_over(r_old)
    rows.append(
        f"second sender ahead: results off the genuine load by > 50 kg {heavy_new} "
        f"(before {heavy_old}), untrusted counted {s.counters().untrusted_source}"
    )
    assert heavy_new == 0 and s.counters().untrusted_source == len(ahead)
    assert len(r) == n_res and heavy_old > 100
    print("\n" + "\n".join(rows))


def test_hmac_rejects_forged_packets_from_the_genuine_address(data: dict[str, object]) -> None:
    key = b"k" * 32
    pk = [(t, sign(d, key)) for t, d in packets(data)[:3000]]
    forged = [Arrival(1.0005, encode_sensor(1001, 1.0, data["vals"][0]), GENUINE)]  # type: ignore[index]
    wrong = [Arrival(2.0005, sign(encode_sensor(2001, 2.0, data["vals"][0]), b"x" * 32), GENUINE)]  # type: ignore[index]
    s = new_service(data, gate=SourceGate(key=key))
    r = results(feed(s, inject(pk, FaultPlan(), spoofed=forged + wrong)))
    c = s.counters()
    assert c.malformed["auth"] == 2 and c.accepted == 3000 and len(r) == 3000


def test_configured_source_only(data: dict[str, object]) -> None:
    pk = packets(data)[:2000]
    s = new_service(data, gate=SourceGate(source=SPOOFER))
    r = results(feed(s, inject(pk, FaultPlan())))
    assert r == [] and s.counters().untrusted_source == 2000


# ------------------------------------------------------------------ stuck and frozen


def test_stuck_pressure_with_noise_is_flagged(data: dict[str, object]) -> None:
    t = np.asarray(data["t"])
    vals = np.array(data["vals"], dtype=float)
    k = SENSOR_NAMES.index("p_arm_cap")
    t_stuck = 3.0
    i0 = int(np.searchsorted(t, t_stuck))
    rng = np.random.default_rng(2)
    vals[i0:, k] = vals[i0, k] + 0.05e5 * rng.standard_normal(len(t) - i0)  # 0.05 bar noise
    clean: list[ResultPacket] = data["clean"]  # type: ignore[assignment]
    svc = new_service(data)
    res = results(feed(svc, inject(packets(data, vals), FaultPlan())))
    old = results(feed(old_service(data), inject(packets(data, vals), FaultPlan())))
    det = StuckDetector()
    # the stated time: window + block after the arm has moved min_motion since t_stuck
    arm = vals[:, SENSOR_NAMES.index("arm_angle")]
    lo = hi = arm[i0]
    t_moved = math.inf
    for i in range(i0, len(t)):
        lo, hi = min(lo, arm[i]), max(hi, arm[i])
        if hi - lo >= det.min_motion:
            t_moved = t[i]
            break
    limit = max(t_moved, t_stuck + det.window_s) + det.block_s + 0.002
    first = next((r.t for r in res if Fault.STUCK in r.faults), math.inf)
    ok_after = sum(1 for r in res if r.t >= first and r.status is not Status.UNKNOWN)
    old_ok = [r.payload_mvrms for r in old if r.t > limit and r.status is not Status.UNKNOWN]
    print(
        f"\nstuck p_arm_cap at {t_stuck} s (0.05 bar noise): flagged at {first:.3f} s "
        f"(limit {limit:.3f} s); results not unknown after: {ok_after}; clean run stuck "
        f"events {sum(Fault.STUCK in r.faults for r in clean)}; before: {len(old_ok)} results "
        f"shown as a status, last payload {old_ok[-1] if old_ok else math.nan:.0f} kg"
    )
    assert first <= limit
    assert ok_after == 0
    assert all(Fault.STUCK not in r.faults for r in clean)
    assert len(old_ok) > 1000


def test_window_restarts_after_a_frozen_episode(data: dict[str, object]) -> None:
    t = np.asarray(data["t"])
    vals = np.array(data["vals"], dtype=float)
    k = SENSOR_NAMES.index("p_arm_cap")
    a, b = np.searchsorted(t, [3.0, 5.0])
    vals[a:b, k] = vals[a, k]
    pk = packets(data, vals)
    svc = new_service(data)
    res = results(feed(svc, inject(pk, FaultPlan())))
    old = results(feed(old_service(data), inject(pk, FaultPlan())))
    bad = Fault.FROZEN | Fault.STUCK
    assert any(Fault.FROZEN in r.faults for r in res)
    restart = next(r.seq for r in res if r.t >= 5.0 and not r.faults & bad)
    # the reference: a service that never saw the episode, started at the restart sample
    fresh = {
        r.seq: r.payload_mvrms
        for r in results(feed(new_service(data), inject(pk[restart:], FaultPlan())))
    }

    def worst(rs: list[ResultPacket]) -> float:
        """Largest |mvrms - fresh mvrms| over the results after the restart [kg]."""
        d = [
            abs(r.payload_mvrms - fresh[r.seq])
            for r in rs
            if r.seq >= restart
            and r.seq in fresh
            and math.isfinite(r.payload_mvrms)
            and math.isfinite(fresh[r.seq])
        ]
        return max(d) if d else 0.0

    w_new, w_old = worst(res), worst(old)
    old_shown = [
        r.payload_mvrms for r in old if 5.0 <= r.t < 8.0 and math.isfinite(r.payload_mvrms)
    ]
    print(
        f"\nfrozen p_arm_cap 3-5 s: window restarts {svc.window_restarts} at t = "
        f"{restart * 1e-3:.3f} s; moving window vs. one that never saw the episode: "
        f"{w_new:.2g} kg (before {w_old:.0f} kg; before, 5-8 s it read "
        f"{min(old_shown):.0f}-{max(old_shown):.0f} kg against {TRUE_KG:.0f} kg)"
    )
    assert svc.window_restarts == 1
    assert w_new < 1e-6
