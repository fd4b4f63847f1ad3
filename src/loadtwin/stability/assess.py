"""Stability assessment of one pose: static margins of the COG, and optionally Force-Angle.

The static criterion is that of Tuerlinckx et al. (2025, section 2.4): the machine is stable
while its COG, projected along gravity, lies inside the support polygon; the margin to each
edge [m] tells how far it is from tipping over that edge (McGhee & Frank 1968). The
Force-Angle measure (Papadopoulos & Rey 1996, :mod:`loadtwin.stability.force_angle`) adds the
effect of inertial and external forces and of the COG height.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from loadtwin.stability._common import (
    BoolArray,
    FloatArray,
    IntArray,
    argmin_finite,
    as_points,
    edge_name_of,
)
from loadtwin.stability.force_angle import ForceAngle, force_angle
from loadtwin.stability.polygon import SupportPolygon


@dataclass(frozen=True, eq=False)
class Assessment:
    """Static stability of the COG w.r.t. a support polygon, with diagnostics.

    Arrays are ``(K,)`` for one COG and ``(M, K)`` for ``M`` COGs; the per-sample summaries
    are scalars or ``(M,)``.

    Attributes:
        margins: Signed distance [m] of the projected COG from each edge line, > 0 inside.
        min_margin: Smallest margin [m] (NaN for a non-finite COG).
        critical_index: Edge index of ``min_margin`` (−1 where not finite).
        inside: ``min_margin > 0`` (False on the boundary and for NaN).
        cog_2d: COG projected along gravity [m], ``(2,)`` or ``(M, 2)``.
        edge_names: The polygon's edge names.
        force_angle: The Force-Angle measure, if a force was given, else None.
    """

    margins: FloatArray
    min_margin: float | FloatArray
    critical_index: int | IntArray
    inside: bool | BoolArray
    cog_2d: FloatArray
    edge_names: tuple[str, ...]
    force_angle: ForceAngle | None

    @property
    def critical_edge(self) -> str | tuple[str, ...]:
        """Name of the edge of ``min_margin`` (``""`` where not finite); a tuple for batches."""
        return edge_name_of(self.edge_names, self.critical_index)


def assess(
    polygon: SupportPolygon,
    cog: Any,
    force: Any | None = None,
    moment: Any | None = None,
) -> Assessment:
    """Assess the static stability of ``cog`` on ``polygon`` (and Force-Angle if ``force``).

    Args:
        polygon: The support polygon (from :func:`loadtwin.stability.support_polygon`).
        cog: ``(3,)`` or ``(M, 3)`` whole-vehicle centre of gravity [m], world coordinates.
        force: Optional ``(3,)`` or ``(M, 3)`` net force on the COG excluding support reactions
            [N] (gravity ``m·g`` plus the inertial ``−m·a``), world coordinates; enables the
            Force-Angle measure.
        moment: Optional ``(3,)`` or ``(M, 3)`` net moment about the COG excluding support
            reactions [N·m]; used only with ``force``.

    Returns:
        :class:`Assessment`.

    Raises:
        ValueError: Wrong shapes (the message names the argument).
    """
    pc, single = as_points(cog, "cog", 3)
    p2 = pc @ polygon.basis.T
    margins = p2 @ polygon.normals.T - polygon.offsets
    mins, idx = argmin_finite(margins)
    fa = None if force is None else force_angle(polygon, pc[0] if single else pc, force, moment)
    if single:
        m0 = float(mins[0])
        return Assessment(
            margins=margins[0],
            min_margin=m0,
            critical_index=int(idx[0]),
            inside=m0 > 0.0,
            cog_2d=p2[0],
            edge_names=polygon.edge_names,
            force_angle=fa,
        )
    return Assessment(
        margins=margins,
        min_margin=mins,
        critical_index=idx,
        inside=np.greater(mins, 0.0),
        cog_2d=p2,
        edge_names=polygon.edge_names,
        force_angle=fa,
    )
