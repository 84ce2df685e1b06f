"""Junction layouts: straight arms meeting at the origin, with stop signs or traffic lights,
crosswalks, rounded curbs and sidewalks (the four-way, T and skewed families)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from sim import portable_math as pm
from sim.data.scenario import RoadEdgeSubtype, RoadLineSubtype, RoadType
from sim.generator import geometry as g
from sim.generator.layout import (
    CLASS_MAIN,
    CLASS_SIDE,
    CLASS_WALK,
    CROSSWALK_WIDTH_M,
    KIND_ROAD,
    MOUTH_M,
    SEG_APPROACH,
    SEG_CONNECTOR,
    SEG_EXIT,
    SEG_SIDEWALK,
    Layout,
    Segment,
    _Builder,
    _ccw,
    _close_mouth,
    _junction_conflicts,
    check_layout_clearance,
)
from sim.geometry import wrap_angle


@dataclass(frozen=True)
class JunctionSpec:
    """A junction of straight arms meeting at the origin.

    arm_deg: outward direction of each arm, counter-clockwise, in [0, 360).
    lanes_in / lanes_out: lanes toward / away from the centre on each arm.
    main: whether an arm belongs to the main road (priority); others stop.
    all_stop: every approach stops (all-way stop) regardless of `main`.
    signal: traffic lights instead of stop signs (main arms and side arms take turns).
    arm_lengths_m: each arm's own length (None: every arm `arm_length_m` long).
    clearance_stride: the curb check's sample stride (`check_layout_clearance`).
    """

    family: str
    arm_deg: tuple[float, ...]
    lanes_in: tuple[int, ...]
    lanes_out: tuple[int, ...]
    main: tuple[bool, ...]
    all_stop: bool
    lane_width_m: float
    corner_radius_m: float
    arm_length_m: float = 95.0
    extra_setback_m: float = 0.0
    signal: bool = False
    arm_lengths_m: tuple[float, ...] | None = None
    clearance_stride: int = 1


@lru_cache(maxsize=256)
def junction_layout(spec: JunctionSpec) -> Layout:
    """The layout of a junction; the stop lines move back until no connector sweeps over a
    vehicle waiting at another approach's stop line."""
    for extra in np.arange(0.0, 8.01, 1.0):
        layout = _junction_layout(spec, spec.extra_setback_m + float(extra))
        if layout.setback_violations == 0:
            return layout
    return layout


