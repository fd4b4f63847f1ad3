"""Shared helpers of :mod:`loadtwin.stability`: array types, shape checks, the geometry error.

Nothing here is public API; the public names are re-exported by ``loadtwin.stability``.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from loadtwin.errors import LoadtwinError

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
BoolArray = npt.NDArray[np.bool_]

# Relative tolerances of the polygon checks (dimensionless). A polygon is degenerate when an
# edge is shorter than EDGE_RTOL times the polygon's size, or when two consecutive edges are
# parallel to within TURN_RTOL (sine of the turning angle): 1e-9 is far above the rounding of
# coordinates of order 1-10 m (1e-15 relative) and far below any real machine geometry.
EDGE_RTOL = 1e-9
TURN_RTOL = 1e-9


class StabilityGeometryError(LoadtwinError, ValueError):
    """A support polygon (or the contacts that make it) is degenerate, clockwise or not convex.

    Subclasses :class:`ValueError` too, so that callers that validate inputs with
    ``except ValueError`` also catch it.

    Attributes:
        argument: Name of the offending argument.
        detail: What is wrong, in plain words.
    """

    def __init__(self, argument: str, detail: str) -> None:
        self.argument = argument
        self.detail = detail
        super().__init__(f"{argument}: {detail}")


def as_points(value: npt.ArrayLike, name: str, dim: int) -> tuple[FloatArray, bool]:
    """Convert ``value`` to a float array of points of dimension ``dim``.

    Args:
        value: One point ``(dim,)`` or a stack ``(M, dim)``.
        name: Argument name, for the error message.
        dim: 2 or 3.

    Returns:
        ``(points, single)``: points as ``(M, dim)`` float64 (a view when possible) and whether
        the input was a single point.

    Raises:
        ValueError: Wrong shape (message names the argument).
    """
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 1 and arr.shape[0] == dim:
        return arr.reshape(1, dim), True
    if arr.ndim == 2 and arr.shape[1] == dim:
        return arr, False
    raise ValueError(f"{name} must have shape ({dim},) or (M, {dim}), got {arr.shape}")


def as_vector(value: npt.ArrayLike, name: str, dim: int) -> FloatArray:
    """Convert ``value`` to one finite float vector of shape ``(dim,)``.

    Raises:
        ValueError: Wrong shape or non-finite entries (message names the argument).
    """
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (dim,):
        raise ValueError(f"{name} must have shape ({dim},), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def edge_geometry(vertices: FloatArray, name: str) -> tuple[FloatArray, FloatArray]:
    """Inward unit normals and offsets of a strictly convex counter-clockwise polygon.

    Edge ``i`` runs from vertex ``i`` to vertex ``i+1`` (cyclic). For a counter-clockwise
    polygon the interior lies to the left of each edge, so the inward normal is the edge
    direction rotated by +90°: ``n_i = (-e_y, e_x)/|e|``. The signed distance of a point ``p``
    from the edge line is ``n_i·p - c_i`` with ``c_i = n_i·v_i`` (positive inside); this is
    the half-plane form of a convex polygon (e.g. de Berg et al., *Computational Geometry*,
    3rd ed., ch. 1 and 4).

    Args:
        vertices: ``(N, 2)`` vertices [m], counter-clockwise, N >= 3.
        name: Argument name, for error messages.

    Returns:
        ``(normals, offsets)``: ``(N, 2)`` inward unit normals [-], ``(N,)`` offsets [m].

    Raises:
        ValueError: Wrong shape or non-finite coordinates.
        StabilityGeometryError: Degenerate (repeated vertex, collinear, zero area), clockwise
            or non-convex polygon.
    """
    if vertices.ndim != 2 or vertices.shape[1] != 2 or vertices.shape[0] < 3:
        raise ValueError(f"{name} must have shape (N, 2) with N >= 3, got {vertices.shape}")
    if not np.isfinite(vertices).all():
        raise ValueError(f"{name} must be finite")
    edges = np.concatenate((vertices[1:], vertices[:1])) - vertices
    lengths = np.hypot(edges[:, 0], edges[:, 1])
    size = float((vertices.max(axis=0) - vertices.min(axis=0)).max())
    if not lengths.min() > EDGE_RTOL * size:
        raise StabilityGeometryError(name, "degenerate polygon: repeated vertex (zero-length edge)")
    unit = edges / lengths[:, None]
    nxt = np.concatenate((unit[1:], unit[:1]))
    turn = unit[:, 0] * nxt[:, 1] - unit[:, 1] * nxt[:, 0]  # sin of the turn at vertex i+1
    # Strictly convex and counter-clockwise <=> every turn is to the left and the turns add up
    # to one revolution (a pentagram turns left at every corner too, but by 4π in total).
    total_turn = float(np.arctan2(turn, unit[:, 0] * nxt[:, 0] + unit[:, 1] * nxt[:, 1]).sum())
    if not (turn.min() > TURN_RTOL and abs(total_turn - 2.0 * np.pi) < 1e-6):
        if np.abs(turn).max() <= TURN_RTOL:
            detail = "degenerate polygon: zero area (all vertices collinear)"
        elif turn.max() < 0.0 and abs(total_turn + 2.0 * np.pi) < 1e-6:
            detail = "polygon is clockwise; vertices must be counter-clockwise (inside on the left)"
        else:
            detail = (
                "polygon is not strictly convex and counter-clockwise "
                "(collinear vertices, a reflex corner or self-intersection)"
            )
        raise StabilityGeometryError(name, detail)
    normals = np.empty_like(unit)
    normals[:, 0] = -unit[:, 1]
    normals[:, 1] = unit[:, 0]
    offsets = np.einsum("ij,ij->i", normals, vertices)
    return normals, offsets


def edge_name_of(edge_names: tuple[str, ...], index: int | IntArray) -> str | tuple[str, ...]:
    """Edge name(s) of an index or index array; ``""`` for index −1."""
    if isinstance(index, int | np.integer):
        return edge_names[int(index)] if index >= 0 else ""
    return tuple(edge_names[i] if i >= 0 else "" for i in index.tolist())


def argmin_finite(values: FloatArray) -> tuple[FloatArray, IntArray]:
    """Row-wise minimum and its index over the last axis; −1 index where a row has NaN."""
    mins = values.min(axis=-1)  # NaN propagates
    idx = values.argmin(axis=-1)
    return mins, np.where(np.isnan(mins), -1, idx)
