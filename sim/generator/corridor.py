"""Curving road layouts ("corridors"): two-way roads along a clothoid spline, with lane changes,
and optionally an on-ramp whose acceleration lane ends so that its drivers must merge.

The road follows a reference line (the centre line) whose curvature is piecewise linear in the
station (arc length along it): straights, clothoid transitions and arcs. Every lane, marking,
curb and sidewalk is a curve of constant or smoothly varying lateral offset from it, so every
point has road-frame coordinates (station, offset). Drivers find leaders and gaps in that
frame (`Layout.sample_frame`) with the straight road's rules (`sim.generator.driving`); on a
straight reference line the frame is the layout frame itself.

Frame offsets grow to the left of the direction of increasing station; the forward lanes
(direction +1) lie at negative offsets (right-hand traffic), the backward lanes at positive.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from sim import portable_math as pm
from sim.data.scenario import LaneSubtype, RoadEdgeSubtype, RoadLineSubtype, RoadType
from sim.generator import geometry as g
from sim.generator.layout import (
    CLASS_MAIN,
    CLASS_WALK,
    MOUTH_M,
    SEG_LANE,
    SEG_SIDEWALK,
    Layout,
    Segment,
    _Builder,
    _ccw,
    _close_mouth,
    check_layout_clearance,
)
from sim.generator.straight import DECISION_SPACING_M, LANE_CHANGE_LENGTH_M

SPACING_M = 0.25
# Depth of the off-road blocks beside and beyond the road (the clearance check's regions);
# shallower than the tightest radius so that offset curves stay simple.
BLOCK_DEPTH_M = 30.0
SIDEWALK_DEPTHS_M = (1.3, 2.8)
RAMP_TAPER_M = 50.0
GORE_NOSE_M = 0.6  # the gore ends where ramp and road edges are this far apart


@dataclass(frozen=True)
class CorridorSpec:
    """A two-way road along a clothoid spline.

    curvature_knots: (station m, curvature 1/m) pairs; curvature is linear between them (a
    clothoid), constant beyond the last (stations start at 0 and cover the road's length).
    ramp: (offset of the ramp's start from the road's edge m, length of its blend m, length of
    the acceleration lane m); the ramp joins the forward direction from the right.
    """

    family: str
    lanes_forward: int
    lanes_backward: int
    lane_width_m: float
    curvature_knots: tuple[tuple[float, float], ...]
    length_m: float = 300.0
    ramp: tuple[float, float, float] | None = None


class _Frame:
    """The reference line, sampled densely: station -> layout point, heading."""

    def __init__(self, spec: CorridorSpec):
        total = spec.length_m + 2 * MOUTH_M
        n = int(np.ceil(total / SPACING_M)) + 1
        self.sigma = np.linspace(0.0, total, n)
        knots = np.array(spec.curvature_knots, float)
        kappa = np.interp(self.sigma, knots[:, 0], knots[:, 1])
        ds = np.diff(self.sigma)
        theta = np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * ds)])
        mid = 0.5 * (theta[1:] + theta[:-1])
        x = np.concatenate([[0.0], np.cumsum(pm.cos(mid) * ds)])
        y = np.concatenate([[0.0], np.cumsum(pm.sin(mid) * ds)])
        half = n // 2
        self.x, self.y, self.theta = x - x[half], y - y[half], theta

    def point(self, sigma: np.ndarray, offset: np.ndarray) -> np.ndarray:
        """Layout points [n, 2] at road-frame coordinates (station, offset)."""
        x = np.interp(sigma, self.sigma, self.x)
        y = np.interp(sigma, self.sigma, self.y)
        th = np.interp(sigma, self.sigma, self.theta)
        return np.column_stack([x - offset * pm.sin(th), y + offset * pm.cos(th)])

    def tangent(self, sigma: float) -> np.ndarray:
        return g.unit(float(np.interp(sigma, self.sigma, self.theta)))


def _samples(points: np.ndarray) -> np.ndarray:
    """Path samples [n, 4] (x, y, heading, curvature) of a dense polyline [n, 2]."""
    d = np.diff(points, axis=0)
    seg_h = g.unwrap(pm.arctan2(d[:, 1], d[:, 0]))
    heading = np.concatenate([[seg_h[0]], 0.5 * (seg_h[1:] + seg_h[:-1]), [seg_h[-1]]])
    ds = np.hypot(d[:, 0], d[:, 1])
    s = np.concatenate([[0.0], np.cumsum(ds)])
    kappa = np.gradient(heading, s)
    return np.column_stack([points, heading, kappa])


def _stations(s0: float, s1: float) -> np.ndarray:
    n = max(2, int(np.ceil(abs(s1 - s0) / SPACING_M)) + 1)
    return np.linspace(s0, s1, n)


def _blend(sigma: np.ndarray, s0: float, length: float, v0: float, v1: float) -> np.ndarray:
    """Offset moving from v0 (before s0) to v1 (after s0 + length) along a quintic with zero
    slope and curvature at both ends."""
    tau = np.clip((sigma - s0) / length, 0.0, 1.0)
    tau2 = tau * tau
    return v0 + (v1 - v0) * tau2 * tau * (10 - 15 * tau + 6 * tau2)


def _offset_polyline(samples: np.ndarray, by: float) -> np.ndarray:
    """The polyline `by` m to the left of a path's samples (along each sample's normal)."""
    h = samples[:, 2]
    return samples[:, :2] + by * np.column_stack([-pm.sin(h), pm.cos(h)])


@lru_cache(maxsize=128)
def corridor_layout(spec: CorridorSpec) -> Layout:
    fr = _Frame(spec)
    w, L = spec.lane_width_m, spec.length_m
    a, z = MOUTH_M, MOUTH_M + L  # stations where the lanes start and end
    b = _Builder()
    lanes: dict[tuple[int, int], int] = {}
    counts = {1: spec.lanes_forward, -1: spec.lanes_backward}

    def lane_v(direction: int, k: float) -> float:
        return -direction * (k + 0.5) * w

    def add(direction: int, sigma: np.ndarray, v: np.ndarray, kind: int, classes, lane=-1,
            in_graph=True) -> int:
        pts = fr.point(sigma, v)
        seg = Segment(kind, _samples(pts), classes, lane=lane, direction=direction,
                      frame=np.column_stack([sigma, v]))
        return b.segment(seg, in_graph=in_graph)

    for direction, n in counts.items():
        sigma = _stations(a, z) if direction > 0 else _stations(z, a)
        for k in range(n):
            seg = add(direction, sigma, np.full(len(sigma), lane_v(direction, k)), SEG_LANE,
                      (CLASS_MAIN, CLASS_MAIN), lane=k)
            lanes[direction, k] = b.path([seg])
    ramp_path, ramp_targets = -1, []
    if spec.ramp is not None:
        ramp_path, drop_s = _ramp(b, fr, spec, add, lane_v)
        ramp_targets = [(ramp_path, drop_s, lanes[1, spec.lanes_forward - 1])]
    lc_meta = []
    for (direction, k), lane_path in lanes.items():
        for target in (k - 1, k + 1):
            if not 0 <= target < counts[direction]:
                continue
            for s_d in np.arange(20.0, L - 20.0 - LANE_CHANGE_LENGTH_M + 1e-9,
                                 DECISION_SPACING_M):
                lc = _lane_change(add, direction, a, z, s_d, lane_v(direction, k),
                                  lane_v(direction, target))
                lc_meta.append((lane_path, s_d, b.path([lc]), lanes[direction, target]))
    for p, drop_s, target in ramp_targets:
        v0, v1 = lane_v(1, spec.lanes_forward), lane_v(1, spec.lanes_forward - 1)
        first = spec.ramp[1] + 5.0
        for s_d in np.arange(first, drop_s - LANE_CHANGE_LENGTH_M + 1e-9, DECISION_SPACING_M):
            sigma = _stations(a, z)
            v = np.where(sigma < a + s_d, _ramp_offset(spec, sigma, v0),
                         _blend(sigma, a + s_d, LANE_CHANGE_LENGTH_M, v0, v1))
            lc = add(1, sigma, v, SEG_LANE, (CLASS_MAIN, CLASS_MAIN), in_graph=False)
            lc_meta.append((p, s_d, b.path([lc]), target))
    _markings_and_edges(b, fr, spec)
    for direction, n in counts.items():
        if direction > 0 and spec.ramp is not None:
            continue  # the ramp runs where this side's sidewalks would
        for depth, sign in zip(SIDEWALK_DEPTHS_M, (1, -1), strict=True):
            sigma = _stations(a + 3.0, z - 3.0)[::sign]
            v = np.full(len(sigma), -direction * (n * w + depth))
            b.path([add(sign, sigma, v, SEG_SIDEWALK, (CLASS_WALK, CLASS_WALK), in_graph=False)])
    layout = b.pack(spec.family, (spec,))
    layout.path_direction[:] = [b.segments[segs[0]].direction for segs in b.paths]
    for lane_path, s_d, lc_path, target in lc_meta:
        layout.lane_changes.setdefault(lane_path, []).append((s_d, lc_path, target))
    if ramp_path >= 0:
        layout.lane_drop_path = ramp_path
    check_layout_clearance(layout, stride=8)
    return layout


def _lane_change(add, direction: int, a: float, z: float, s_d: float, v0: float,
                 v1: float) -> int:
    sigma = _stations(a, z) if direction > 0 else _stations(z, a)
    start = a + s_d if direction > 0 else z - s_d
    u = (sigma - start) * direction
    v = _blend(u, 0.0, LANE_CHANGE_LENGTH_M, v0, v1)
    return add(direction, sigma, v, SEG_LANE, (CLASS_MAIN, CLASS_MAIN), in_graph=False)


def _ramp_offset(spec: CorridorSpec, sigma: np.ndarray, v_lane: float) -> np.ndarray:
    gap, blend, _ = spec.ramp
    return _blend(sigma, MOUTH_M, blend, v_lane - gap, v_lane)


def _ramp(b: _Builder, fr: _Frame, spec: CorridorSpec, add, lane_v) -> tuple[int, float]:
    """The ramp path (from the start of the road to the end of its acceleration lane) and its
    road-graph lane (which tapers into the outer forward lane); returns the path and the
    station (from the lanes' start) where the acceleration lane ends."""
    _, blend, accel = spec.ramp
    drop_s = blend + accel
    v0 = lane_v(1, spec.lanes_forward)
    sigma = _stations(MOUTH_M, MOUTH_M + drop_s)
    seg = add(1, sigma, _ramp_offset(spec, sigma, v0), SEG_LANE, (CLASS_MAIN, CLASS_MAIN),
              lane=spec.lanes_forward, in_graph=False)
    taper = _stations(MOUTH_M + drop_s, MOUTH_M + drop_s + RAMP_TAPER_M)
    v1 = lane_v(1, spec.lanes_forward - 1)
    graph_pts = np.vstack([fr.point(sigma, _ramp_offset(spec, sigma, v0))[:-1],
                           fr.point(taper, _blend(taper, taper[0], RAMP_TAPER_M, v0, v1))])
    b.feature(graph_pts, RoadType.LANE, LaneSubtype.SURFACE_STREET, (CLASS_MAIN, CLASS_MAIN))
    return b.path([seg]), drop_s


def _markings_and_edges(b: _Builder, fr: _Frame, spec: CorridorSpec) -> None:
    """Centre line, lane dividers, curbs with the mouths closing both ends, and the off-road
    blocks beside and beyond the road."""
    w, a, z = spec.lane_width_m, MOUTH_M, MOUTH_M + spec.length_m
    end = z + MOUTH_M
    nf, nb = spec.lanes_forward, spec.lanes_backward

    def line(sigma, v, road_type, subtype) -> np.ndarray:
        pts = fr.point(sigma, np.broadcast_to(v, sigma.shape))
        b.feature(pts, road_type, subtype)
        return pts

    line(_stations(a, z), 0.0, RoadType.ROAD_LINE, RoadLineSubtype.SOLID_DOUBLE_YELLOW)
    for k in range(1, nb):
        line(_stations(z, a), k * w, RoadType.ROAD_LINE, RoadLineSubtype.BROKEN_SINGLE_WHITE)
    for k in range(1, nf + (spec.ramp is not None)):
        lo = a + (spec.ramp[1] if k == nf else 0.0)
        hi = a + sum(spec.ramp[1:]) if k == nf else z
        line(_stations(lo, hi), -k * w, RoadType.ROAD_LINE, RoadLineSubtype.BROKEN_SINGLE_WHITE)
    full = _stations(0.0, end)
    north = fr.point(full, np.full(len(full), nb * w))
    b.feature(north, RoadType.ROAD_EDGE, RoadEdgeSubtype.BOUNDARY, coarse=False)
    b.blocks.append((_side_block(fr, full, nb * w, BLOCK_DEPTH_M), 0.0))
    if spec.ramp is None:
        south = fr.point(full, np.full(len(full), -nf * w))
        b.blocks.append((_side_block(fr, full, -nf * w, -BLOCK_DEPTH_M), 0.0))
    else:
        south = _ramp_edges(b, fr, spec)
    b.feature(south, RoadType.ROAD_EDGE, RoadEdgeSubtype.BOUNDARY, coarse=False)
    for sigma, outward, p0, p1 in ((end, 1.0, south[-1], north[-1]),
                                   (0.0, -1.0, north[0], south[0])):
        _close_mouth(b, p0, p1, outward * fr.tangent(sigma), big=BLOCK_DEPTH_M + 15.0)


def _side_block(fr: _Frame, sigma: np.ndarray, v: float, depth: float) -> np.ndarray:
    """The band between offset v and v + depth along the stations, as a polygon."""
    near = g.coarsen(fr.point(sigma, np.full(len(sigma), v)))
    far = g.coarsen(fr.point(sigma[::-1], np.full(len(sigma), v + depth)))
    return _ccw(np.vstack([near, far]))


def _ramp_edges(b: _Builder, fr: _Frame, spec: CorridorSpec) -> np.ndarray:
    """The curb on the ramp side, one polyline from the road's start to its end: the road's
    edge up to the gore's nose, back along the ramp's inner edge, across the ramp's mouth, along
    its outer edge and the taper, then the road's edge. Adds the gore and the region beyond as
    blocks."""
    w, nf = spec.lane_width_m, spec.lanes_forward
    _, blend, accel = spec.ramp
    end = 2 * MOUTH_M + spec.length_m
    v_edge = -nf * w
    v_ramp = v_edge - 0.5 * w
    sigma = _stations(0.0, MOUTH_M + blend + accel)
    centre = _samples(fr.point(sigma, _ramp_offset(spec, sigma, v_ramp)))
    inner, outer = _offset_polyline(centre, 0.5 * w), _offset_polyline(centre, -0.5 * w)
    road_edge = fr.point(sigma, np.full(len(sigma), v_edge))
    gap = np.hypot(*(inner - road_edge).T)
    nose = int(np.argmax(gap < GORE_NOSE_M)) - 1
    gore = np.vstack([g.coarsen(road_edge[:nose + 1]), g.coarsen(inner[nose::-1])])
    b.blocks.append((_ccw(gore), 0.0))
    drop = MOUTH_M + blend + accel
    taper = _stations(drop, drop + RAMP_TAPER_M)
    rest = _stations(drop + RAMP_TAPER_M, end)
    tail = np.vstack([fr.point(taper, _blend(taper, drop, RAMP_TAPER_M, v_edge - w, v_edge))[1:],
                      fr.point(rest, np.full(len(rest), v_edge))[1:]])
    south = np.vstack([road_edge[:nose + 1], inner[nose::-1], outer, tail])
    beyond = np.vstack([outer, tail])
    far_sigma = _stations(end, 0.0)
    far = fr.point(far_sigma, np.full(len(far_sigma), v_edge - spec.ramp[0] - w - BLOCK_DEPTH_M))
    b.blocks.append((_ccw(np.vstack([g.coarsen(beyond), g.coarsen(far)])), 0.0))
    return south