def _junction_layout(spec: JunctionSpec, extra_setback: float) -> Layout:
    m, w, rc = len(spec.arm_deg), spec.lane_width_m, spec.corner_radius_m
    phi = np.deg2rad(np.array(spec.arm_deg))
    d = np.stack([pm.cos(phi), pm.sin(phi)], 1)
    n = np.stack([-pm.sin(phi), pm.cos(phi)], 1)
    w_in = np.array(spec.lanes_in) * w
    w_out = np.array(spec.lanes_out) * w
    far = np.array(spec.arm_lengths_m or (spec.arm_length_m,) * m, float)
    b = _Builder()
    tangent_u = np.zeros(m)
    corners = []
    for a in range(m):
        c = (a + 1) % m
        alpha = (spec.arm_deg[c] - spec.arm_deg[a]) % 360.0
        corners.append(_corner(b, d, n, w_in, w_out, a, c, alpha, rc, far, tangent_u))
    u_stop = tangent_u + 0.5 + CROSSWALK_WIDTH_M + 1.0 + extra_setback
    road_class = [CLASS_MAIN if spec.main[a] else CLASS_SIDE for a in range(m)]

    def at(a: int, u: float, v: float) -> np.ndarray:
        return u * d[a] + v * n[a]

    approach, exits = {}, {}
    for a in range(m):
        cls = (road_class[a], road_class[a])
        for k in range(spec.lanes_in[a]):
            v = (k + 0.5) * w
            approach[a, k] = b.segment(Segment(SEG_APPROACH, g.line_piece(
                at(a, far[a], v), at(a, u_stop[a], v)), cls, arm=a, lane=k))
        for k in range(spec.lanes_out[a]):
            v = -(k + 0.5) * w
            exits[a, k] = b.segment(Segment(SEG_EXIT, g.line_piece(
                at(a, u_stop[a], v), at(a, far[a], v)), cls, arm=a, lane=k))
        _arm_markings(b, spec, a, at, u_stop[a], far[a], w)
        _close_mouth(b, at(a, far[a] + MOUTH_M, -w_out[a]), at(a, far[a] + MOUTH_M, w_in[a]),
                     d[a])
    path_meta = []
    for a in range(m):
        for c in range(m):
            if a == c:
                continue
            turn = float(wrap_angle(phi[c] - phi[a] - np.pi))
            for k, j in _movements(turn, spec.lanes_in[a], spec.lanes_out[c]):
                p0, p1 = at(a, u_stop[a], (k + 0.5) * w), at(c, u_stop[c], -(j + 0.5) * w)
                # Right turns hug the curb on an arc concentric with it; wider arcs would cut
                # the corner.
                radius = rc + 0.5 * w if turn < -np.pi / 6 else None
                pieces = g.turn_pieces(p0, -d[a], p1, d[c], radius)
                conn, _ = g.join_pieces(pieces)
                conn_seg = b.segment(Segment(SEG_CONNECTOR, conn,
                                             (road_class[a], road_class[c])))
                b.path([approach[a, k], conn_seg, exits[c, j]])
                stops = (spec.all_stop or not spec.main[a]) and not spec.signal
                rank = 2 if stops else (1 if turn > np.pi / 6 else 0)
                path_meta.append((stops, rank, a))
    _sidewalks(b, corners, spec, d, n, w_in, w_out, far)
    layout = b.pack(spec.family, (spec, extra_setback))
    road = layout.path_kind == KIND_ROAD
    layout.conn_start[road] = layout.path_seg_start[road, 1]
    layout.conn_end[road] = layout.path_seg_start[road, 2]
    layout.stop_controlled[road] = [s for s, _, _ in path_meta]
    layout.rank[road] = [r for _, r, _ in path_meta]
    layout.path_arm[road] = [a for _, _, a in path_meta]
    layout.signalised = spec.signal
    for a in range(m):
        if (spec.all_stop or not spec.main[a]) and not spec.signal:
            b_pos = at(a, u_stop[a], w_in[a] + 1.0)
            layout.road_polylines.append(b_pos[None, :])
            layout.road_type = np.append(layout.road_type, np.int8(RoadType.STOP_SIGN))
            layout.road_subtype = np.append(layout.road_subtype, np.int8(0))
            layout.road_classes = np.vstack([layout.road_classes, [-1, -1]])
    _junction_conflicts(layout)
    check_layout_clearance(layout, stride=spec.clearance_stride)
    return layout


def _movements(turn: float, n_in: int, n_out: int) -> list[tuple[int, int]]:
    """(incoming lane, outgoing lane) pairs for one turn angle (rad, left positive); lane 0 is
    next to the centre line."""
    if abs(turn) < np.pi / 6:
        return [(k, k) for k in range(min(n_in, n_out))]
    if abs(turn) > 5 * np.pi / 6:
        return []
    if turn > 0:
        return [(0, 0)]
    return [(n_in - 1, n_out - 1)]


