"""The Force-Angle tip-over stability measure of Papadopoulos & Rey (1996).

E. G. Papadopoulos and D. A. Rey, "A new measure of tipover stability margin for mobile
manipulators", Proc. IEEE ICRA 1996, pp. 3111-3116 (extended in Vehicle System Dynamics
33(1), 2000, pp. 29-48). Definitions, for support points ``p_i`` and the COG ``p_c``:

* tip-over axis ``a_i = p_{i+1} − p_i``, ``â_i = a_i/‖a_i‖``;
* tip-over axis normal ``l_i = (1 − â_i â_iᵀ)(p_{i+1} − p_c)`` (from the COG to the axis,
  perpendicular to it);
* ``f_r``: net force acting on the COG *excluding support reactions* (gravity ``m·g``,
  inertial ``−m·a``, manipulator/tool forces), ``n_r``: net moment about the COG likewise;
* ``f_i = (1 − â_i â_iᵀ) f_r``, ``n_i = (â_i â_iᵀ) n_r``, the moment replaced by the
  equivalent couple ``f_ni = (l̂_i × n_i)/‖l_i‖`` and ``f_i* = f_i + f_ni``;
* angle ``θ_i = σ_i·arccos(f̂_i*·l̂_i)``, positive when ``f_i*`` points inside the axis normal
  (restoring), negative when it points outside (tipping);
* ``d_i = −l_i + (l_i·f̂_i*) f̂_i*`` (moment arm of ``f_i*`` about the axis) and the measure
  ``β = min_i θ_i·‖d_i‖·‖f_i*‖`` [N·m]; ``min_i θ_i`` is the angle-only form.

Sign convention. The paper numbers the support points clockwise seen from above and takes
``σ_i = +1`` when ``(l̂_i × f̂_i*)·â_i < 0``. Here the polygon is counter-clockwise, so ``â_i``
is reversed and the same rule reads ``σ_i = +1`` when ``(l̂_i × f̂_i*)·â_i > 0``; the resulting
``θ_i`` and ``β_i`` are identical to the paper's. Positive: stable about that axis, zero: on the
point of tipping, negative: tipping.

Closed form used (equivalent, derived here). Since ``l_i`` and ``f_i*`` are both perpendicular
to ``â_i``, ``θ_i = atan2(s_i, l_i·f_i*)`` with ``s_i = (l_i × f_i*)·â_i``, and
``‖d_i‖·‖f_i*‖ = |s_i|``. Expanding, ``l_i·f_i* = l_i·f_r`` (the couple is perpendicular to
``l_i``) and ``s_i = ((p_{i+1} − p_c) × f_r)·â_i − n_r·â_i``: the *restoring moment* about the
axis [N·m] (the tipping moment of the applied force and moment, negated). So
``β_i = θ_i·|s_i|``. ``atan2`` is better conditioned than ``arccos`` near 0 and π.
Degenerate cases: a COG on the axis (``l_i = 0``) with no moment, or no force across the axis
(``f_i* = 0``), give ``θ_i = 0`` (on the point of tipping: conservative). ``p_i`` is used for
``p_{i+1}`` in ``l_i`` and ``s_i``: any point of the axis gives the same values.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from loadtwin.stability._common import FloatArray, IntArray, argmin_finite, as_points, edge_name_of
from loadtwin.stability.polygon import SupportPolygon


@dataclass(frozen=True, eq=False)
class ForceAngle:
    """Force-Angle stability measure (Papadopoulos & Rey 1996) for each tip-over axis.

    Arrays are ``(K,)`` for one sample and ``(M, K)`` for ``M`` samples (``K`` polygon edges);
    minima and indices are scalars or ``(M,)``.

    Attributes:
        theta: Angle ``θ_i`` [rad] between the net force (with the moment's couple) and the
            tip-over axis normal; > 0 stable, 0 critical, < 0 tipping.
        beta: Weighted measure ``θ_i·‖d_i‖·‖f_i*‖`` [N·m] (rad dimensionless).
        restoring_moment: ``s_i`` [N·m], moment of the applied force and moment about axis
            ``i`` that holds the machine on its support (negative: tips it over that axis).
        min_theta: ``min_i θ_i`` [rad] (angle-only measure).
        min_beta: ``min_i β_i`` [N·m] (the paper's β).
        critical_index: Edge index of ``min_beta`` (−1 where not finite).
        critical_index_angle: Edge index of ``min_theta`` (−1 where not finite).
        edge_names: The polygon's edge names.
    """

    theta: FloatArray
    beta: FloatArray
    restoring_moment: FloatArray
    min_theta: float | FloatArray
    min_beta: float | FloatArray
    critical_index: int | IntArray
    critical_index_angle: int | IntArray
    edge_names: tuple[str, ...]

    @property
    def critical_edge(self) -> str | tuple[str, ...]:
        """Name of the edge of ``min_beta`` (``""`` where not finite); a tuple for batches."""
        return edge_name_of(self.edge_names, self.critical_index)


def force_angle(
    polygon: SupportPolygon,
    cog: Any,
    force: Any,
    moment: Any | None = None,
) -> ForceAngle:
    """Force-Angle stability measure of Papadopoulos & Rey (1996) about each polygon edge.

    The tip-over axes are the polygon's edges in 3D, between ``polygon.vertices_3d`` (the
    support points: wheel contacts, or the floating-axle pivot point on the front contact
    line). See the module docstring for the definitions and the sign convention.

    Args:
        polygon: The support polygon (from :func:`loadtwin.stability.support_polygon`).
        cog: ``(3,)`` or ``(M, 3)`` centre of gravity [m], world coordinates.
        force: ``(3,)`` or ``(M, 3)`` net force on the COG excluding support reactions [N],
            world coordinates: ``m·g_vec − m·a_cog`` (+ external forces). For a machine at rest
            it is ``m·g·ĝ``.
        moment: Optional ``(3,)`` or ``(M, 3)`` net moment about the COG excluding support
            reactions [N·m] (external moments and ``−dH/dt``), world coordinates.

    Returns:
        :class:`ForceAngle`; arrays ``(K,)`` if every input is a single vector, else ``(M, K)``.

    Raises:
        ValueError: An argument has the wrong shape (the message names it) or the sample
            counts differ.
    """
    pc, single_c = as_points(cog, "cog", 3)
    f, single_f = as_points(force, "force", 3)
    single = single_c and single_f
    if pc.shape[0] != f.shape[0] and not (single_c or single_f):
        raise ValueError(
            f"cog and force must have the same number of samples, got {pc.shape} and {f.shape}"
        )
    a = polygon.axes_3d  # (K, 3) unit tip-over axes â_i
    # r_i = p_i − p_c, (M, K, 3): any point of axis i gives the same l_i and s_i.
    r = polygon.vertices_3d[None, :, :] - pc[:, None, :]
    fb = f[:, None, :]
    rx, ry, rz = r[..., 0], r[..., 1], r[..., 2]
    fx, fy, fz = fb[..., 0], fb[..., 1], fb[..., 2]
    # s_i = ((p_i − p_c) × f_r)·â_i − n_r·â_i, the restoring moment [N·m].
    s = (
        a[:, 0] * (ry * fz - rz * fy)
        + a[:, 1] * (rz * fx - rx * fz)
        + a[:, 2] * (rx * fy - ry * fx)
    )
    if moment is not None:
        n, single_n = as_points(moment, "moment", 3)
        single = single and single_n
        if n.shape[0] != s.shape[0] and not (single_n or s.shape[0] == 1):
            raise ValueError(
                f"moment must have the same number of samples as cog/force, got {n.shape}"
            )
        s = s - n @ a.T
    # l_i·f_r = r·f − (r·â)(f·â).
    c = (rx * fx + ry * fy + rz * fz) - (r * a).sum(axis=-1) * (f @ a.T)
    theta = np.arctan2(s, c)
    beta = theta * np.abs(s)

    min_theta, idx_theta = argmin_finite(theta)
    min_beta, idx_beta = argmin_finite(beta)
    if single and theta.shape[0] == 1:
        return ForceAngle(
            theta=theta[0],
            beta=beta[0],
            restoring_moment=s[0],
            min_theta=float(min_theta[0]),
            min_beta=float(min_beta[0]),
            critical_index=int(idx_beta[0]),
            critical_index_angle=int(idx_theta[0]),
            edge_names=polygon.edge_names,
        )
    return ForceAngle(
        theta=theta,
        beta=beta,
        restoring_moment=s,
        min_theta=min_theta,
        min_beta=min_beta,
        critical_index=idx_beta,
        critical_index_angle=idx_theta,
        edge_names=polygon.edge_names,
    )
