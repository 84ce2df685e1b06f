"""Straight-road layouts: multi-lane roads with lane changes, a dropped lane (merge), markings."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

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

LANE_CHANGE_LENGTH_M = 60.0
DECISION_SPACING_M = 25.0


@dataclass(frozen=True)
class StraightSpec:
    """A straight two-way road along x (eastbound lanes at y < 0 for right-hand traffic).

    lane_drop: the outermost eastbound lane ends at `drop_x_m` and its drivers must merge.
    clearance_stride: the curb check's sample stride (`check_layout_clearance`).
    """

    family: str
    lanes: int
    lane_width_m: float
    lane_drop: bool
    half_length_m: float = 150.0
    drop_x_m: float = 30.0
    taper_m: float = 50.0
    clearance_stride: int = 1


@lru_cache(maxsize=64)
def straight_layout(spec: StraightSpec) -> Layout:
    n, w, half = spec.lanes, spec.lane_width_m, spec.half_length_m
    b = _Builder()
    lanes: dict[tuple[int, int], int] = {}
    drop = (1, n - 1) if spec.lane_drop else None
    for direction in (1, -1):
        for k in range(n):
            y = -direction * (k + 0.5) * w
            x_end = spec.drop_x_m if (direction, k) == drop else half
            p0 = np.array([-direction * half, y])
            p1 = np.array([direction * x_end, y])
            seg = b.segment(Segment(SEG_LANE, g.line_piece(p0, p1), (CLASS_MAIN, CLASS_MAIN),
                                    lane=k, direction=direction), in_graph=(direction, k) != drop)
            lanes[direction, k] = b.path([seg])
    if drop is not None:
        _dropped_lane_feature(b, spec)
    _straight_markings(b, spec)
    lc_meta = []
    for (direction, k), lane_path in lanes.items():
        for target in (k - 1, k + 1):
            if not 0 <= target < n or (direction, target) == drop:
                continue
            x_last = (spec.drop_x_m if (direction, k) == drop else half - 20.0)
            x_last -= LANE_CHANGE_LENGTH_M
            for x_d in np.arange(-half + 20.0, x_last + 1e-9, DECISION_SPACING_M):
                seg = b.segment(Segment(SEG_LANE, _lane_change(spec, direction, k, target, x_d),
                                        (CLASS_MAIN, CLASS_MAIN), direction=direction),
                                in_graph=False)
                lc_meta.append((lane_path, x_d + half, b.path([seg]), lanes[direction, target]))
    for direction in (1, -1):
        for depth, sign in ((1.3, 1), (2.8, -1)):
            y = -direction * (n * w + depth)
            pts = np.array([[-sign * (half - 3.0), y], [sign * (half - 3.0), y]])
            seg = b.segment(Segment(SEG_SIDEWALK, g.line_piece(*pts), (CLASS_WALK, CLASS_WALK),
                                    direction=sign))
            b.path([seg])
    layout = b.pack(spec.family, (spec,))
    layout.path_direction[:] = [b.segments[segs[0]].direction for segs in b.paths]
    for lane_path, s_d, lc_path, target in lc_meta:
        layout.lane_changes.setdefault(lane_path, []).append((s_d, lc_path, target))
    if drop is not None:
        layout.lane_drop_path = lanes[drop]
        layout.lane_drop_stop_s = spec.drop_x_m - LANE_CHANGE_LENGTH_M + half
    check_layout_clearance(layout, stride=spec.clearance_stride)
    return layout


def _lane_change(spec: StraightSpec, direction: int, k: int, target: int, x_d: float) -> np.ndarray:
    w, half = spec.lane_width_m, spec.half_length_m
    y0 = -direction * (k + 0.5) * w
    heading = 0.0 if direction > 0 else np.pi
    # Moving to a lane further from the centre line is a move to the driver's right.
    shift = -w if target > k else w
    start, p_lc = np.array([-direction * half, y0]), np.array([direction * x_d, y0])
    lc = g.lane_change_piece(p_lc, heading, LANE_CHANGE_LENGTH_M, shift)
    end = np.array([direction * half, -direction * (target + 0.5) * w])
    samples, _ = g.join_pieces([g.line_piece(start, p_lc), lc, g.line_piece(lc[-1, :2], end)])
    return samples


def _dropped_lane_feature(b: _Builder, spec: StraightSpec) -> None:
    """Road-graph centreline of the dropped lane: straight, then blending into the next lane
    along the taper."""
    n, w, half = spec.lanes, spec.lane_width_m, spec.half_length_m
    y = -(n - 0.5) * w
    straight = g.line_piece(np.array([-half, y]), np.array([spec.drop_x_m, y]))
    blend = g.lane_change_piece(np.array([spec.drop_x_m, y]), 0.0, spec.taper_m, w)
    samples, _ = g.join_pieces([straight, blend])
    b.feature(samples[:, :2], RoadType.LANE, LaneSubtype.SURFACE_STREET, (CLASS_MAIN, CLASS_MAIN))


def _straight_markings(b: _Builder, spec: StraightSpec) -> None:
    n, w, half = spec.lanes, spec.lane_width_m, spec.half_length_m
    big = 4 * half

    def line(y: float, x0: float, x1: float, subtype: int) -> None:
        b.feature(g.line_piece(np.array([x0, y]), np.array([x1, y]), 2.0)[:, :2],
                  RoadType.ROAD_LINE, subtype, coarse=False)

    line(0.0, -half, half, RoadLineSubtype.SOLID_DOUBLE_YELLOW)
    for k in range(1, n):
        line(k * w, half, -half, RoadLineSubtype.BROKEN_SINGLE_WHITE)
        x_end = spec.drop_x_m if (spec.lane_drop and k == n - 1) else half
        line(-k * w, -half, x_end, RoadLineSubtype.BROKEN_SINGLE_WHITE)
    end = half + MOUTH_M
    north = np.array([[end, n * w], [-end, n * w]])
    b.feature(g.line_piece(*north, spacing=2.0)[:, :2], RoadType.ROAD_EDGE,
              RoadEdgeSubtype.BOUNDARY, coarse=False)
    b.blocks.append((_ccw(np.array([[big, n * w], [-big, n * w], [-big, big], [big, big]])), 0.0))
    south_y = -n * w
    if spec.lane_drop:
        x_m, x_t = spec.drop_x_m, spec.drop_x_m + spec.taper_m
        edge = np.concatenate([
            g.line_piece(np.array([-end, south_y]), np.array([x_m, south_y]), 2.0)[:-1, :2],
            g.line_piece(np.array([x_m, south_y]), np.array([x_t, south_y + w]), 2.0)[:-1, :2],
            g.line_piece(np.array([x_t, south_y + w]), np.array([end, south_y + w]), 2.0)[:, :2],
        ])
        slope = np.array([spec.taper_m, w]) / np.hypot(spec.taper_m, w)
        top = np.array([x_t, south_y + w])
        far_down = top - big * slope
        poly = np.array([top, far_down, [far_down[0], -3 * big], [big, -3 * big],
                         [big, south_y + w]])
        b.blocks.append((_ccw(poly), 0.0))
    else:
        edge = g.line_piece(np.array([-end, south_y]), np.array([end, south_y]), 2.0)[:, :2]
    b.feature(edge, RoadType.ROAD_EDGE, RoadEdgeSubtype.BOUNDARY, coarse=False)
    b.blocks.append((_ccw(np.array([[-big, south_y], [big, south_y], [big, -big],
                                    [-big, -big]])), 0.0))
    east_south = south_y + w if spec.lane_drop else south_y
    _close_mouth(b, np.array([end, east_south]), np.array([end, n * w]), np.array([1.0, 0.0]))
    _close_mouth(b, np.array([-end, n * w]), np.array([-end, south_y]), np.array([-1.0, 0.0]))
