"""Geometry kernels: oriented boxes, separating-axis overlap, segment crossing, grid hashing.

Units: metres and radians in a world frame; a box is (x, y, heading, length, width) with length
along the heading. Scalar kernels take and return plain numbers so callers can inline them in
their own loops without allocating; the grid builders fill arrays the caller allocated.

A uniform grid over a world's road segments is a CSR table: cell c (row-major, `iy * nx + ix`)
holds items `items[start[c]:start[c + 1]]`. Segments go into every cell their bounding box touches
(for exact off-road queries) or only into the cell of their midpoint (for observations, where each
segment must be seen once).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba.extending import register_jitable

from sim import portable_math as pm


@register_jitable
def wrap_angle(a):
    """Angle(s) wrapped to [-pi, pi), rad: numpy arrays or numbers from Python, numbers inside
    kernels (register_jitable: the same lines are compiled into the calling kernel)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


def box_corners(x, y, heading, length, width) -> np.ndarray:
    """Corners [..., 4, 2] of oriented boxes (arguments broadcast), float64, counter-clockwise
    from front-left: `box_corner_points` on arrays."""
    x, y, heading, length, width = np.broadcast_arrays(
        *(np.asarray(v, np.float64) for v in (x, y, heading, length, width)))
    p = box_corner_points(x, y, pm.cos(heading), pm.sin(heading), length, width)
    return np.stack([np.stack(p[0::2], -1), np.stack(p[1::2], -1)], -1)


@njit(cache=True)
def _separated_on_axis(ax, ay, dx, dy, c1, s1, hl1, hw1, c2, s2, hl2, hw2):
    # Half-extents of both boxes projected on the axis versus the projected centre distance.
    r1 = hl1 * abs(c1 * ax + s1 * ay) + hw1 * abs(-s1 * ax + c1 * ay)
    r2 = hl2 * abs(c2 * ax + s2 * ay) + hw2 * abs(-s2 * ax + c2 * ay)
    return abs(dx * ax + dy * ay) > r1 + r2


@njit(cache=True)
def boxes_overlap(x1, y1, h1, l1, w1, x2, y2, h2, l2, w2):
    """Whether two oriented boxes overlap (touching counts), by the separating-axis theorem.

    Two rectangles are disjoint iff some edge normal of either separates them, so four axes
    (each box's heading and its normal) suffice.
    """
    dx, dy = x2 - x1, y2 - y1
    c1, s1 = math.cos(h1), math.sin(h1)
    c2, s2 = math.cos(h2), math.sin(h2)
    hl1, hw1, hl2, hw2 = 0.5 * l1, 0.5 * w1, 0.5 * l2, 0.5 * w2
    if _separated_on_axis(c1, s1, dx, dy, c1, s1, hl1, hw1, c2, s2, hl2, hw2):
        return False
    if _separated_on_axis(-s1, c1, dx, dy, c1, s1, hl1, hw1, c2, s2, hl2, hw2):
        return False
    if _separated_on_axis(c2, s2, dx, dy, c1, s1, hl1, hw1, c2, s2, hl2, hw2):
        return False
    if _separated_on_axis(-s2, c2, dx, dy, c1, s1, hl1, hw1, c2, s2, hl2, hw2):
        return False
    return True


@njit(cache=True)
def _orient(ax, ay, bx, by, cx, cy):
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


@njit(cache=True)
def _within_bbox(ax, ay, bx, by, px, py):
    return min(ax, bx) <= px <= max(ax, bx) and min(ay, by) <= py <= max(ay, by)


