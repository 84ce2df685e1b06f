"""WOSAC interaction features: distance to the nearest object (rounded boxes) and time to
collision, with the float32 box corners of the official code."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sim.realism.config import (
    CORNER_ROUNDING_FACTOR,
    EXTREMELY_LARGE_DISTANCE,
    F32,
    MAX_HEADING_DIFF_RAD,
    MAX_HEADING_DIFF_SMALL_OVERLAP_RAD,
    MAXIMUM_TIME_TO_COLLISION_S,
    SMALL_OVERLAP_THRESHOLD_M,
)

# ----------------------------------------------------------------------------- boxes


def box_corners(x, y, z, length, width, height, heading) -> np.ndarray:
    """Bottom corners [..., 4, 3] (counter-clockwise from front-left), float32.

    Arguments broadcast together; the official `get_upright_3d_box_corners` order and formula.
    A float32 copy of `sim.geometry.box_corners`, kept because WOSAC equality needs the
    official float32 operation order.
    """
    x, y, z, length, width, height, heading = np.broadcast_arrays(
        *(np.asarray(v, F32) for v in (x, y, z, length, width, height, heading)))
    c, s = np.cos(heading), np.sin(heading)
    l2, w2, h2 = length * F32(0.5), width * F32(0.5), height * F32(0.5)
    out = np.empty(x.shape + (4, 3), F32)
    for k, (sl, sw) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1))):
        lx, ly = l2 * F32(sl), w2 * F32(sw)
        out[..., k, 0] = c * lx - s * ly + x
        out[..., k, 1] = s * lx + c * ly + y
        out[..., k, 2] = z - h2
    return out


def rounded_box_shrink(length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """How far each side of a box is pulled in to get its rectangular core, m, float32.

    A rounded box is the set of points within this distance of its core (official: half the
    smaller side times the rounding factor 0.7).
    """
    return np.minimum(length, width) * F32(CORNER_ROUNDING_FACTOR) / F32(2)


# ----------------------------------------------------------------------------- object distances


@njit(cache=True, error_model="numpy")
def _downmost_edge(px, py, sign):
    """Lowest corner (first on ties) of the quad sign * (px, py) and its next edge's direction."""
    k = 0
    for i in range(1, 4):
        if sign * py[i] < sign * py[k]:
            k = i
    j = (k + 1) % 4
    ex, ey = sign * (px[j] - px[k]), sign * (py[j] - py[k])
    norm = math.sqrt(ex * ex + ey * ey)
    return k, ex / norm, ey / norm


@njit(cache=True, error_model="numpy")
def convex_box_distance(ax, ay, bx, by, px, py):
    """Signed distance between two quads (corners [4] x, y, counter-clockwise), m.

    The distance of the origin to the Minkowski sum A + (-B), negative when they overlap: the
    octagon is merged from both boxes' edges starting at their lowest vertices (as officially),
    and the distance is the minimum over its vertices and the edges the origin projects onto.
    px, py are scratch arrays [8].
    """
    s1, d1x, d1y = _downmost_edge(ax, ay, 1.0)
    s2, d2x, d2y = _downmost_edge(bx, by, -1.0)
    box1_leads = d1x * d2y - d1y * d2x >= 0.0
    for k in range(8):
        # One box advances at even merge steps, the other at odd ones.
        lead, lag = (k + 1) // 2, k // 2
        i1, i2 = (lead, lag) if box1_leads else (lag, lead)
        px[k] = ax[(i1 + s1) % 4] - bx[(i2 + s2) % 4]
        py[k] = ay[(i1 + s1) % 4] - by[(i2 + s2) % 4]
    inside = True
    best = np.inf
    for k in range(8):
        j = (k + 1) % 8
        ex, ey = px[j] - px[k], py[j] - py[k]
        length = math.sqrt(ex * ex + ey * ey)
        tx, ty = ex / length, ey / length
        vx, vy = -px[k], -py[k]
        # Positive when the origin is on the outer (right) side of this counter-clockwise edge.
        perp = ty * vx - tx * vy
        if not perp <= 0.0:
            inside = False
        along = (tx * vx + ty * vy) / length
        if along >= 0.0 and along <= 1.0:
            best = min(best, abs(perp))
        best = min(best, math.sqrt(vx * vx + vy * vy))
    return -best if inside else best


