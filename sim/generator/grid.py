"""Junction grids: 2-4 junctions along one main road, with traffic lights at some and stop
signs at the others (the opt-in `junction_grid` family).

The main road runs along x; junction k sits at (x_k, 0) with its side roads (one lane each way)
to the north, the south or both (a T where one is missing). Arms are numbered per junction in
the order east, north, west, south, and globally `ARMS * k + arm`. Between two neighbouring
junctions the main road is a link: each of its lanes is one segment, at once the exit of the
junction it leaves and the approach of the one it reaches.

A path still holds one junction (approach, connector, exit); a driver crosses several by a
route: when its rear has left one junction's connector it moves on to the next path of its
route, which starts on the link lane it is on (`sim.generator.kernels`, the hand-off).
`draw_route` picks those paths.

Curbs: the region beside the main road between two side roads on one side is a block of its
own (a rectangle whose two corners round with the curb radius), the regions beyond the first
and last side roads are corner blocks as at a single junction.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from sim.data.scenario import RoadEdgeSubtype, RoadType
from sim.generator import geometry as g
from sim.generator.junction import _arm_markings, _movements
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

FAMILY = "junction_grid"
EAST, NORTH, WEST, SOUTH = range(4)
ARMS = 4
DIRS = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
NORMALS = np.array([[0.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [1.0, 0.0]])
SIDEWALK_DEPTHS_M = (1.3, 2.8)
QUARTER = np.pi / 2


@dataclass(frozen=True)
class GridSpec:
    """Junctions along a main road of `main_lanes` lanes each way.

    spacing_m: distance between neighbouring junction centres (one fewer than junctions).
    north / south: per junction, whether a side road leaves to the north / south.
    signal: per junction, traffic lights (its side roads both ways) instead of stop signs.
    all_stop: per junction without lights, every approach stops (else only the side roads).
    main_arm_m / side_arm_m: length of the main road beyond the outer junctions and of the
    side roads, from the junction centre.
    """

    family: str
    spacing_m: tuple[float, ...]
    north: tuple[bool, ...]
    south: tuple[bool, ...]
    signal: tuple[bool, ...]
    all_stop: tuple[bool, ...]
    main_lanes: int
    lane_width_m: float
    corner_radius_m: float
    main_arm_m: float = 80.0
    side_arm_m: float = 70.0
    extra_setback_m: float = 0.0
    clearance_stride: int = 1

    @property
    def count(self) -> int:
        return len(self.north)

    @property
    def main(self) -> tuple[bool, ...]:
        """Per global arm: whether it belongs to the main road (the light plan's main phase)."""
        return tuple(a in (EAST, WEST) for _ in range(self.count) for a in range(ARMS))


@dataclass(frozen=True)
class _Arms:
    """Lane counts of one junction's arms (what the arm markings read)."""

    lanes_in: tuple[int, ...]
    lanes_out: tuple[int, ...]


@lru_cache(maxsize=64)
def grid_layout(spec: GridSpec) -> Layout:
    """The layout of a junction grid; stop lines move back until no connector sweeps over a
    vehicle waiting at another approach's stop line."""
    for extra in np.arange(0.0, 8.01, 1.0):
        layout = _grid_layout(spec, spec.extra_setback_m + float(extra))
        if layout.setback_violations == 0:
            return layout
    return layout


class _Grid:
    """Positions of one grid: junction centres, arm lanes and stop lines."""

    def __init__(self, spec: GridSpec, extra_setback: float):
        self.spec, w = spec, spec.lane_width_m
        xs = np.concatenate([[0.0], np.cumsum(spec.spacing_m)])
        self.x = xs - xs[-1] / 2
        self.arms = [_Arms((spec.main_lanes, int(n), spec.main_lanes, int(s)),
                           (spec.main_lanes, int(n), spec.main_lanes, int(s)))
                     for n, s in zip(spec.north, spec.south, strict=True)]
        rc, setback = spec.corner_radius_m, 0.5 + CROSSWALK_WIDTH_M + 1.0 + extra_setback
        self.u_stop = (w + rc + setback, spec.main_lanes * w + rc + setback)  # main, side

    def at(self, k: int, a: int, u: float, v: float) -> np.ndarray:
        return np.array([self.x[k], 0.0]) + u * DIRS[a] + v * NORMALS[a]

    def present(self, k: int, a: int) -> bool:
        return self.arms[k].lanes_in[a] > 0

    def link(self, k: int, a: int) -> bool:
        return (a == EAST and k < self.spec.count - 1) or (a == WEST and k > 0)

    def stop(self, a: int) -> float:
        return self.u_stop[a in (NORTH, SOUTH)]

    def far(self, a: int) -> float:
        return self.spec.side_arm_m if a in (NORTH, SOUTH) else self.spec.main_arm_m


def _grid_layout(spec: GridSpec, extra_setback: float) -> Layout:
    grid, b = _Grid(spec, extra_setback), _Builder()
    approach, exits = _lanes(grid, b)
    meta = []
    for k in range(spec.count):
        meta += _connectors(grid, b, k, approach, exits)
    for sign in (1.0, -1.0):
        _side_curbs(grid, b, sign)
    layout = b.pack(spec.family, (spec, extra_setback))
    road = layout.path_kind == KIND_ROAD
    layout.conn_start[road] = layout.path_seg_start[road, 1]
    layout.conn_end[road] = layout.path_seg_start[road, 2]
    layout.stop_controlled[road] = [m[0] for m in meta]
    layout.rank[road] = [m[1] for m in meta]
    layout.path_arm[road] = [m[2] for m in meta]
    layout.signalised = any(spec.signal)
    _stop_signs(grid, layout)
    _junction_conflicts(layout)
    check_layout_clearance(layout, stride=spec.clearance_stride)
    return layout


def _lanes(grid: _Grid, b: _Builder) -> tuple[dict, dict]:
    """Approach and exit lane segments by (junction, arm, lane); a link lane is both."""
    spec, w = grid.spec, grid.spec.lane_width_m
    approach, exits = {}, {}
    for k in range(spec.count):
        for a in range(ARMS):
            if not grid.present(k, a) or grid.link(k, a):
                continue
            cls = (CLASS_SIDE, CLASS_SIDE) if a in (NORTH, SOUTH) else (CLASS_MAIN, CLASS_MAIN)
            u0, u1 = grid.stop(a), grid.far(a)
            for j in range(grid.arms[k].lanes_in[a]):
                approach[k, a, j] = b.segment(Segment(SEG_APPROACH, g.line_piece(
                    grid.at(k, a, u1, (j + 0.5) * w), grid.at(k, a, u0, (j + 0.5) * w)), cls,
                    arm=ARMS * k + a, lane=j))
            for j in range(grid.arms[k].lanes_out[a]):
                exits[k, a, j] = b.segment(Segment(SEG_EXIT, g.line_piece(
                    grid.at(k, a, u0, -(j + 0.5) * w), grid.at(k, a, u1, -(j + 0.5) * w)), cls,
                    arm=ARMS * k + a, lane=j))
            _arm_markings(b, grid.arms[k], a, lambda a_, u, v, k=k: grid.at(k, a_, u, v), u0,
                          u1, w)
            _close_mouth(b, grid.at(k, a, u1 + MOUTH_M, -grid.arms[k].lanes_out[a] * w),
                         grid.at(k, a, u1 + MOUTH_M, grid.arms[k].lanes_in[a] * w), DIRS[a])
    u0 = grid.stop(EAST)
    for k in range(spec.count - 1):
        half = spec.spacing_m[k] / 2
        for j in range(spec.main_lanes):
            v = (j + 0.5) * w
            west = b.segment(Segment(SEG_APPROACH, g.line_piece(
                grid.at(k + 1, WEST, u0, -v), grid.at(k, EAST, u0, v)), (CLASS_MAIN, CLASS_MAIN),
                arm=ARMS * k + EAST, lane=j))
            east = b.segment(Segment(SEG_APPROACH, g.line_piece(
                grid.at(k, EAST, u0, -v), grid.at(k + 1, WEST, u0, v)), (CLASS_MAIN, CLASS_MAIN),
                arm=ARMS * (k + 1) + WEST, lane=j))
            approach[k, EAST, j] = exits[k + 1, WEST, j] = west
            approach[k + 1, WEST, j] = exits[k, EAST, j] = east
        for kk, a in ((k, EAST), (k + 1, WEST)):
            _arm_markings(b, grid.arms[kk], a, lambda a_, u, v, kk=kk: grid.at(kk, a_, u, v),
                          u0, half, w)
    return approach, exits


def _connectors(grid: _Grid, b: _Builder, k: int, approach: dict, exits: dict) -> list:
    """Junction k's movements as paths; returns (stops, rank, arm facing a light or -1) each."""
    spec, w, rc = grid.spec, grid.spec.lane_width_m, grid.spec.corner_radius_m
    meta = []
    arms = [a for a in range(ARMS) if grid.present(k, a)]
    for a in arms:
        for c in arms:
            if a == c:
                continue
            turn = float(wrap_angle((c - a) * QUARTER - np.pi))
            for j_in, j_out in _movements(turn, grid.arms[k].lanes_in[a],
                                          grid.arms[k].lanes_out[c]):
                p0 = grid.at(k, a, grid.stop(a), (j_in + 0.5) * w)
                p1 = grid.at(k, c, grid.stop(c), -(j_out + 0.5) * w)
                radius = rc + 0.5 * w if turn < -np.pi / 6 else None
                conn, _ = g.join_pieces(g.turn_pieces(p0, -DIRS[a], p1, DIRS[c], radius))
                classes = tuple(CLASS_SIDE if x in (NORTH, SOUTH) else CLASS_MAIN for x in (a, c))
                seg = b.segment(Segment(SEG_CONNECTOR, conn, classes))
                b.path([approach[k, a, j_in], seg, exits[k, c, j_out]])
                stops = not spec.signal[k] and (spec.all_stop[k] or a in (NORTH, SOUTH))
                rank = 2 if stops else (1 if turn > np.pi / 6 else 0)
                meta.append((stops, rank, ARMS * k + a if spec.signal[k] else -1))
    return meta


def _stop_signs(grid: _Grid, layout: Layout) -> None:
    spec, w = grid.spec, grid.spec.lane_width_m
    for k in range(spec.count):
        for a in range(ARMS):
            stops = not spec.signal[k] and (spec.all_stop[k] or a in (NORTH, SOUTH))
            if not (grid.present(k, a) and stops):
                continue
            point = grid.at(k, a, grid.stop(a), grid.arms[k].lanes_in[a] * w + 1.0)
            layout.road_polylines.append(point[None, :])
            layout.road_type = np.append(layout.road_type, np.int8(RoadType.STOP_SIGN))
            layout.road_subtype = np.append(layout.road_subtype, np.int8(0))
            layout.road_classes = np.vstack([layout.road_classes, [-1, -1]])


# ----------------------------------------------------------------------------- curbs


def _side_curbs(grid: _Grid, b: _Builder, sign: float) -> None:
    """Blocks, road edges and sidewalks on one side of the main road (sign +1 north, -1
    south), built on the north side and mirrored (y -> -y) for the south."""
    spec = grid.spec
    arm = NORTH if sign > 0 else SOUTH
    ks = [k for k in range(spec.count) if grid.present(k, arm)]
    for shape in _north_shapes(grid, [grid.x[k] for k in ks]):
        poly, centres, ends, walk_ends = shape
        b.blocks.append((_ccw(_mirror(poly, sign)), spec.corner_radius_m))
        edge = _curb(centres, ends, spec.corner_radius_m)[:, :2]
        edge[0], edge[-1] = ends
        b.feature(_mirror(edge, sign)[::1 if sign > 0 else -1].copy(), RoadType.ROAD_EDGE,
                  RoadEdgeSubtype.BOUNDARY, coarse=False)
        for depth, reverse in zip(SIDEWALK_DEPTHS_M, (False, True), strict=True):
            r = spec.corner_radius_m - depth
            if r < 1.0:
                continue
            samples = _curb(centres, _inset(walk_ends, centres, depth), r)
            samples = _mirror_samples(samples, sign)
            if reverse:
                samples = samples[::-1].copy()
                samples[:, 2] += np.pi
                samples[:, 3] *= -1
            b.path([b.segment(Segment(SEG_SIDEWALK, samples, (CLASS_WALK, CLASS_WALK)))])


def _north_shapes(grid: _Grid, xs: list[float]):
    """Per block north of the main road: (polygon before rounding, corner centres with their
    arcs' start angles, curb end points, sidewalk end points), curbs running with the road on
    their left."""
    spec, w, rc = grid.spec, grid.spec.lane_width_m, grid.spec.corner_radius_m
    y0, big = spec.main_lanes * w, 4.0 * (sum(spec.spacing_m) + spec.main_arm_m
                                          + spec.side_arm_m)
    last = spec.count - 1
    k_of = {float(grid.x[k]): k for k in range(spec.count)}
    top = spec.side_arm_m + MOUTH_M
    walk_top = spec.side_arm_m - 3.0
    west = grid.at(0, WEST, spec.main_arm_m + MOUTH_M, -y0)
    east = grid.at(last, EAST, spec.main_arm_m + MOUTH_M, y0)
    walk_west = np.array([grid.x[0] - spec.main_arm_m + 3.0, y0])
    walk_east = np.array([grid.x[last] + spec.main_arm_m - 3.0, y0])
    first, final = xs[0], xs[-1]
    c = np.array([first - w - rc, y0 + rc])
    yield (np.array([c, c + big * DIRS[WEST], c + big * (DIRS[WEST] + DIRS[NORTH]),
                     c + big * DIRS[NORTH]]), [(c, 0.0)],
           (grid.at(k_of[first], NORTH, top, w), west),
           (np.array([first - w, walk_top]), walk_west))
    for xa, xb in zip(xs[:-1], xs[1:], strict=True):
        ca, cb = np.array([xa + w + rc, y0 + rc]), np.array([xb - w - rc, y0 + rc])
        yield (np.array([ca, cb, cb + big * DIRS[NORTH], ca + big * DIRS[NORTH]]),
               [(cb, 0.0), (ca, -QUARTER)],
               (grid.at(k_of[xb], NORTH, top, w), grid.at(k_of[xa], NORTH, top, -w)),
               (np.array([xb - w, walk_top]), np.array([xa + w, walk_top])))
    c = np.array([final + w + rc, y0 + rc])
    yield (np.array([c, c + big * DIRS[EAST], c + big * (DIRS[EAST] + DIRS[NORTH]),
                     c + big * DIRS[NORTH]]), [(c, -QUARTER)],
           (east, grid.at(k_of[final], NORTH, top, -w)),
           (walk_east, np.array([final + w, walk_top])))


def _curb(centres, ends, radius: float) -> np.ndarray:
    """Samples [n, 4] from ends[0] along straight curbs and quarter arcs (each turning right
    by 90 degrees around its centre, from its start angle) to ends[1]."""
    pieces, cursor = [], np.asarray(ends[0], float)
    for centre, start in centres:
        arc = g.arc_piece(centre, radius, start, -QUARTER)
        pieces += [g.line_piece(cursor, arc[0, :2]), arc]
        cursor = arc[-1, :2]
    pieces.append(g.line_piece(cursor, np.asarray(ends[1], float)))
    return g.join_pieces(pieces)[0]


def _inset(ends, centres, depth: float):
    """Sidewalk end points: `depth` m into the block from the curb ends (which lie on a side
    road's curb, x fixed, or on the main road's, y fixed)."""
    out = []
    for end, (centre, _) in zip(ends, (centres[0], centres[-1]), strict=True):
        end = np.array(end, float)
        if abs(end[1] - centre[1]) > abs(end[0] - centre[0]):  # on a side road's curb
            end[0] += depth * np.sign(centre[0] - end[0])
        else:
            end[1] += depth
        out.append(end)
    return out


def _mirror(points: np.ndarray, sign: float) -> np.ndarray:
    return points if sign > 0 else points * np.array([1.0, -1.0])


def _mirror_samples(samples: np.ndarray, sign: float) -> np.ndarray:
    if sign > 0:
        return samples
    return samples * np.array([1.0, -1.0, -1.0, -1.0])


# ----------------------------------------------------------------------------- routes


def route_hops(layout: Layout) -> int:
    """The most junctions after its first a route may cross (one fewer than the grid has)."""
    return max(1, layout.key[0].count - 1)


def draw_route(layout: Layout, path: int, rng: np.random.Generator, hops: int) -> list[int]:
    """The paths a driver on `path` moves on to at the next junctions, -1 padded to `hops`: at
    each, one of the usable paths that start on the lane it leaves on, straight on twice as
    likely as a turn."""
    route, p = [], path
    while len(route) < hops and layout.path_segments[p, 2] >= 0:
        nxt = np.flatnonzero((layout.path_segments[:, 0] == layout.path_segments[p, 2])
                             & layout.usable)
        if nxt.size == 0:
            break
        straight = np.array([abs(_turn(layout, q)) < 0.5 for q in nxt])
        weight = np.where(straight, 2.0, 1.0)
        p = int(rng.choice(nxt, p=weight / weight.sum()))
        route.append(p)
    return route + [-1] * (hops - len(route))


def _turn(layout: Layout, p: int) -> float:
    i0 = layout.path_first[p]
    i1 = layout.path_first[p + 1] - 1 if p + 1 < layout.num_paths else \
        len(layout.sample_global_s) - 1
    return float(layout.sample_xyhk[i1, 2] - layout.sample_xyhk[i0, 2])