@njit(cache=True)
def segments_intersect(ax, ay, bx, by, cx, cy, dx, dy):
    """Whether segments AB and CD share a point (touching and collinear overlap count)."""
    d1 = _orient(cx, cy, dx, dy, ax, ay)
    d2 = _orient(cx, cy, dx, dy, bx, by)
    d3 = _orient(ax, ay, bx, by, cx, cy)
    d4 = _orient(ax, ay, bx, by, dx, dy)
    straddle_cd = (d1 > 0 and d2 < 0) or (d1 < 0 and d2 > 0)
    if straddle_cd and ((d3 > 0 and d4 < 0) or (d3 < 0 and d4 > 0)):
        return True
    if d1 == 0 and _within_bbox(cx, cy, dx, dy, ax, ay):
        return True
    if d2 == 0 and _within_bbox(cx, cy, dx, dy, bx, by):
        return True
    if d3 == 0 and _within_bbox(ax, ay, bx, by, cx, cy):
        return True
    if d4 == 0 and _within_bbox(ax, ay, bx, by, dx, dy):
        return True
    return False


@register_jitable
def box_corner_points(x, y, c, s, length, width):
    """Corners (x0, y0, ..., x3, y3) of a box heading along (c, s) = (cos, sin), counter-clockwise
    from front-left: the one formula of box corners (numbers in kernels, arrays from Python)."""
    hl, hw = 0.5 * length, 0.5 * width
    return (x + c * hl - s * hw, y + s * hl + c * hw, x - c * hl - s * hw, y - s * hl + c * hw,
            x - c * hl + s * hw, y - s * hl - c * hw, x + c * hl + s * hw, y + s * hl - c * hw)


@njit(cache=True)
def corners_edge_crosses_segment(corners, sx0, sy0, sx1, sy1):
    """Whether any edge of the box with `corners` (from `box_corner_points`) meets segment S."""
    px0, py0, px1, py1, px2, py2, px3, py3 = corners
    return (segments_intersect(px0, py0, px1, py1, sx0, sy0, sx1, sy1)
            or segments_intersect(px1, py1, px2, py2, sx0, sy0, sx1, sy1)
            or segments_intersect(px2, py2, px3, py3, sx0, sy0, sx1, sy1)
            or segments_intersect(px3, py3, px0, py0, sx0, sy0, sx1, sy1))


@njit(cache=True)
def box_edge_crosses_segment(x, y, heading, length, width, sx0, sy0, sx1, sy1):
    """Whether any of the 4 edges of a box meets segment S (a segment wholly inside does not)."""
    corners = box_corner_points(x, y, math.cos(heading), math.sin(heading), length, width)
    return corners_edge_crosses_segment(corners, sx0, sy0, sx1, sy1)


@njit(cache=True)
def boxes_overlap_many(a, b, out):
    """Elementwise `boxes_overlap` of a[k], b[k] ([K, 5]: x, y, heading, l, w) -> out[K]."""
    for k in range(a.shape[0]):
        out[k] = boxes_overlap(a[k, 0], a[k, 1], a[k, 2], a[k, 3], a[k, 4],
                               b[k, 0], b[k, 1], b[k, 2], b[k, 3], b[k, 4])


@njit(cache=True)
def segments_intersect_many(p, q, out):
    """Elementwise `segments_intersect` of p[k] and q[k] ([K, 4]: x0, y0, x1, y1) -> out[K]."""
    for k in range(p.shape[0]):
        out[k] = segments_intersect(p[k, 0], p[k, 1], p[k, 2], p[k, 3],
                                    q[k, 0], q[k, 1], q[k, 2], q[k, 3])


@njit(cache=True)
def cell_of(x, y, origin_x, origin_y, cell_m, nx, ny):
    """(ix, iy) of the grid cell holding point (x, y), clamped to the grid."""
    ix = int(math.floor((x - origin_x) / cell_m))
    iy = int(math.floor((y - origin_y) / cell_m))
    return min(max(ix, 0), nx - 1), min(max(iy, 0), ny - 1)


