"""Static stability margins: signed distances of a point from the edges of a support polygon.

This is the classical static stability margin of a point (the ground projection of the centre
of gravity) with respect to a convex support polygon: McGhee & Frank (1968), *On the stability
properties of quadruped creeping gaits*, Math. Biosci. 3, and the "stability baseline" of
Tuerlinckx et al. (2025, section 2.4, after Murphy 2022): the machine is statically stable while
the COG projected along gravity lies inside the polygon of the ground contacts. Positive margin
means inside.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from loadtwin.stability._common import FloatArray, as_points, edge_geometry


def static_margins(vertices: ArrayLike, point: ArrayLike) -> FloatArray:
    """Signed distances [m] from ``point`` to the line of each edge of a convex polygon.

    Edge ``i`` runs from ``vertices[i]`` to ``vertices[(i+1) % N]``. With ``n_i`` the inward
    unit normal of edge ``i`` (the edge direction rotated by +90°, since the interior of a
    counter-clockwise polygon is on the left), the margin is ``n_i·(p − v_i)``: positive inside,
    zero on the edge's line, negative on the far side of that edge (half-plane form of a convex
    polygon; McGhee & Frank 1968 static stability margin, per edge).

    Args:
        vertices: ``(N, 2)`` polygon vertices [m], counter-clockwise, strictly convex, N >= 3.
        point: ``(2,)`` one point or ``(M, 2)`` points [m], in the same plane coordinates.
            Non-finite points give non-finite margins (they are not rejected, so that a
            streaming caller can map them to ``unknown``).

    Returns:
        ``(N,)`` margins [m] for one point, ``(M, N)`` for ``M`` points.

    Raises:
        ValueError: ``vertices`` or ``point`` has the wrong shape (the message names it), or
            ``vertices`` is not finite.
        StabilityGeometryError: ``vertices`` is degenerate, clockwise or not convex (also a
            ``ValueError``).
    """
    verts = np.asarray(vertices, dtype=np.float64)
    normals, offsets = edge_geometry(verts, "vertices")
    pts, single = as_points(point, "point", 2)
    out = pts @ normals.T - offsets
    return out[0] if single else out
