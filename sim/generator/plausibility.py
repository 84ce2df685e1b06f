"""The generator's own last line of defence: find agents whose logged tracks break a
plausibility rule, so the scene drops them instead of shipping a violation.

Inputs are the final tracks [A, T] (x, y, heading in m / rad, valid) exactly as stored (float32
values read as float64), so what passes here is what downstream code sees.
"""

from __future__ import annotations

import numpy as np

from sim import portable_math as pm
from sim.generator import geometry as g
from sim.geometry import box_corners

MAX_ACCEL_MPS2 = 4.0
ACCEL_MARGIN_MPS2 = 0.1
OVERLAP_MARGIN_M = 0.05
SPEED_TOLERANCE = 1.1


def overlapping_pairs(x, y, heading, length, width, valid) -> list[tuple[int, int]]:
    """Agent pairs (i < j) whose boxes (inflated by OVERLAP_MARGIN_M) overlap at some step
    where both are valid."""
    A = x.shape[0]
    if A < 2:
        return []
    reach = np.hypot(length, width) / 2 + OVERLAP_MARGIN_M
    i, j = np.triu_indices(A, 1)
    dist = np.hypot(x[i] - x[j], y[i] - y[j])
    close = (dist <= (reach[i] + reach[j])[:, None]) & valid[i] & valid[j]
    pi, ts = np.nonzero(close)
    if pi.size == 0:
        return []
    ai, aj = i[pi], j[pi]
    grow = 2 * OVERLAP_MARGIN_M
    ci = box_corners(x[ai, ts], y[ai, ts], heading[ai, ts], length[ai] + grow, width[ai] + grow)
    cj = box_corners(x[aj, ts], y[aj, ts], heading[aj, ts], length[aj] + grow, width[aj] + grow)
    hit = g.convex_overlap(ci, cj)
    return sorted({(int(a), int(b)) for a, b in zip(ai[hit], aj[hit], strict=True)})


def accel_violators(x, y, heading, valid, dt_s: float) -> np.ndarray:
    """Bool [A]: longitudinal or lateral acceleration from second differences of positions
    beyond MAX_ACCEL_MPS2 - ACCEL_MARGIN_MPS2 at a step whose neighbours are valid."""
    acc = np.stack([x[:, 2:] - 2 * x[:, 1:-1] + x[:, :-2],
                    y[:, 2:] - 2 * y[:, 1:-1] + y[:, :-2]], -1) / dt_s**2
    h = heading[:, 1:-1]
    lon = acc[..., 0] * pm.cos(h) + acc[..., 1] * pm.sin(h)
    lat = -acc[..., 0] * pm.sin(h) + acc[..., 1] * pm.cos(h)
    ok = valid[:, 2:] & valid[:, 1:-1] & valid[:, :-2]
    bad = (np.maximum(np.abs(lon), np.abs(lat)) > MAX_ACCEL_MPS2 - ACCEL_MARGIN_MPS2) & ok
    return bad.any(1)


def speed_violators(x, y, valid, limit_mps, dt_s: float) -> np.ndarray:
    """Bool [A]: speed over a step (displacement / dt) above SPEED_TOLERANCE x the limit of the
    lane at either end of the step, less a small margin."""
    speed = np.hypot(np.diff(x, axis=1), np.diff(y, axis=1)) / dt_s
    limit = np.maximum(limit_mps[:, 1:], limit_mps[:, :-1])
    ok = valid[:, 1:] & valid[:, :-1]
    return ((speed > SPEED_TOLERANCE * limit - 0.05) & ok).any(1)


def red_light_runners(s_hist, p_hist, conn_start, signal, half_length) -> np.ndarray:
    """Bool [A]: the front (s + half length, m) passes the stop line (connector start) of the
    agent's path during a step that ends on red. s_hist, p_hist [A, T] logged arc length and
    path; conn_start [P] (nan where no junction); signal [P, T] 2 = red."""
    line = conn_start[p_hist]
    front = s_hist + half_length[:, None]
    red = np.take_along_axis(signal, p_hist, axis=0) == 2
    crossed = (front[:, :-1] < line[:, 1:]) & (front[:, 1:] >= line[:, 1:])
    return (crossed & red[:, 1:]).any(1)


def agents_to_drop(pairs: list[tuple[int, int]], keep_first: set[int] = frozenset()) -> set[int]:
    """A small set of agents whose removal leaves no overlapping pair: greedily the agent in
    most pairs (agents in `keep_first` last)."""
    remaining, dropped = list(pairs), set()
    while remaining:
        counts: dict[int, int] = {}
        for a, b in remaining:
            counts[a] = counts.get(a, 0) + 1
            counts[b] = counts.get(b, 0) + 1
        worst = max(counts, key=lambda a: (a not in keep_first, counts[a], a))
        dropped.add(worst)
        remaining = [(a, b) for a, b in remaining if worst not in (a, b)]
    return dropped
