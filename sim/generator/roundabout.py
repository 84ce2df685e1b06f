"""Roundabout layouts: 3-5 two-way arms around a one- or two-lane ring circulating
counter-clockwise (right-hand traffic), an island in the middle, yield lines at the entries.

Each movement is one junction path (`sim.generator.layout`): the arm's approach lane up to its
yield line, a connector (the entry curve, the ring arc, the exit curve) and the exit arm's
lane. The junction rules of `sim.generator.driving` then give yield on entry: a driver enters
only while no driver holding the ring keeps a conflicting part of it (connector sweeps that
overlap), so circulating traffic goes first; entries do not stop when the ring is free.

On two-lane rings each arm has two lanes each way: the kerb lane takes the ring's outer lane to
the exits up to about straight on, the lane next to the centre line its inner lane to the exits
from about straight on round to the last (the usual lane-use rule); each keeps to its lane
number on the exit arm.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import shapely

from sim import portable_math as pm
from sim.data.scenario import RoadEdgeSubtype, RoadLineSubtype, RoadType
from sim.generator import geometry as g
from sim.generator import layout_kernels
from sim.generator.corridor import _samples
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

ISLAND_SIDES = 96
CORNER_FAR_M = 20.0       # how far beyond the curb the corner blocks reach
SIDEWALK_DEPTHS_M = (1.3, 2.8)
# Where the entry curve meets the ring (deg past the arm, counter-clockwise), tried in turn.
ENTRY_DEG = (40.0, 35.0, 45.0, 30.0, 50.0)
# Two-lane rings: the outer lane serves exits up to this far round (deg, counter-clockwise),
# the inner lane exits from `INNER_FROM_DEG` on.
OUTER_UP_TO_DEG = 200.0
INNER_FROM_DEG = 120.0


@dataclass(frozen=True)
class RoundaboutSpec:
    """arm_deg: outward directions of the arms, counter-clockwise, at most 180 degrees apart.
    ring_radius_m: radius of the ring lane's centre line; the ring is 1.5 m wider than a lane.
    main: whether an arm belongs to the main road (its speed-limit class).
    lanes: ring lanes, and lanes each way on every arm (1 or 2).
    clearance_stride: the curb check's sample stride (`check_layout_clearance`)."""

    family: str
    arm_deg: tuple[float, ...]
    main: tuple[bool, ...]
    lane_width_m: float
    ring_radius_m: float
    fillet_m: float = 10.0
    arm_length_m: float = 80.0
    lanes: int = 1
    clearance_stride: int = 1


@lru_cache(maxsize=128)
def roundabout_layout(spec: RoundaboutSpec) -> Layout:
    """The first entry angle (`ENTRY_DEG`) that keeps every path clear of the curbs and every
    connector clear of the vehicles waiting at the other yield lines."""
    for k, entry in enumerate(ENTRY_DEG):
        last = k == len(ENTRY_DEG) - 1
        layout = _roundabout_layout(spec, entry, conflicts_if_rejected=last)
        if not layout.rejected_paths and layout.setback_violations == 0:
            return layout
    return layout


