"""Plane geometry for the generator: path pieces, oriented boxes, convex regions (numpy).

Everything is float64 in metres and radians. Boxes are given by centre (x, y), heading, length
(along the heading) and width; their corners come out counter-clockwise. Convex polygons are
[k, 2] arrays of vertices in counter-clockwise order.
"""

from __future__ import annotations

import numpy as np

from sim import portable_math as pm

PATH_SPACING_M = 0.25


def unit(angle: float) -> np.ndarray:
    return np.array([pm.cos(angle), pm.sin(angle)])


def left_normal(d: np.ndarray) -> np.ndarray:
    return np.array([-d[1], d[0]])


# ----------------------------------------------------------------------------- path pieces
# A piece returns dense samples (x, y, heading, curvature) [n, 4] including both ends.


def line_piece(p0: np.ndarray, p1: np.ndarray, spacing: float = PATH_SPACING_M) -> np.ndarray:
    length = float(np.hypot(*(p1 - p0)))
    n = max(2, int(np.ceil(length / spacing)) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    xy = p0 + t * (p1 - p0)
    heading = pm.arctan2(p1[1] - p0[1], p1[0] - p0[0])
    return np.column_stack([xy, np.full(n, heading), np.zeros(n)])


def arc_piece(center: np.ndarray, radius: float, start_angle: float, sweep: float,
              spacing: float = PATH_SPACING_M) -> np.ndarray:
    """Arc around `center` from polar angle `start_angle`, turning by `sweep` (rad, signed)."""
    n = max(2, int(np.ceil(abs(sweep) * radius / spacing)) + 1)
    a = start_angle + np.linspace(0.0, sweep, n)
    side = np.sign(sweep)
    xy = center + radius * np.column_stack([pm.cos(a), pm.sin(a)])
    return np.column_stack([xy, a + side * np.pi / 2, np.full(n, side / radius)])


def lane_change_piece(p0: np.ndarray, heading: float, length: float, shift: float,
                      spacing: float = PATH_SPACING_M) -> np.ndarray:
    """Quintic lateral blend: moves `shift` m to the left over `length` m with zero slope and
    curvature at both ends (a smooth lane change)."""
    n = max(2, int(np.ceil(length / spacing)) + 1)
    tau = np.linspace(0.0, 1.0, n)
    # Powers as products: `np.power` runs CPU-dependent code (see `sim.portable_math`).
    tau2 = tau * tau
    tau3 = tau2 * tau
    q = tau3 * (10 - 15 * tau + 6 * tau2)
    dq = 30 * tau2 * (1 - 2 * tau + tau2) / length
    ddq = 60 * tau * (1 - 3 * tau + 2 * tau2) / (length * length)
    slope, bend = shift * dq, shift * ddq
    d, nrm = unit(heading), left_normal(unit(heading))
    xy = p0 + np.outer(tau * length, d) + np.outer(shift * q, nrm)
    grade = 1 + slope * slope
    kappa = bend / (grade * np.sqrt(grade))
    return np.column_stack([xy, heading + pm.arctan(slope), kappa])


def turn_pieces(p0: np.ndarray, h0: np.ndarray, p1: np.ndarray, h1: np.ndarray,
                radius: float | None = None) -> list[np.ndarray]:
    """Line-arc-line from (p0, direction h0) to (p1, direction h1), tangent-continuous, with an
    arc of `radius` (default: the largest the two lines allow). A line when directions agree."""
    cross = h0[0] * h1[1] - h0[1] * h1[0]
    if abs(cross) < 1e-9:
        return [line_piece(p0, p1)]
    # p0 + t h0 = p1 - r h1
    t, r = pm.solve2(np.column_stack([h0, h1]), p1 - p0)
    if t <= 0 or r <= 0:
        raise ValueError("turn lines do not meet ahead of both ends")
    theta = float(pm.arctan2(cross, pm.dot2(h0, h1)))
    tangent = min(t, r) if radius is None else min(t, r, radius * pm.tan(abs(theta) / 2))
    radius = tangent / pm.tan(abs(theta) / 2)
    x = p0 + t * h0
    a0, a1 = x - tangent * h0, x + tangent * h1
    side = np.sign(theta)
    center = a0 + side * radius * left_normal(h0)
    start = float(pm.arctan2(*(a0 - center)[::-1]))
    pieces = []
    if t - tangent > 1e-6:
        pieces.append(line_piece(p0, a0))
    pieces.append(arc_piece(center, radius, start, theta))
    if r - tangent > 1e-6:
        pieces.append(line_piece(a1, p1))
    return pieces


def unwrap(angles: np.ndarray) -> np.ndarray:
    """`np.unwrap` of a 1-d array (rad), its values bit for bit; most paths never turn by pi
    between samples, and then the corrections are all zero, which `np.unwrap` takes a dozen
    array passes to find (the sum with those zeros stays: it turns -0.0 into 0.0)."""
    angles = np.asarray(angles)
    if angles.dtype == np.float64 and angles.size and (np.abs(np.diff(angles)) < np.pi).all():
        out = angles.copy()
        out[1:] = angles[1:] + 0.0
        return out
    return np.unwrap(angles)


def join_pieces(pieces: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate pieces (dropping repeated joints); returns samples [n, 4] and arc length [n]."""
    parts = [pieces[0]] + [p[1:] for p in pieces[1:]]
    samples = np.concatenate(parts)
    samples[:, 2] = unwrap(samples[:, 2])
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(samples[:, :2], axis=0).T))])
    return samples, s


def coarsen(points: np.ndarray, max_spacing: float = 2.0) -> np.ndarray:
    """Subsample a dense polyline [n, 2] to at most `max_spacing` m between kept points, keeping
    every point where the direction turns (so arcs stay smooth) and both ends."""
    seg = np.hypot(*np.diff(points, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    keep = np.zeros(len(points), bool)
    keep[[0, -1]] = True
    keep[np.unique(np.searchsorted(s, np.arange(0.0, s[-1], max_spacing)))] = True
    heading = unwrap(pm.arctan2(*np.diff(points, axis=0).T[::-1]))
    turn = np.concatenate([[0.0], np.abs(np.diff(heading)), [0.0]])
    # Keep about one point per 5 degrees of turning.
    step = np.floor(np.cumsum(turn) / np.deg2rad(5.0))
    keep[np.concatenate([[True], np.diff(step) > 0])] = True
    return points[keep]


# ----------------------------------------------------------------------------- convex polygons


def _edge_normals(poly: np.ndarray) -> np.ndarray:
    """Outward normals [..., k, 2] of counter-clockwise convex polygons [..., k, 2]."""
    e = np.roll(poly, -1, axis=-2) - poly
    return np.stack([e[..., 1], -e[..., 0]], -1)


def _project(axes: np.ndarray, points: np.ndarray) -> np.ndarray:
    # axes [..., k, 2] . points [..., j, 2] -> [..., k, j], written out (no einsum or BLAS).
    return pm.dot2(axes[..., :, None, :], points[..., None, :, :])


def convex_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether convex polygons a [..., k, 2] and b [..., m, 2] overlap (separating axes;
    touching counts as overlap)."""
    axes = np.concatenate([_edge_normals(a), _edge_normals(b)], axis=-2)
    pa = _project(axes, a)
    pb = _project(axes, b)
    separated = (pa.max(-1) < pb.min(-1)) | (pb.max(-1) < pa.min(-1))
    return ~separated.any(-1)
