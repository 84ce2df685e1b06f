"""Numba kernels of the layout checks: overlaps of swept boxes, boxes near cut curb edges,
box corners inside a block.

Boxes are [n, 4, 2] corner arrays, counter-clockwise (`sim.geometry.box_corners`), float64 m.
A set of sweeps is flat: sweep k holds boxes `start[k]:start[k + 1]` with their centres
[n, 2], and per sweep its smallest inscribed radius `inner`, largest circumradius `outer` and
the bounds `lo`, `hi` [S, 2] of its centres. Every per-box and per-sweep quantity comes in from
numpy (`sim.generator.layout._Sweep`), so the kernels only compare and add what numpy computed,
in the same order: their decisions are those of the numpy code, bit for bit.

Distances of boxes to curb edges are computed here by another algorithm than GEOS's (shapely),
so `boxes_near_edges` and `points_in_block` leave every box or point whose distance lies
within a tolerance of its threshold to the caller, who asks shapely: what a path is decided to
be is what shapely decides. The
kernels allocate nothing; their numpy twins are in `tests/layout_twins.py`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from sim.geometry import segments_intersect


@njit(cache=True)
def _separated(poly, p, q):
    """Whether an edge normal of box `poly` [4, 2] separates boxes p and q [4, 2] (a product
    and a sum per projection, as `sim.portable_math.dot2` writes them)."""
    for k in range(4):
        nx = poly[(k + 1) % 4, 1] - poly[k, 1]
        ny = -(poly[(k + 1) % 4, 0] - poly[k, 0])
        p_lo, p_hi, q_lo, q_hi = np.inf, -np.inf, np.inf, -np.inf
        for c in range(4):
            u = nx * p[c, 0] + ny * p[c, 1]
            w = nx * q[c, 0] + ny * q[c, 1]
            p_lo, p_hi = min(p_lo, u), max(p_hi, u)
            q_lo, q_hi = min(q_lo, w), max(q_hi, w)
        if p_hi < q_lo or q_hi < p_lo:
            return True
    return False


@njit(cache=True)
def convex4_overlap(p, q):
    """Whether boxes p and q [4, 2] overlap (separating axes; touching counts)."""
    return not (_separated(p, p, q) or _separated(q, p, q))


@njit(cache=True)
def _centre_distance(centres, i, j):
    dx = centres[i, 0] - centres[j, 0]
    dy = centres[i, 1] - centres[j, 1]
    return np.sqrt(dx * dx + dy * dy)


@njit(cache=True)
def _sweeps_overlap(boxes, centres, start, inner, outer, lo, hi, a, b):
    reach = outer[a] + outer[b]
    for d in range(2):
        if max(lo[a, d] - hi[b, d], lo[b, d] - hi[a, d]) > reach:
            return False  # every pair of centres is farther apart than the boxes reach
    touch = inner[a] + inner[b]
    for i in range(start[a], start[a + 1]):
        for j in range(start[b], start[b + 1]):
            dist = _centre_distance(centres, i, j)
            if dist < touch:
                return True  # inscribed circles overlap
            if dist <= reach and convex4_overlap(boxes[i], boxes[j]):
                return True
    return False


@njit(cache=True)
def sweep_pairs_overlap(boxes, centres, start, inner, outer, lo, hi, first, second, out):
    """out[m]: whether some box of sweep first[m] overlaps some box of sweep second[m]."""
    for m in range(first.shape[0]):
        out[m] = _sweeps_overlap(boxes, centres, start, inner, outer, lo, hi, first[m],
                                 second[m])


@njit(cache=True)
def boxes_overlap_sweep(boxes, centres, inner, outer, sweep_boxes, sweep_centres, out):
    """out[i]: whether box i [n, 4, 2] (centre [n, 2], inscribed radius + the sweep's smallest
    `inner` [n], circumradius + the sweep's largest `outer` [n]) overlaps some box of the
    sweep [m, 4, 2]."""
    for i in range(boxes.shape[0]):
        out[i] = False
        for j in range(sweep_boxes.shape[0]):
            dx = centres[i, 0] - sweep_centres[j, 0]
            dy = centres[i, 1] - sweep_centres[j, 1]
            dist = np.sqrt(dx * dx + dy * dy)
            if dist < inner[i] or (dist <= outer[i]
                                   and convex4_overlap(boxes[i], sweep_boxes[j])):
                out[i] = True
                break


@njit(cache=True)
def _inside_box(box, px, py):
    """Whether point p lies in the counter-clockwise box [4, 2] or on its boundary."""
    for k in range(4):
        ax, ay = box[k, 0], box[k, 1]
        bx, by = box[(k + 1) % 4, 0], box[(k + 1) % 4, 1]
        if (bx - ax) * (py - ay) - (by - ay) * (px - ax) < 0.0:
            return False
    return True


@njit(cache=True)
def _point_segment_distance(px, py, ax, ay, bx, by):
    dx, dy = bx - ax, by - ay
    length2 = dx * dx + dy * dy
    t = 0.0
    if length2 > 0.0:
        t = min(max(((px - ax) * dx + (py - ay) * dy) / length2, 0.0), 1.0)
    ex, ey = ax + t * dx - px, ay + t * dy - py
    return np.sqrt(ex * ex + ey * ey)


@njit(cache=True)
def box_segment_distance(box, ax, ay, bx, by):
    """Distance (m) from the box [4, 2] (its area) to segment AB: 0 where they meet."""
    if _inside_box(box, ax, ay) or _inside_box(box, bx, by):
        return 0.0
    best = np.inf
    for k in range(4):
        cx, cy = box[k, 0], box[k, 1]
        dx, dy = box[(k + 1) % 4, 0], box[(k + 1) % 4, 1]
        if segments_intersect(cx, cy, dx, dy, ax, ay, bx, by):
            return 0.0
        best = min(best, _point_segment_distance(cx, cy, ax, ay, bx, by),
                   _point_segment_distance(ax, ay, cx, cy, dx, dy),
                   _point_segment_distance(bx, by, cx, cy, dx, dy))
    return best


@njit(cache=True)
def box_bounds(boxes, lo, hi):
    """lo, hi [n, 2]: the smallest and largest corner coordinates of each box [n, 4, 2]."""
    for i in range(boxes.shape[0]):
        for d in range(2):
            lo[i, d] = min(min(boxes[i, 0, d], boxes[i, 1, d]), min(boxes[i, 2, d],
                                                                   boxes[i, 3, d]))
            hi[i, d] = max(max(boxes[i, 0, d], boxes[i, 1, d]), max(boxes[i, 2, d],
                                                                   boxes[i, 3, d]))


@njit(cache=True)
def boxes_near_edges(boxes, box_lo, box_hi, by_x, edges, reach, tol, near, unsure):
    """Boxes [n, 4, 2] (corner bounds box_lo, box_hi [n, 2]; by_x: their order by box_lo x)
    within reach[e] of edge e [k, 2, 2] get near[i] = True where the distance is below
    reach - tol; where it lies within tol of reach (a distance another algorithm may round to
    the other side), unsure[i] = True instead, for the caller to settle exactly. near and
    unsure are updated, never cleared."""
    n = boxes.shape[0]
    widest = 0.0
    for i in range(n):
        widest = max(widest, box_hi[i, 0] - box_lo[i, 0])
    for e in range(edges.shape[0]):
        ax, ay, bx, by = edges[e, 0, 0], edges[e, 0, 1], edges[e, 1, 0], edges[e, 1, 1]
        grow = reach[e] + tol
        x0, x1 = min(ax, bx) - grow, max(ax, bx) + grow
        y0, y1 = min(ay, by) - grow, max(ay, by) + grow
        # Boxes by_x[k0:] start right of x0 - widest: the others end left of x0.
        k0 = _first_at_least(box_lo, by_x, x0 - widest)
        for k in range(k0, n):
            i = by_x[k]
            if box_lo[i, 0] > x1:
                break
            if near[i] or box_hi[i, 0] < x0 or box_hi[i, 1] < y0 or box_lo[i, 1] > y1:
                continue
            dist = box_segment_distance(boxes[i], ax, ay, bx, by)
            if dist < reach[e] - tol:
                near[i] = True
            elif dist <= reach[e] + tol:
                unsure[i] = True


@njit(cache=True)
def _first_at_least(box_lo, by_x, x):
    """The first position k in by_x with box_lo[by_x[k], 0] >= x (bisection)."""
    lo, hi = 0, by_x.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if box_lo[by_x[mid], 0] < x:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True)
def _ring_distance(ring, px, py):
    """Distance from p to the closed ring [m + 1, 2] (first point repeated last)."""
    best = np.inf
    for k in range(ring.shape[0] - 1):
        best = min(best, _point_segment_distance(px, py, ring[k, 0], ring[k, 1],
                                                 ring[k + 1, 0], ring[k + 1, 1]))
    return best


@njit(cache=True)
def _in_ring(ring, px, py):
    """Whether p lies inside the closed ring (crossings of a ray toward +x, even-odd)."""
    inside = False
    for k in range(ring.shape[0] - 1):
        ax, ay, bx, by = ring[k, 0], ring[k, 1], ring[k + 1, 0], ring[k + 1, 1]
        if (ay > py) != (by > py) and px < ax + (py - ay) * (bx - ax) / (by - ay):
            inside = not inside
    return inside


@njit(cache=True)
def _above(d, threshold, tol):
    """1 if d > threshold, 0 if not, -1 where d lies within tol of it (too close to tell)."""
    if d > threshold + tol:
        return 1
    return 0 if d < threshold - tol else -1


@njit(cache=True)
def points_in_block(points, ring, radius, tol):
    """Whether every point [n, 2] lies in the block polygon (closed ring [m + 1, 2]) (+)
    disk(radius) by at least 1e-6 (inside points at least 1e-6 - radius from the ring, outside
    points at most radius - 1e-6): 1 yes, 0 no, -1 where some point's distance to the ring lies
    within tol of its threshold, or within tol of the ring where being inside or outside
    decides (for the caller to settle exactly)."""
    verdict = 1
    for k in range(points.shape[0]):
        px, py = points[k, 0], points[k, 1]
        d = _ring_distance(ring, px, py)
        ok_in = 1 if radius >= 1e-6 else _above(d, 1e-6 - radius, tol)
        ok_out = 0
        if radius > 1e-6:
            beyond = _above(d, radius - 1e-6, tol)
            ok_out = -1 if beyond < 0 else 1 - beyond
        if d <= tol:
            ok = ok_in if ok_in == ok_out else -1
        else:
            ok = ok_in if _in_ring(ring, px, py) else ok_out
        if ok == 0:
            return 0
        if ok < 0:
            verdict = -1
    return verdict


@njit(cache=True)
def points_along(line, parts, dist, out):
    """out[k] [n, 2]: the point dist[k] m (ascending, >= 0) along the polyline of parts
    `line[parts[c]:parts[c + 1]]` [m, 2], as GEOS interpolates (`shapely.line_interpolate_point`
    on a LineString or MultiLineString): segment lengths summed from the start part by part (the
    gaps between parts count nothing), the point `frac` into its segment at
    (p1 - p0) * frac + p0, a part's end where the distance ends exactly there, the last point
    past the end. One pass for all points (GEOS walks from the start for each)."""
    c, i, total = 0, parts[0], 0.0
    last = parts[parts.shape[0] - 1] - 1
    for k in range(dist.shape[0]):
        d = dist[k]
        if d <= 0.0:
            out[k, 0], out[k, 1] = line[parts[0], 0], line[parts[0], 1]
            continue
        at = -1  # the vertex the point is, or -1: on segment i at `frac`
        frac = 0.0
        while True:
            if c == parts.shape[0] - 1:
                at = last
                break
            if i >= parts[c + 1] - 1:  # the end of part c
                if total == d:
                    at = i
                    break
                c += 1
                if c < parts.shape[0] - 1:
                    i = parts[c]
                continue
            dx, dy = line[i + 1, 0] - line[i, 0], line[i + 1, 1] - line[i, 1]
            seg = np.sqrt(dx * dx + dy * dy)
            if total + seg > d:
                frac = (d - total) / seg
                break
            total += seg
            i += 1
        if at < 0 and frac <= 0.0:
            at = i
        elif at < 0 and frac >= 1.0:
            at = i + 1
        if at >= 0:
            out[k, 0], out[k, 1] = line[at, 0], line[at, 1]
        else:
            out[k, 0] = (line[i + 1, 0] - line[i, 0]) * frac + line[i, 0]
            out[k, 1] = (line[i + 1, 1] - line[i, 1]) * frac + line[i, 1]