@njit(cache=True)
def _segment_cells(seg, k, origin_x, origin_y, cell_m, nx, ny, by_midpoint):
    x0, y0, x1, y1 = seg[k, 0], seg[k, 1], seg[k, 2], seg[k, 3]
    if by_midpoint:
        ix, iy = cell_of(0.5 * (x0 + x1), 0.5 * (y0 + y1), origin_x, origin_y, cell_m, nx, ny)
        return ix, ix, iy, iy
    ix0, iy0 = cell_of(min(x0, x1), min(y0, y1), origin_x, origin_y, cell_m, nx, ny)
    ix1, iy1 = cell_of(max(x0, x1), max(y0, y1), origin_x, origin_y, cell_m, nx, ny)
    return ix0, ix1, iy0, iy1


@njit(cache=True)
def grid_count(seg, origin_x, origin_y, cell_m, nx, ny, by_midpoint, counts):
    """Add to counts[nx * ny] the number of segments ([S, 4]) registered in each cell."""
    for k in range(seg.shape[0]):
        ix0, ix1, iy0, iy1 = _segment_cells(seg, k, origin_x, origin_y, cell_m, nx, ny, by_midpoint)
        for iy in range(iy0, iy1 + 1):
            for ix in range(ix0, ix1 + 1):
                counts[iy * nx + ix] += 1


@njit(cache=True)
def grid_fill(seg, origin_x, origin_y, cell_m, nx, ny, by_midpoint, start, cursor, items):
    """Fill items (CSR with `start`, from `grid_count`) with segment indices, in segment order.

    `cursor[nx * ny]` is scratch, overwritten.
    """
    for c in range(nx * ny):
        cursor[c] = start[c]
    for k in range(seg.shape[0]):
        ix0, ix1, iy0, iy1 = _segment_cells(seg, k, origin_x, origin_y, cell_m, nx, ny, by_midpoint)
        for iy in range(iy0, iy1 + 1):
            for ix in range(ix0, ix1 + 1):
                c = iy * nx + ix
                items[cursor[c]] = k
                cursor[c] += 1


def build_grid(seg: np.ndarray, origin_x: float, origin_y: float, cell_m: float, nx: int,
               ny: int, by_midpoint: bool) -> tuple[np.ndarray, np.ndarray]:
    """CSR grid (start [nx*ny + 1] int64, items int32) of segments [S, 4] float64."""
    counts = np.zeros(nx * ny, np.int64)
    grid_count(seg, origin_x, origin_y, cell_m, nx, ny, by_midpoint, counts)
    start = np.zeros(nx * ny + 1, np.int64)
    np.cumsum(counts, out=start[1:])
    items = np.empty(int(start[-1]), np.int32)
    grid_fill(seg, origin_x, origin_y, cell_m, nx, ny, by_midpoint, start,
              np.empty(nx * ny, np.int64), items)
    return start, items


@njit(cache=True)
def _point_line_distance(px, py, ax, ay, bx, by):
    vx, vy = bx - ax, by - ay
    norm = math.sqrt(vx * vx + vy * vy)
    if norm == 0.0:
        return math.sqrt((px - ax) ** 2 + (py - ay) ** 2)
    return abs(vx * (py - ay) - vy * (px - ax)) / norm


@njit(cache=True)
def decimate_polyline(px, py, tolerance_m, max_length_m, keep):
    """Mark in keep[n] the points of a polyline kept by greedy simplification.

    From each kept point, the next kept point is the farthest one such that every point in
    between lies within `tolerance_m` of the chord and the chord is at most `max_length_m` long.
    The first and last points are always kept. Observations then see a few long segments instead
    of hundreds of 0.5 m pieces.
    """
    n = px.shape[0]
    for i in range(n):
        keep[i] = False
    keep[0] = True
    keep[n - 1] = True
    anchor = 0
    while anchor < n - 1:
        best = anchor + 1
        for j in range(anchor + 2, n):
            if math.sqrt((px[j] - px[anchor]) ** 2 + (py[j] - py[anchor]) ** 2) > max_length_m:
                break
            ok = True
            for m in range(anchor + 1, j):
                d = _point_line_distance(px[m], py[m], px[anchor], py[anchor], px[j], py[j])
                if d > tolerance_m:
                    ok = False
                    break
            if not ok:
                break
            best = j
        keep[best] = True
        anchor = best