def _corner(b: _Builder, d, n, w_in, w_out, a: int, c: int, alpha: float, rc: float,
            far: np.ndarray, tangent_u: np.ndarray):
    """Curb between arm a and the next arm c (counter-clockwise); adds the block and the road
    edge; returns (arc centre or None, radius) for the sidewalks."""
    big = 4 * float(far.max())
    end_a, end_c = far[a] + MOUTH_M, far[c] + MOUTH_M
    if alpha >= 179.0:
        # Straight curb: the block is the half-plane beyond arm a's left edge.
        p_start, p_end = end_a * d[a] + w_in[a] * n[a], end_c * d[c] - w_out[c] * n[c]
        b.feature(g.line_piece(p_start, p_end, spacing=2.0)[:, :2], RoadType.ROAD_EDGE,
                  RoadEdgeSubtype.BOUNDARY, coarse=False)
        base = w_in[a] * n[a]
        poly = np.array([base + big * d[a], base - big * d[a],
                         base - big * d[a] + big * n[a], base + big * d[a] + big * n[a]])
        b.blocks.append((_ccw(poly), 0.0))
        return None
    rhs = np.array([w_in[a] + rc, -(w_out[c] + rc)])
    centre = pm.solve2(np.stack([n[a], n[c]]), rhs)
    ta, tc = centre - rc * n[a], centre + rc * n[c]
    tangent_u[a] = max(tangent_u[a], pm.dot2(ta, d[a]))
    tangent_u[c] = max(tangent_u[c], pm.dot2(tc, d[c]))
    start = float(pm.arctan2(-n[a][1], -n[a][0]))
    sweep = -np.deg2rad(180.0 - alpha)
    edge = np.concatenate([
        g.line_piece(end_a * d[a] + w_in[a] * n[a], ta, spacing=2.0)[:-1, :2],
        g.arc_piece(centre, rc, start, sweep, spacing=0.5)[:, :2],
        g.line_piece(tc, end_c * d[c] - w_out[c] * n[c], spacing=2.0)[1:, :2],
    ])
    b.feature(edge, RoadType.ROAD_EDGE, RoadEdgeSubtype.BOUNDARY, coarse=False)
    poly = np.array([centre, centre + big * d[a], centre + big * (d[a] + d[c]),
                     centre + big * d[c]])
    b.blocks.append((_ccw(poly), rc))
    return centre, rc, ta, tc, start, sweep


def _arm_markings(b: _Builder, spec: JunctionSpec, a: int, at, u0: float, u1: float,
                  w: float) -> None:
    """Centre line, lane dividers and the crosswalk of one arm."""
    if spec.lanes_in[a] and spec.lanes_out[a]:
        b.feature(g.line_piece(at(a, u0, 0.0), at(a, u1, 0.0), 2.0)[:, :2],
                  RoadType.ROAD_LINE, RoadLineSubtype.SOLID_DOUBLE_YELLOW, coarse=False)
    for k in range(1, spec.lanes_in[a]):
        b.feature(g.line_piece(at(a, u0, k * w), at(a, u1, k * w), 2.0)[:, :2],
                  RoadType.ROAD_LINE, RoadLineSubtype.BROKEN_SINGLE_WHITE, coarse=False)
    for k in range(1, spec.lanes_out[a]):
        b.feature(g.line_piece(at(a, u0, -k * w), at(a, u1, -k * w), 2.0)[:, :2],
                  RoadType.ROAD_LINE, RoadLineSubtype.BROKEN_SINGLE_WHITE, coarse=False)
    lo, hi = -spec.lanes_out[a] * w, spec.lanes_in[a] * w
    c0, c1 = u0 - 1.0 - CROSSWALK_WIDTH_M, u0 - 1.0
    poly = np.array([at(a, c0, lo), at(a, c1, lo), at(a, c1, hi), at(a, c0, hi)])
    b.feature(np.vstack([poly, poly[:1]]), RoadType.CROSSWALK, 0, coarse=False)


def _sidewalks(b: _Builder, corners, spec: JunctionSpec, d, n, w_in, w_out, far) -> None:
    """Two walking paths inside each block, one per direction, at two depths from the curb."""
    m = len(spec.arm_deg)
    for a in range(m):
        c = (a + 1) % m
        info = corners[a]
        for depth, reverse in ((1.3, False), (2.8, True)):
            start_pt = (far[a] - 3.0) * d[a] + (w_in[a] + depth) * n[a]
            end_pt = (far[c] - 3.0) * d[c] - (w_out[c] + depth) * n[c]
            if info is None:
                pieces = [g.line_piece(start_pt, end_pt)]
            else:
                centre, rc, _, _, start, sweep = info
                r = rc - depth
                if r < 1.0:
                    continue
                ta = centre - r * n[a]
                tc = centre + r * n[c]
                pieces = [g.line_piece(start_pt, ta), g.arc_piece(centre, r, start, sweep),
                          g.line_piece(tc, end_pt)]
            samples, _ = g.join_pieces(pieces)
            if reverse:
                samples = samples[::-1].copy()
                samples[:, 2] += np.pi
                samples[:, 3] *= -1
            seg = b.segment(Segment(SEG_SIDEWALK, samples, (CLASS_WALK, CLASS_WALK)))
            b.path([seg])


