"""The support polygon of a tractor with an oscillating front axle, projected along gravity.

Tuerlinckx et al. (2025, section 2.4) take the "stability baseline" as the horizontal projection
of the lines between the four wheel-ground contacts (Murphy 2022) and note that roll and pitch
shrink it. Two refinements are made here and documented:

* **Projection along gravity.** Every point is projected onto the plane perpendicular to the
  gravity direction ``ĝ`` (not onto the ground), since static tip-over happens when the line of
  action of the weight through the COG leaves the support region. The 2D frame of that plane
  has its first axis ``e1`` along the machine's heading (rear-axle midpoint to front-axle
  midpoint) projected on the plane and ``e2 = up × e1`` (to the left, ``up = −ĝ``), so
  ``(e1, e2, up)`` is right-handed and "counter-clockwise" means counter-clockwise seen from
  above. The origin is the world origin projected along gravity. With level ground and
  ``ĝ = (0, 0, −1)``, 2D coordinates are world ``(x, y)``.
* **Oscillating front axle.** The front axle of a farm tractor is pinned to the chassis by a
  revolute joint about x (the pivot). While it floats, the axle can pass no roll moment to the
  chassis, so laterally the whole front reaction acts at the pivot; in pitch the axle is rigid,
  so longitudinally it acts at the front contact line. The front support is therefore one
  point: the pivot projected along gravity, moved along ``e1`` onto the line through the two
  front contacts (in 3D: the point of the segment fl–fr at the pivot's lateral position). The
  support region is the triangle (rear-left, rear-right, that point): the classical tractor
  "stability triangle" (e.g. Liljedahl, Turnquist, Smith & Hoki, *Tractors and their Power
  Units*, 4th ed., 1989, chapter on stability; Baker & Guzzomi 2013, cited by Tuerlinckx et
  al.). It is the set of COG projections for which the three reactions (rl, rr, front) of this
  statically determinate support are all >= 0.
  Once the axle rests on a stop it transmits roll moment and the region is the quadrilateral
  of the four contacts (the brief's model). A stop acts in one direction only, so the exact
  region then is the hull of rl, rr, the pivot point and the front wheel on the stop side;
  ``one_sided_stop=True`` returns that, more conservative, polygon.
* **Rigid front axle.** An axle bolted to the chassis passes roll moment at any attitude: the
  region is always the quadrilateral of the four contacts (``axle_on_stop="rigid"``, mode
  ``"rigid"``), the quadrilateral of the oscillating axle on its stop.

Edge names say which way the machine tips over the edge: ``front``, ``left``, ``rear``,
``right``. The two edges that meet at the floating-axle pivot point are ``front-left`` and
``front-right``: far from the apex they bound a (mostly lateral) roll-over, near it they bound
the forward tip-over, which with a floating axle happens over that point.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from loadtwin.stability._common import (
    FloatArray,
    StabilityGeometryError,
    as_points,
    as_vector,
    edge_geometry,
)

AxleStop = Literal["left", "right", "rigid"] | None

CONTACT_NAMES: tuple[str, str, str, str] = ("fl", "fr", "rl", "rr")
"""Order of the wheel contacts in every ``contacts`` argument (docs/conventions.md)."""

PIVOT_NAME = "pivot"
"""Name of the floating-axle support point (pivot moved onto the front contact line)."""

_DEFAULT_GRAVITY = (0.0, 0.0, -1.0)


def _readonly(arr: FloatArray) -> FloatArray:
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class SupportPolygon:
    """A convex support polygon in the plane perpendicular to gravity, with its 3D support points.

    Attributes:
        vertices_2d: ``(K, 2)`` vertices [m] in the gravity-plane frame, counter-clockwise seen
            from above (``up = −ĝ``), strictly convex.
        edge_names: ``K`` names; edge ``i`` runs from vertex ``i`` to ``i+1`` and is named by
            the direction the machine tips over it (``front``, ``left``, ``rear``, ``right``,
            ``front-left``, ``front-right``).
        vertices_3d: ``(K, 3)`` the same support points in world coordinates [m] (the tip-over
            axes of the Force-Angle measure run between them).
        axes_3d: ``(K, 3)`` unit tip-over axes [-], from ``vertices_3d[i]`` to ``[i+1]``.
        vertex_names: ``K`` names of the support points (``fl``, ``fr``, ``rl``, ``rr``,
            ``pivot``).
        mode: ``"floating"``, ``"stop-left"`` or ``"stop-right"`` (``"-one-sided"`` appended
            for the one-sided stop polygon), or ``"rigid"`` (a rigid front axle).
        gravity: ``(3,)`` unit gravity direction in world [-].
        basis: ``(2, 3)`` rows ``e1`` (heading), ``e2`` (left) of the 2D frame, in world [-].
        contacts_3d: ``(4, 3)`` wheel contacts fl, fr, rl, rr in world [m].
        contacts_2d: ``(4, 2)`` their projections [m].
        pivot_2d: ``(2,)`` front-axle pivot projected along gravity [m] (before it is moved
            onto the front contact line).
        normals: ``(K, 2)`` inward unit normals of the edges [-].
        offsets: ``(K,)`` edge offsets [m]: margin of ``p`` is ``normals @ p − offsets``.
        beam_normal: ``(2,)`` unit normal of the front contact line (fl–fr projected),
            pointing rearward [-]; ``beam_normal @ p − beam_offset`` is the distance [m] of a
            2D point behind the front contact line (two-axle beam model).
        beam_offset: See ``beam_normal`` [m].
        beam_length: Distance [m] of the rear-axle midpoint (rl, rr) behind the front
            contact line: the projected wheelbase.
    """

    vertices_2d: FloatArray
    edge_names: tuple[str, ...]
    vertices_3d: FloatArray
    axes_3d: FloatArray
    vertex_names: tuple[str, ...]
    mode: str
    gravity: FloatArray
    basis: FloatArray
    contacts_3d: FloatArray
    contacts_2d: FloatArray
    pivot_2d: FloatArray
    normals: FloatArray
    offsets: FloatArray
    beam_normal: FloatArray
    beam_offset: float
    beam_length: float

    @property
    def edge_joins(self) -> tuple[tuple[str, str], ...]:
        """For each edge, the names of the two support points it joins."""
        k = len(self.vertex_names)
        return tuple((self.vertex_names[i], self.vertex_names[(i + 1) % k]) for i in range(k))

    @property
    def up(self) -> FloatArray:
        """``(3,)`` unit vector opposite to gravity [-]."""
        return -self.gravity

    def project(self, points: ArrayLike) -> FloatArray:
        """Project world points [m] along gravity into the 2D frame: ``(3,)→(2,)``, ``(M,3)→(M,2)``.

        Raises:
            ValueError: ``points`` has the wrong shape.
        """
        pts, single = as_points(points, "points", 3)
        out = pts @ self.basis.T
        return out[0] if single else out

    def margins_2d(self, points_2d: ArrayLike) -> FloatArray:
        """Static margins [m] of 2D points ``(2,)``/``(M, 2)`` to each edge: ``(K,)``/``(M, K)``.

        Same as :func:`loadtwin.stability.static_margins` on ``vertices_2d`` without re-checking
        the polygon.
        """
        pts, single = as_points(points_2d, "points_2d", 2)
        out = pts @ self.normals.T - self.offsets
        return out[0] if single else out


def support_polygon(
    contacts: Any,
    pivot: Any,
    axle_on_stop: AxleStop = None,
    gravity: Any = _DEFAULT_GRAVITY,
    *,
    one_sided_stop: bool = False,
) -> SupportPolygon:
    """Support polygon of the tractor from its wheel contacts, projected along gravity.

    See the module docstring for the model (floating-axle triangle, quadrilateral on a stop)
    and the 2D frame.

    Args:
        contacts: ``(4, 3)`` wheel-ground contact points [m] in world coordinates, in the order
            fl, fr, rl, rr (left is +y in the chassis).
        pivot: ``(3,)`` the front-axle oscillation pivot [m] in world coordinates (any point of
            the pivot axis; only its lateral position in the gravity plane is used).
        axle_on_stop: ``None`` while the front axle floats; ``"left"`` when it rests on the stop
            that makes the front-left wheel carry the chassis in roll (the left edge then runs
            fl–rl), ``"right"`` likewise for the front-right wheel; ``"rigid"`` for a rigid
            front axle (the quadrilateral, whatever ``one_sided_stop``).
        gravity: ``(3,)`` gravity direction in world coordinates (normalized here; any non-zero
            length is accepted, e.g. ``(0, 0, −9.81)``).
        one_sided_stop: With a stop engaged, return the hull of rl, rr, the pivot point and the
            stop-side front wheel instead of the full quadrilateral (a stop resists roll in one
            direction only).

    Returns:
        The :class:`SupportPolygon`. Floating: vertices (pivot, rl, rr), edges
        ``('front-left', 'rear', 'front-right')``. On a stop or rigid: vertices (fr, fl, rl,
        rr), edges ``('front', 'left', 'rear', 'right')``.

    Raises:
        ValueError: Wrong shape, non-finite input, zero gravity, bad ``axle_on_stop``.
        StabilityGeometryError: The projected contacts do not make a strictly convex polygon in
            the documented order (wrong contact order, zero track, gravity in the ground plane).
    """
    c3 = np.array(contacts, dtype=np.float64)
    if c3.shape != (4, 3):
        raise ValueError(f"contacts must have shape (4, 3) (fl, fr, rl, rr), got {c3.shape}")
    if not np.isfinite(c3).all():
        raise ValueError("contacts must be finite")
    p3 = as_vector(pivot, "pivot", 3)
    g = as_vector(gravity, "gravity", 3)
    g_norm = float(np.sqrt(g @ g))
    if g_norm == 0.0:
        raise ValueError("gravity must be a non-zero vector")
    g = g / g_norm
    if axle_on_stop not in (None, "left", "right", "rigid"):
        raise ValueError(
            f"axle_on_stop must be None, 'left', 'right' or 'rigid', got {axle_on_stop!r}"
        )

    fl, fr, rl, rr = c3
    heading = 0.5 * (fl + fr - rl - rr)
    heading = heading - (heading @ g) * g
    h_norm = float(np.sqrt(heading @ heading))
    scale = float((c3.max(axis=0) - c3.min(axis=0)).max())
    if not h_norm > 1e-9 * scale:
        raise StabilityGeometryError(
            "contacts", "the machine's heading is parallel to gravity (or the wheelbase is zero)"
        )
    e1 = heading / h_norm
    # e2 = up × e1 with up = −ĝ, written out (np.cross is slow on 3-vectors).
    e2 = np.array(
        (g[2] * e1[1] - g[1] * e1[2], g[0] * e1[2] - g[2] * e1[0], g[1] * e1[0] - g[0] * e1[1])
    )
    basis = np.array((e1, e2))
    c2 = c3 @ basis.T
    piv2 = basis @ p3

    # The pivot point on the front contact line: the point of fl–fr with the pivot's lateral
    # (e2) coordinate. Linear in 3D and in 2D alike, since the projection is linear.
    dv = float(c2[1, 1] - c2[0, 1])
    if not abs(dv) > 1e-9 * scale:
        raise StabilityGeometryError(
            "contacts", "the front contacts fl, fr have the same lateral position (zero track)"
        )
    t = float(piv2[1] - c2[0, 1]) / dv
    apex3 = fl + t * (fr - fl)
    apex2 = c2[0] + t * (c2[1] - c2[0])

    if axle_on_stop is None:
        v3 = np.array((apex3, rl, rr))
        v2 = np.array((apex2, c2[2], c2[3]))
        vnames: tuple[str, ...] = (PIVOT_NAME, "rl", "rr")
        enames: tuple[str, ...] = ("front-left", "rear", "front-right")
        mode = "floating"
    elif not one_sided_stop or axle_on_stop == "rigid":
        v3 = c3[[1, 0, 2, 3]]
        v2 = c2[[1, 0, 2, 3]]
        vnames = ("fr", "fl", "rl", "rr")
        enames = ("front", "left", "rear", "right")
        mode = "rigid" if axle_on_stop == "rigid" else f"stop-{axle_on_stop}"
    elif axle_on_stop == "left":
        v3 = np.array((apex3, fl, rl, rr))
        v2 = np.array((apex2, c2[0], c2[2], c2[3]))
        vnames = (PIVOT_NAME, "fl", "rl", "rr")
        enames = ("front", "left", "rear", "front-right")
        mode = "stop-left-one-sided"
    else:
        v3 = np.array((fr, apex3, rl, rr))
        v2 = np.array((c2[1], apex2, c2[2], c2[3]))
        vnames = ("fr", PIVOT_NAME, "rl", "rr")
        enames = ("front", "front-left", "rear", "right")
        mode = "stop-right-one-sided"

    try:
        normals, offsets = edge_geometry(v2, "contacts")
    except StabilityGeometryError as exc:
        raise StabilityGeometryError(
            "contacts",
            f"{exc.detail}; support points {vnames} projected along gravity must be strictly "
            "convex and counter-clockwise seen from above (contacts in order fl, fr, rl, rr; "
            "pivot between the front wheels)",
        ) from exc

    # Two-axle beam: the front contact line and the distance behind it.
    u = c2[1] - c2[0]
    beam_normal = np.array((u[1], -u[0])) / float(np.hypot(u[0], u[1]))
    rear_mid = 0.5 * (c2[2] + c2[3])
    if float(beam_normal @ (rear_mid - c2[0])) < 0.0:
        beam_normal = -beam_normal
    beam_offset = float(beam_normal @ c2[0])
    beam_length = float(beam_normal @ rear_mid) - beam_offset
    if not beam_length > 1e-9 * scale:
        raise StabilityGeometryError(
            "contacts", "the rear contacts are not behind the front contact line (zero wheelbase)"
        )

    axes = np.concatenate((v3[1:], v3[:1])) - v3
    axes /= np.sqrt((axes * axes).sum(axis=1))[:, None]  # > 0: the 2D edges are not
    return SupportPolygon(
        vertices_2d=_readonly(v2),
        edge_names=enames,
        vertices_3d=_readonly(v3),
        axes_3d=_readonly(axes),
        vertex_names=vnames,
        mode=mode,
        gravity=_readonly(g),
        basis=_readonly(basis),
        contacts_3d=_readonly(c3),
        contacts_2d=_readonly(c2),
        pivot_2d=_readonly(piv2),
        normals=_readonly(normals),
        offsets=_readonly(offsets),
        beam_normal=_readonly(beam_normal),
        beam_offset=beam_offset,
        beam_length=beam_length,
    )