def _roundabout_layout(spec: RoundaboutSpec, entry_deg: float,
                       conflicts_if_rejected: bool = True) -> Layout:
    """The layout at one entry angle; its connector conflicts are left out when a path is
    rejected unless `conflicts_if_rejected` (the angle is then passed over: they would cost
    half the build for nothing)."""
    m, w, far = len(spec.arm_deg), spec.lane_width_m, spec.arm_length_m
    phi = np.deg2rad(np.array(spec.arm_deg))
    d = np.stack([pm.cos(phi), pm.sin(phi)], 1)
    n = np.stack([-pm.sin(phi), pm.cos(phi)], 1)
    lanes, hw = spec.lanes, spec.lanes * w
    ring_w = hw + 1.5
    outer, island = spec.ring_radius_m + ring_w / 2, spec.ring_radius_m - ring_w / 2
    rf = spec.fillet_m
    u_fillet = float(np.sqrt((outer + rf) ** 2 - (hw + rf) ** 2))
    u_stop = u_fillet + 1.0
    b = _Builder()
    cls = [CLASS_MAIN if main else CLASS_SIDE for main in spec.main]

    def at(a: int, u: float, v: float) -> np.ndarray:
        return u * d[a] + v * n[a]

    approach, exits = {}, {}
    for a in range(m):
        for k in range(lanes):
            v = (k + 0.5) * w
            approach[a, k] = b.segment(Segment(SEG_APPROACH, g.line_piece(
                at(a, far, v), at(a, u_stop, v)), (cls[a], cls[a]), arm=a, lane=k))
            exits[a, k] = b.segment(Segment(SEG_EXIT, g.line_piece(
                at(a, u_stop, -v), at(a, far, -v)), (cls[a], cls[a]), arm=a, lane=k))
        _arm_markings(b, at, a, u_stop, far, w, lanes)
        _close_mouth(b, at(a, far + MOUTH_M, -hw), at(a, far + MOUTH_M, hw), d[a])
    corners = [_corner(b, spec, d, n, a, (a + 1) % m, outer, u_fillet) for a in range(m)]
    island_poly = _circle(island)
    b.feature(np.vstack([island_poly, island_poly[:1]]), RoadType.ROAD_EDGE,
              RoadEdgeSubtype.BOUNDARY, coarse=False)
    b.blocks.append((_ccw(island_poly), 0.0))
    if lanes == 2:
        divider = _circle(spec.ring_radius_m)
        b.feature(np.vstack([divider, divider[:1]]), RoadType.ROAD_LINE,
                  RoadLineSubtype.BROKEN_SINGLE_WHITE, coarse=False)
    delta = np.deg2rad(entry_deg)
    arms = []
    for a in range(m):
        for c in range(m):
            if a == c:
                continue
            for k, radius in _ring_lanes(spec, float((phi[c] - phi[a]) % (2 * np.pi))):
                conn = _connector(spec, phi, d, n, (a, c, k), u_stop, delta, radius)
                seg = b.segment(Segment(SEG_CONNECTOR, conn, (cls[a], cls[c])))
                b.path([approach[a, k], seg, exits[c, k]])
                arms.append(a)
    for curb in corners:
        _sidewalks(b, curb)
    layout = b.pack(spec.family, (spec, entry_deg))
    road = layout.path_kind == KIND_ROAD
    layout.conn_start[road] = layout.path_seg_start[road, 1]
    layout.conn_end[road] = layout.path_seg_start[road, 2]
    layout.path_arm[road] = arms
    check_layout_clearance(layout, stride=spec.clearance_stride)
    if conflicts_if_rejected or not layout.rejected_paths:
        _junction_conflicts(layout)
    return layout


def _circle(radius: float) -> np.ndarray:
    """A regular polygon inscribed in the circle (counter-clockwise, not closed)."""
    a = np.linspace(0.0, 2 * np.pi, ISLAND_SIDES, endpoint=False)
    return radius * np.column_stack([pm.cos(a), pm.sin(a)])


def _ring_point(radius: float, angle: float) -> tuple[np.ndarray, np.ndarray]:
    """Point on the ring at polar `angle` and the counter-clockwise tangent there."""
    return radius * g.unit(angle), g.unit(angle + np.pi / 2)


def _ring_lanes(spec: RoundaboutSpec, turn: float) -> list[tuple[int, float]]:
    """(arm lane, radius of the ring lane it circulates on) of each movement that turns `turn`
    rad counter-clockwise round the ring."""
    if spec.lanes == 1:
        return [(0, spec.ring_radius_m)]
    half = spec.lane_width_m / 2
    out = []
    if turn >= np.deg2rad(INNER_FROM_DEG):
        out.append((0, spec.ring_radius_m - half))
    if turn <= np.deg2rad(OUTER_UP_TO_DEG):
        out.append((1, spec.ring_radius_m + half))
    return out


def _connector(spec: RoundaboutSpec, phi, d, n, movement: tuple[int, int, int], u_stop: float,
               delta: float, r: float) -> np.ndarray:
    """Entry curve from lane k of arm a's yield line onto the ring lane of radius r,
    counter-clockwise around it, exit curve onto lane k of arm c's exit (movement = (a, c, k)):
    samples [k, 4]."""
    a, c, k = movement
    w = spec.lane_width_m
    p0 = u_stop * d[a] + (k + 0.5) * w * n[a]
    p1 = u_stop * d[c] - (k + 0.5) * w * n[c]
    start, end = float(phi[a]) + delta, float(phi[c]) - delta
    sweep = (end - start) % (2 * np.pi)
    e, te = _ring_point(r, start)
    x, tx = _ring_point(r, end)
    pieces = g.turn_pieces(p0, -d[a], e, te)
    pieces.append(g.arc_piece(np.zeros(2), r, start, sweep))
    pieces += g.turn_pieces(x, tx, p1, d[c])
    samples, _ = g.join_pieces(pieces)
    return samples


def _arm_markings(b: _Builder, at, a: int, u_stop: float, far: float, w: float,
                  lanes: int) -> None:
    """Centre line (a splitter's double yellow), lane dividers and a crosswalk just before the
    yield line."""
    b.feature(g.line_piece(at(a, u_stop, 0.0), at(a, far, 0.0), 2.0)[:, :2],
              RoadType.ROAD_LINE, RoadLineSubtype.SOLID_DOUBLE_YELLOW, coarse=False)
    for k in range(1, lanes):
        for v in (k * w, -k * w):
            b.feature(g.line_piece(at(a, u_stop, v), at(a, far, v), 2.0)[:, :2],
                      RoadType.ROAD_LINE, RoadLineSubtype.BROKEN_SINGLE_WHITE, coarse=False)
    hw = lanes * w
    c0, c1 = u_stop + 1.0, u_stop + 1.0 + CROSSWALK_WIDTH_M
    poly = np.array([at(a, c0, -hw), at(a, c1, -hw), at(a, c1, hw), at(a, c0, hw)])
    b.feature(np.vstack([poly, poly[:1]]), RoadType.CROSSWALK, 0, coarse=False)


