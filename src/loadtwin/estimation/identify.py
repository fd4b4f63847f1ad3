"""Least-squares identification for the dynamic estimator: build an inspectable problem, solve it.

The model (2025 paper eq. 7-10 corrected, eq. 14-15, and this project's friction terms, see
:mod:`loadtwin.estimation.model`), for every sample of every calibration log with its known
payload ``M`` placed at the assumed payload point ``p`` (``Δπ(M, p)``, a point mass):

    τ4,meas  = Y4·(π + Δπ) + J4·ΔF_imp(v4)
    τ34,meas = Y34·(π + Δπ) + J3·ΔF_arm(v3) − J4·ΔF_imp(v4)

with ``τ3,meas = J3·F_arm``, ``τ4,meas = J4·F_imp`` from pressures (eq. 1-5). It is linear in π
and in the friction coefficients, so :func:`build_problem` stacks the rows of all logs into
``A·θ = b`` and :func:`solve_problem` solves it by weighted least squares (each row kind weighted
by its own residual scale, from a first ordinary pass). With ``eta`` identified, the measured
torques move to the unknown side (``−η·τ``) and a log with a known non-zero payload fixes the
scale.

:func:`check_excitation` refuses a log that cannot identify the unknowns and says which joint
needs more motion; :func:`solve_problem` reports the condition number of the column-normalized
design and refuses an ill-conditioned one, naming the worst-determined parameter.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import nnls

from loadtwin.dynamics import PARAM_NAMES, loader_regressor
from loadtwin.errors import CalibrationError
from loadtwin.estimation.model import VECTOR, Cyl, friction, friction_features, jacobian

F64 = NDArray[np.float64]

_JOINT_OF = {
    "pi_d1": "implement",
    "pi_s1": "implement",
    "pi_s2": "implement",
    "pi_d2": "arm",
    "pi_s3": "arm",
    "pi_s4": "arm",
}


@dataclass
class Samples:
    """Filtered states and measured torques of one calibration log (used samples only).

    Attributes:
        q, qd, qdd: (N, 3) joint states [rad, rad/s, rad/s²].
        tau3, tau4: Measured joint torques from pressures [N·m] (η as configured).
        v3, v4: Rod velocities [m/s]. J3, J4: Cylinder Jacobians [m/rad].
        pa, pi: Mean chamber pressures [Pa]. payload: Known payload [kg].
    """

    q: F64
    qd: F64
    qdd: F64
    tau3: F64
    tau4: F64
    v3: F64
    v4: F64
    J3: F64
    J4: F64
    pa: F64
    pi: F64
    payload: float


def make_samples(
    out: object, mask: NDArray[np.bool_], arm: Cyl, imp: Cyl, payload: float
) -> Samples:
    """Samples from a :class:`~loadtwin.estimation.frontend.FrontendOut` where ``mask``."""
    g = {
        k: np.asarray(getattr(out, k))[mask]
        for k in ("t2", "t3", "t4", "w2", "w3", "w4", "e2", "e3", "e4", "fa", "fi", "pa", "pi")
    }
    J3 = jacobian(VECTOR, arm, g["t3"])
    J4 = jacobian(VECTOR, imp, g["t4"])
    return Samples(
        q=np.stack([g["t2"], g["t3"], g["t4"]], -1),
        qd=np.stack([g["w2"], g["w3"], g["w4"]], -1),
        qdd=np.stack([g["e2"], g["e3"], g["e4"]], -1),
        tau3=J3 * g["fa"],
        tau4=J4 * g["fi"],
        v3=J3 * g["w3"],
        v4=J4 * g["w4"],
        J3=J3,
        J4=J4,
        pa=g["pa"],
        pi=g["pi"],
        payload=float(payload),
    )


def payload_delta(mass: float, px: float, pz: float, a3: float) -> F64:
    """Δπ of a point payload ``mass`` [kg] at (px, pz) [m] in the implement frame."""
    return mass * np.array([px * px + pz * pz, a3 * a3, px, pz, a3, 0.0])


@dataclass
class Problem:
    """A stacked linear least-squares problem ``A·θ ≈ b`` (rows: τ4 then τ34 per sample).

    Attributes:
        A: (R, P) design. b: (R,) right-hand side. names: parameter names (P).
        kind: (R,) 0 for τ4 rows, 1 for τ34 rows. joint: joint each parameter belongs to.
        fixed: known parameter values moved to ``b`` (name → value), for the record.
    """

    A: F64
    b: F64
    names: tuple[str, ...]
    kind: NDArray[np.int8]
    joint: tuple[str, ...]
    fixed: dict[str, float] = field(default_factory=dict)


def build_problem(
    samples: list[Samples],
    *,
    a2: float,
    a3: float,
    g: float,
    px: float,
    pz: float,
    terms: tuple[str, ...] = (),
    with_pi: bool = True,
    pi_fixed: F64 | None = None,
    eta: bool = False,
    comp: tuple[tuple[float, ...], tuple[float, ...]] | None = None,
) -> Problem:
    """Stack the rows of every log.

    Args:
        samples: One :class:`Samples` per log.
        a2, a3, g: Chain and gravity. px, pz: assumed payload point [m].
        terms: Friction terms (:data:`~loadtwin.estimation.model.FRICTION_TERMS`) identified
            for each cylinder.
        with_pi: Identify π (else ``pi_fixed`` is moved to ``b``).
        eta: Identify one pressure factor per cylinder (``eta_arm``, ``eta_imp``).
        comp: Known friction coefficients (arm, imp) subtracted from the measured torques.
    """

    blocks_A, blocks_b, kinds = [], [], []
    names: list[str] = []
    if with_pi:
        names += list(PARAM_NAMES)
    names += [f"{t}_arm" for t in terms] + [f"{t}_imp" for t in terms]
    if eta:
        names += ["eta_arm", "eta_imp"]
    for s in samples:
        n = s.q.shape[0]
        Y = loader_regressor(s.q, s.qd, s.qdd, a2, a3, g)
        cols4: list[F64] = []
        cols34: list[F64] = []
        dpi = payload_delta(s.payload, px, pz, a3)
        b4 = -(Y[:, 0, :] @ dpi)
        b34 = -(Y[:, 1, :] @ dpi)
        if with_pi:
            cols4 += [Y[:, 0, k] for k in range(6)]
            cols34 += [Y[:, 1, k] for k in range(6)]
        else:
            assert pi_fixed is not None
            b4 = b4 - Y[:, 0, :] @ pi_fixed
            b34 = b34 - Y[:, 1, :] @ pi_fixed
        fa = friction_features(VECTOR, s.v3, terms, s.pa)
        fi = friction_features(VECTOR, s.v4, terms, s.pi)
        zero = np.zeros(n)
        for f in fa:
            cols4.append(zero)
            cols34.append(s.J3 * f)
        for f in fi:
            cols4.append(s.J4 * f)
            cols34.append(-s.J4 * f)
        t3, t4 = s.tau3, s.tau4
        if comp is not None:
            t4 = t4 - s.J4 * friction(VECTOR, comp[1], s.v4, s.pi)
            t3 = t3 - s.J3 * friction(VECTOR, comp[0], s.v3, s.pa)
        if eta:
            cols4 += [zero, -t4]
            cols34 += [-t3, t4]
        else:
            b4 = b4 + t4
            b34 = b34 + (t3 - t4)
        blocks_A.append(np.concatenate([np.stack(cols4, -1), np.stack(cols34, -1)], 0))
        blocks_b.append(np.concatenate([b4, b34]))
        kinds.append(np.concatenate([np.zeros(n, np.int8), np.ones(n, np.int8)]))
    joint = tuple(_JOINT_OF.get(nm, "arm" if nm.endswith("_arm") else "implement") for nm in names)
    return Problem(
        np.concatenate(blocks_A, 0),
        np.concatenate(blocks_b),
        tuple(names),
        np.concatenate(kinds),
        joint,
    )


@dataclass
class Solution:
    """Result of :func:`solve_problem`.

    Attributes:
        theta: Parameters (P). names: their names. cov: (P, P) covariance, inflated for the
            samples' correlation. condition_number: of the column-normalized weighted design.
        sigma: Residual RMS per row kind (τ4, τ34) [N·m]. residual: unweighted residuals (R,).
    """

    theta: F64
    names: tuple[str, ...]
    cov: F64
    condition_number: float
    sigma: tuple[float, float]
    residual: F64

    def get(self, name: str, default: float = 0.0) -> float:
        return float(self.theta[self.names.index(name)]) if name in self.names else default


def solve_problem(p: Problem, max_condition: float, inflation: float = 1.0) -> Solution:
    """Weighted least squares (two passes); refuse an ill-conditioned design.

    Raises:
        CalibrationError: ``cond > max_condition``, naming the worst-determined parameter and
            the joint that needs more motion.
    """
    if p.A.shape[0] < 4 * p.A.shape[1]:
        raise CalibrationError(
            f"too few usable samples ({p.A.shape[0] // 2}) for {p.A.shape[1]} parameters"
        )
    w = np.ones(p.A.shape[0])
    sig = (1.0, 1.0)
    for _ in range(2):
        Aw = p.A * w[:, None]
        bw = p.b * w
        norms = np.linalg.norm(Aw, axis=0)
        if np.any(norms == 0):
            k = int(np.argmin(norms))
            raise CalibrationError(
                f"parameter {p.names[k]} is not excited at all: the {p.joint[k]} needs motion"
            )
        An = Aw / norms
        U, S, Vt = np.linalg.svd(An, full_matrices=False)
        theta_n = Vt.T @ ((U.T @ bw) / S)
        theta = theta_n / norms
        r = p.b - p.A @ theta
        sig = tuple(float(np.sqrt(np.mean(r[p.kind == k] ** 2))) or 1.0 for k in (0, 1))  # type: ignore[assignment]
        w = np.where(p.kind == 0, 1.0 / sig[0], 1.0 / sig[1])
    cond = float(S[0] / S[-1])
    if not np.isfinite(cond) or cond > max_condition:
        k = int(np.argmax(np.abs(Vt[-1])))
        raise CalibrationError(
            f"the calibration log(s) do not excite the model: condition number {cond:.3g} > "
            f"{max_condition:.3g}; {p.names[k]} is the worst determined — the {p.joint[k]} needs "
            "more motion (wider angle range, both directions, faster starts and stops)"
        )
    # covariance of θ: (Aᵀ W² A)⁻¹ with W = 1/σ per row kind (residuals normalized to 1)
    cov_n = (Vt.T / S**2) @ Vt
    cov = cov_n / np.outer(norms, norms) * inflation
    return Solution(theta, p.names, cov, cond, (sig[0], sig[1]), r)


def check_excitation(
    samples: list[Samples],
    *,
    need_accel: bool,
    need_speed: bool,
    min_span: float = 0.15,
    min_accel: float = 0.02,
    min_speed: float = 0.02,
) -> None:
    """Refuse calibration data that cannot identify the unknowns, saying which joint needs
    more motion.

    Args:
        min_span: Angle span (2nd to 98th percentile) each of θ3 and θ4 must cover [rad].
        min_accel: RMS angular acceleration needed for the inertia parameters [rad/s²].
        min_speed: Rod-speed scale for the damping terms: each direction must reach it on at
            least 5 % of the samples [rad/s].

    Raises:
        CalibrationError: naming the joint and what it lacks.
    """
    q = np.concatenate([s.q for s in samples])
    qd = np.concatenate([s.qd for s in samples])
    qdd = np.concatenate([s.qdd for s in samples])
    for j, joint, name in ((1, "arm", "θ3"), (2, "implement", "θ4")):
        lo, hi = np.percentile(q[:, j], [2, 98])
        if hi - lo < min_span:
            raise CalibrationError(
                f"the {joint} needs more motion: {name} spans only {hi - lo:.3f} rad in the "
                f"calibration log(s) (at least {min_span} rad needed)"
            )
        if need_accel:
            acc = float(np.sqrt(np.mean((qdd[:, 1 : j + 1].sum(axis=1)) ** 2)))
            if acc < min_accel:
                raise CalibrationError(
                    f"the {joint} needs more dynamic motion: its RMS acceleration is "
                    f"{acc:.4f} rad/s² (at least {min_accel} rad/s² to identify its inertia)"
                )
        if need_speed:
            up = np.mean(qd[:, j] > min_speed)
            down = np.mean(qd[:, j] < -min_speed)
            if min(up, down) < 0.05:
                raise CalibrationError(
                    f"the {joint} needs motion in both directions at speed: {name} moves faster "
                    f"than {min_speed} rad/s on {100 * up:.1f} % of the samples up and "
                    f"{100 * down:.1f} % down (5 % each needed to identify its damping)"
                )


def fit_residual_variance(e23: F64, w23: F64, r34: F64) -> tuple[float, float, float]:
    """Nonnegative fit ``r34² ≈ s0 + s1·θ̈23² + s2·θ̇23²`` [(N·m)²] (heteroscedastic noise)."""
    X = np.stack([np.ones_like(e23), e23 * e23, w23 * w23], -1)
    scale = np.linalg.norm(X, axis=0)
    scale[scale == 0] = 1.0
    coef, _ = nnls(X / scale, r34 * r34)
    s = coef / scale
    return float(s[0]), float(s[1]), float(s[2])


def fit_against_ideal(
    samples: list[Samples],
    pi_nominal: F64,
    *,
    a2: float,
    a3: float,
    g: float,
    px: float,
    pz: float,
    terms: tuple[str, ...],
) -> tuple[tuple[float, ...], tuple[float, ...], dict[str, float]]:
    """The paper's damping calibration (2025 paper §3.1, eq. 14-15): per cylinder, the
    friction coefficients that best match the measured joint torque to the *ideal* torque a
    rigid multibody model gives along the measured joint states with the known payload.

    The ideal model is the project's regressor with the **nominal** machine's π plus the known
    payload as a point mass at (px, pz): ``τ_ideal = Y·(π_nom + Δπ)``. Per joint, ordinary
    least squares of ``τ_meas − τ_ideal = J·ΔF(v)``.

    Returns:
        ``(coef_arm, coef_imp, info)`` with coefficients in ``terms`` order and ``info`` the
        RMS torque mismatch before and after [N·m].
    """
    X3, X4, r3, r4 = [], [], [], []
    for s in samples:
        Y = loader_regressor(s.q, s.qd, s.qdd, a2, a3, g)
        tau = Y @ (pi_nominal + payload_delta(s.payload, px, pz, a3))  # (N, 2): τ4, τ34
        ideal4 = tau[:, 0]
        ideal3 = tau[:, 1] + tau[:, 0]
        r3.append(s.tau3 - ideal3)
        r4.append(s.tau4 - ideal4)
        X3.append(np.stack([s.J3 * f for f in friction_features(VECTOR, s.v3, terms, s.pa)], -1))
        X4.append(np.stack([s.J4 * f for f in friction_features(VECTOR, s.v4, terms, s.pi)], -1))
    out = []
    info: dict[str, float] = {}
    for name, X, r in (
        ("arm", np.concatenate(X3), np.concatenate(r3)),
        ("imp", np.concatenate(X4), np.concatenate(r4)),
    ):
        coef, *_ = np.linalg.lstsq(X, r, rcond=None)
        info[f"ideal_mismatch_{name}_before"] = float(np.sqrt(np.mean(r * r)))
        info[f"ideal_mismatch_{name}_after"] = float(np.sqrt(np.mean((r - X @ coef) ** 2)))
        out.append(tuple(float(c) for c in coef))
    return out[0], out[1], info