@njit(cache=True, error_model="numpy")
def _nearest_object_kernel(corners, centre, radius, shrink, valid, evaluated, out):
    """out[s, e, t] = min over other objects of the rounded-box signed distance (float32).

    corners [S, N, F, 2, 4] (x row, y row) of the box cores; centre [S, N, F, 2]; radius [N]
    bounds each rounded box (pruning only); shrink [N]; valid [S, N, F]; evaluated int64 [E].
    Pairs with an invalid box, and the object itself, count as 1e10, as officially.
    """
    S, N, F = valid.shape[0], valid.shape[1], valid.shape[2]
    px, py = np.empty(8), np.empty(8)
    for s in range(S):
        for ei in range(evaluated.shape[0]):
            e = evaluated[ei]
            for t in range(F):
                best = EXTREMELY_LARGE_DISTANCE
                if valid[s, e, t]:
                    for j in range(N):
                        if j == e or not valid[s, j, t]:
                            continue
                        dx = centre[s, j, t, 0] - centre[s, e, t, 0]
                        dy = centre[s, j, t, 1] - centre[s, e, t, 1]
                        # Skip pairs whose bounding circles are already farther than the best.
                        if math.sqrt(dx * dx + dy * dy) - radius[e] - radius[j] > best + 1e-3:
                            continue
                        d = convex_box_distance(
                            corners[s, e, t, 0], corners[s, e, t, 1],
                            corners[s, j, t, 0], corners[s, j, t, 1], px, py,
                        ) - shrink[e] - shrink[j]
                        best = min(best, d)
                out[s, ei, t] = best


def distance_to_nearest_object(x, y, heading, length, width, valid, evaluated) -> np.ndarray:
    """Signed distance (m) of each evaluated object to the nearest other object, float32 [S, E, F].

    Boxes have rounded corners (rounding factor 0.7); negative means overlap. x, y, heading,
    valid are [S, N, F]; length, width [N]; evaluated int64 [E] indices into N.
    """
    shrink = rounded_box_shrink(length, width)
    core_l, core_w = ((side - F32(2) * shrink)[:, None] for side in (length, width))
    core = box_corners(x, y, 0.0, core_l, core_w, 0.0, heading)[..., :2]
    radius = 0.5 * np.hypot(length.astype(np.float64), width.astype(np.float64))
    centre = np.stack([x, y], axis=-1).astype(np.float64)
    out = np.empty((x.shape[0], evaluated.size, x.shape[2]), F32)
    rows = np.ascontiguousarray(np.swapaxes(core, -1, -2), np.float64)  # [S, N, F, 2, 4]
    _nearest_object_kernel(rows, centre, radius, shrink.astype(np.float64),
                           np.ascontiguousarray(valid), evaluated.astype(np.int64), out)
    return out


# ----------------------------------------------------------------------------- time to collision


def time_to_collision(x, y, heading, speed, length, width, valid, evaluated) -> np.ndarray:
    """Time (s) until each evaluated object hits the object it follows, float32 [S, E, F].

    Constant speeds; the followed object is the nearest one ahead (front-to-back gap > 0) that
    overlaps the ego's lateral trail and points within 75 deg of the ego heading (10 deg when
    the lateral overlap is under 0.5 m). No such object, or no closing speed: 5 s (the cap).
    x, y, heading, speed (m/s), valid [S, N, F]; length, width [N]; evaluated [E]. The
    heading difference is not wrapped and the ego's own validity is not checked, as officially.
    """
    # Work in [S, F, E, N]: evaluated objects against every object at each step.
    xt, yt, ht, vt, st = (np.moveaxis(a, 1, 2) for a in (x, y, heading, valid, speed))
    half_l, half_w = length * F32(0.5), width * F32(0.5)
    ex, ey, eh = (a[:, :, evaluated, None] for a in (xt, yt, ht))
    yaw_diff = np.abs(ht[:, :, None, :] - eh)
    c, s = np.abs(np.cos(yaw_diff)), np.abs(np.sin(yaw_diff))
    long_offset = half_l * c + half_w * s
    lat_offset = half_l * s + half_w * c
    dx, dy = xt[:, :, None, :] - ex, yt[:, :, None, :] - ey
    cos_e, sin_e = np.cos(-eh), np.sin(-eh)
    rel_x = cos_e * dx - sin_e * dy
    rel_y = sin_e * dx + cos_e * dy
    long_distance = rel_x - half_l[evaluated, None] - long_offset
    lat_overlap = np.abs(rel_y) - half_w[evaluated, None] - lat_offset
    following = ((long_distance > 0) & (yaw_diff <= F32(MAX_HEADING_DIFF_RAD))
                 & (lat_overlap < 0)
                 & ((lat_overlap < -F32(SMALL_OVERLAP_THRESHOLD_M))
                    | (yaw_diff <= F32(MAX_HEADING_DIFF_SMALL_OVERLAP_RAD))))
    usable = vt[:, :, None, :] & following
    masked = long_distance + (F32(1) - usable.astype(F32)) * F32(EXTREMELY_LARGE_DISTANCE)
    ahead = np.argmin(masked, axis=-1)[..., None]
    gap = np.take_along_axis(masked, ahead, axis=-1)[..., 0]
    ahead_speed = np.take_along_axis(np.broadcast_to(st[:, :, None, :], masked.shape), ahead,
                                     axis=-1)[..., 0]
    closing = st[:, :, evaluated] - ahead_speed
    cap = F32(MAXIMUM_TIME_TO_COLLISION_S)
    with np.errstate(divide="ignore", invalid="ignore"):
        ttc = np.where(closing > 0, np.minimum(gap / closing, cap), cap)
    return np.ascontiguousarray(np.moveaxis(ttc, 1, 2), F32)