def _curb(spec: RoundaboutSpec, d, n, a: int, c: int, outer: float, u_fillet: float,
          u_end: float) -> np.ndarray:
    """The curb from arm a's left edge (u_end out) in to the ring, counter-clockwise along the
    ring's outer edge, and out along arm c's right edge; points [k, 2]."""
    w, rf = spec.lanes * spec.lane_width_m, spec.fillet_m
    ca = u_fillet * d[a] + (w + rf) * n[a]
    cc = u_fillet * d[c] - (w + rf) * n[c]
    ta, tc = u_fillet * d[a] + w * n[a], u_fillet * d[c] - w * n[c]
    pa, pc = ca * outer / (outer + rf), cc * outer / (outer + rf)

    def fillet(centre, p, q):
        a0 = float(pm.arctan2(p[1] - centre[1], p[0] - centre[0]))
        a1 = float(pm.arctan2(q[1] - centre[1], q[0] - centre[0]))
        return g.arc_piece(centre, rf, a0, float((a1 - a0 + np.pi) % (2 * np.pi) - np.pi),
                           spacing=0.5)[:, :2]

    b0 = float(pm.arctan2(pa[1], pa[0]))
    b1 = float(pm.arctan2(pc[1], pc[0]))
    ring = g.arc_piece(np.zeros(2), outer, b0, float((b1 - b0) % (2 * np.pi)), spacing=0.5)
    return np.vstack([
        g.line_piece(u_end * d[a] + w * n[a], ta, spacing=2.0)[:-1, :2],
        fillet(ca, ta, pa)[:-1], ring[:-1, :2], fillet(cc, pc, tc)[:-1],
        g.line_piece(tc, u_end * d[c] - w * n[c], spacing=2.0)[:, :2],
    ])


def _corner(b: _Builder, spec: RoundaboutSpec, d, n, a: int, c: int, outer: float,
            u_fillet: float) -> np.ndarray:
    """Adds the curb between arms a and c (road edge) and the block beyond it; returns the
    curb as far as the sidewalks run."""
    far = spec.arm_length_m
    edge = _curb(spec, d, n, a, c, outer, u_fillet, far + MOUTH_M)
    b.feature(edge, RoadType.ROAD_EDGE, RoadEdgeSubtype.BOUNDARY, coarse=False)
    block = np.vstack([g.coarsen(edge), edge[-1] - CORNER_FAR_M * n[c],
                       edge[0] + CORNER_FAR_M * n[a]])
    b.blocks.append((_ccw(block), 0.0))
    return _curb(spec, d, n, a, c, outer, u_fillet, far - 3.0)


def _sidewalks(b: _Builder, curb: np.ndarray) -> None:
    """Two walking paths behind a curb, one each way, at two depths (the block is to the right
    of the curb as it runs)."""
    for samples in _sidewalk_samples(curb.tobytes(), curb.shape):
        b.path([b.segment(Segment(SEG_SIDEWALK, samples, (CLASS_WALK, CLASS_WALK)))])


@lru_cache(maxsize=32)
def _sidewalk_samples(curb_bytes: bytes, shape: tuple[int, ...]) -> tuple[np.ndarray, ...]:
    """The sidewalks' samples behind the curb (its float64 points as bytes, and their shape):
    a layout tried at several entry angles has the same curbs at each, so they are built once
    (read-only arrays, shared by those layouts)."""
    line = shapely.LineString(np.frombuffer(curb_bytes).reshape(shape))
    out = []
    for depth, reverse in zip(SIDEWALK_DEPTHS_M, (False, True), strict=True):
        walk = shapely.offset_curve(line, -depth, quad_segs=16)
        length = walk.length
        pts = _points_along(walk, np.linspace(0.0, length,
                                              max(2, int(np.ceil(length / 0.25)) + 1)))
        samples = _samples(pts[::-1] if reverse else pts)
        samples.setflags(write=False)
        out.append(samples)
    return tuple(out)


def _points_along(walk, along: np.ndarray) -> np.ndarray:
    """Points [n, 2] at arc lengths `along` (ascending) on the line `walk` (a LineString, or a
    MultiLineString where the offset curve breaks): those `shapely.line_interpolate_point`
    gives, by a kernel's single pass."""
    parts = shapely.get_parts(walk)
    sizes = shapely.get_num_coordinates(parts)
    pts = np.zeros((len(along), 2))
    layout_kernels.points_along(shapely.get_coordinates(parts),
                                np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
                                along, pts)
    return pts
