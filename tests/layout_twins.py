"""Plain numpy twins of the layout checks' numba kernels (`sim.generator.layout_kernels`).

Sweep overlaps are whole-array numpy (every pair of boxes at once, the separating-axis test of
`sim.generator.geometry.convex_overlap`); box-to-segment distances are the textbook minimum over
corners and edge end points, with 0 where the box and the segment meet.
"""

from __future__ import annotations

import numpy as np

from sim.generator import geometry as g


def _norm(v: np.ndarray) -> np.ndarray:
    return np.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1])


def sweeps_overlap_numpy(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether some box of a [n, 4, 2] overlaps some box of b [m, 4, 2], with the same
    shortcuts (centre bounds, inscribed circles, circumcircles) as the kernel."""
    ca, cb = a.mean(1), b.mean(1)
    inner = _norm(a[:, 1] - a[:, 2]).min() / 2 + _norm(b[:, 1] - b[:, 2]).min() / 2
    outer = _norm(a - ca[:, None]).max() + _norm(b - cb[:, None]).max()
    if (np.maximum(ca.min(0) - cb.max(0), cb.min(0) - ca.max(0)) > outer).any():
        return False
    d = _norm(ca[:, None] - cb[None])
    if (d < inner).any():
        return True
    ia, ib = np.nonzero(d <= outer)
    return bool(ia.size) and bool(g.convex_overlap(a[ia], b[ib]).any())


def overlap_each_numpy(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per box of a [n, 4, 2]: whether it overlaps some box of b [m, 4, 2]."""
    return np.array([sweeps_overlap_numpy(a[i:i + 1], b) for i in range(len(a))], bool)


def _point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances [n] of points p [n, 2] to segments a -> b ([n, 2] or [2])."""
    d = b - a
    length2 = np.sum(d * d, -1)
    t = np.where(length2 > 0, np.sum((p - a) * d, -1) / np.where(length2 > 0, length2, 1), 0)
    return np.hypot(*(a + np.clip(t, 0, 1)[..., None] * d - p).T)


def box_segment_distance_numpy(boxes: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """Distances [n] of boxes [n, 4, 2] (their areas) to the segment seg [2, 2]."""
    a, b = seg
    nxt = np.roll(boxes, -1, axis=1)
    best = np.min([_point_segment(boxes[:, k], a, b) for k in range(4)]
                  + [_point_segment(np.broadcast_to(e, (len(boxes), 2)), boxes[:, k], nxt[:, k])
                     for k in range(4) for e in (a, b)], axis=0)
    # The segment as a flat polygon: its normal and the boxes' edge normals separate them
    # unless they meet.
    meets = g.convex_overlap(boxes, np.broadcast_to(np.stack([a, b, b, a]), boxes.shape))
    return np.where(meets, 0.0, best)


def points_in_block_numpy(points: np.ndarray, ring: np.ndarray, radius: float,
                          tol: float) -> int:
    """`points_in_block` written plainly: signed distances of all points to the ring at once
    (negative inside, by even-odd crossings), then which thresholds are too close to tell."""
    a, b = ring[:-1], ring[1:]
    d = np.min([_point_segment(points, a[k], b[k]) for k in range(len(a))], axis=0)
    py, px = points[:, 1:2], points[:, 0:1]
    with np.errstate(divide="ignore", invalid="ignore"):  # level edges never cross the ray
        crosses = ((a[:, 1] > py) != (b[:, 1] > py)) & (
            px < a[:, 0] + (py - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1]))
    inside = crosses.sum(1) % 2 == 1
    if radius >= 1e-6:
        ok_in = np.ones(len(d), int)
    else:
        ok_in = np.where(d > 1e-6 - radius + tol, 1,
                         np.where(d < 1e-6 - radius - tol, 0, -1))
    if radius > 1e-6:
        ok_out = np.where(d < radius - 1e-6 - tol, 1,
                          np.where(d > radius - 1e-6 + tol, 0, -1))
    else:
        ok_out = np.zeros(len(d), int)
    ok = np.where(d <= tol, np.where(ok_in == ok_out, ok_in, -1),
                  np.where(inside, ok_in, ok_out))
    return 0 if (ok == 0).any() else (-1 if (ok < 0).any() else 1)


def points_along_numpy(line: np.ndarray, parts: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """`points_along` point by point: walk the parts' segments (and each part's end) from the
    start until the distance falls in a segment or ends exactly at a part's end."""
    steps = []  # (vertex, its segment's length or None at a part's end, length before it)
    total = 0.0
    for c in range(len(parts) - 1):
        for i in range(parts[c], parts[c + 1] - 1):
            d = line[i + 1] - line[i]
            seg = float(np.sqrt(d[0] * d[0] + d[1] * d[1]))
            steps.append((i, seg, total))
            total += seg
        steps.append((parts[c + 1] - 1, None, total))
    out = []
    for x in dist:
        point = line[parts[-1] - 1]
        for i, seg, before in steps:
            if x <= 0:
                point = line[parts[0]]
            elif seg is None and before == x:
                point = line[i]
            elif seg is not None and before + seg > x:
                frac = (x - before) / seg
                point = line[i] if frac <= 0 else line[i + 1] if frac >= 1 else \
                    (line[i + 1] - line[i]) * frac + line[i]
            else:
                continue
            break
        out.append(point)
    return np.array(out)
