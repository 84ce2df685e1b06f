"""Road layouts of the scene families: lanes, driver paths, road graph, off-road regions.

The layout model, its builder and the checks every layout goes through (paths clear of the
curbs, junction connectors' conflicts); the families' layouts are built on the builder in
`sim.generator.straight`, `.junction`, `.corridor` and `.roundabout`.

A layout is built in its own frame (junction centre or road middle at the origin, right-hand
traffic) from a few discrete parameters, so layouts are cached and shared by many scenes; each
scene then places traffic on it and moves the result by a random rigid motion (and a mirror for
left-hand traffic).

Vocabulary:
  segment  one lane piece with its own coordinate u (m from its start): an approach lane, a
           junction connector, an exit lane, a through lane, or a sidewalk.
  path     what one driver follows: a chain of at most three segments, sampled densely
           (`PATH_SPACING_M`) with heading and curvature. Drivers move along a path's arc length s.
  block    a region off the drivable surface (a corner block with its rounded curb, or
           the half-plane beyond a straight curb), stored as a polygon (convex at junctions and
           on straight roads; along a curving curb not) plus a rounding radius: block =
           polygon (+) disk(radius). Road edges are the blocks' boundaries.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely

from sim.data.scenario import LaneSubtype, RoadEdgeSubtype, RoadType
from sim.generator import geometry as g
from sim.generator import layout_kernels
from sim.geometry import box_corners

# Largest boxes the sweep checks must clear (vehicles drawn up to 5.2 x 2.1 m, margin added).
MAX_VEHICLE_LENGTH_M = 5.2
MAX_VEHICLE_WIDTH_M = 2.1
MAX_PEDESTRIAN_SIZE_M = 0.9
SWEEP_MARGIN_M = 0.25
# Global arc-length gap between concatenated paths: large enough that a braking envelope
# (reverse running minimum of v^2 + 2 b S) never leaks from one path into the previous one.
PATH_GAP_M = 400.0
CROSSWALK_WIDTH_M = 3.0
# Road edges close each road's open end this far beyond the end of its lanes.
MOUTH_M = 4.0
# Box-to-curb distances this close to the clearance threshold are left to shapely (GEOS
# computes distances its own way; the kernel's differ from its in the last bits).
NEAR_TOLERANCE_M = 1e-9

SEG_APPROACH, SEG_CONNECTOR, SEG_EXIT, SEG_LANE, SEG_SIDEWALK = range(5)
KIND_ROAD, KIND_SIDEWALK = 0, 1
# Limit classes: 0 main road, 1 side road, 2 sidewalk.
CLASS_MAIN, CLASS_SIDE, CLASS_WALK = 0, 1, 2


@dataclass
class Segment:
    kind: int
    samples: np.ndarray           # [n, 4] x, y, heading, curvature
    limit_classes: tuple[int, int]  # speed limit = min(limit[a], limit[b])
    arm: int = -1
    lane: int = -1
    direction: int = 0            # +1 / -1 along x on the straight road (0 elsewhere)
    # Road-frame coordinates [n, 2] (station along the road, lateral offset) on curved
    # corridors; None where the layout frame itself is the road frame (straight roads).
    frame: np.ndarray | None = None


@dataclass
class Layout:
    """A cached road layout. Path arrays are concatenated over paths (N samples, P paths)."""

    family: str
    key: tuple
    segments: list[Segment]
    path_segments: np.ndarray     # int [P, 3], -1 where absent
    path_seg_start: np.ndarray    # float [P, 3] s where each segment starts, inf where absent
    seg_offset: np.ndarray        # float [P, NSEG] s where segment starts in the path, nan if not
    path_first: np.ndarray        # int [P] index of the path's first sample
    path_length: np.ndarray       # float [P] m
    path_global0: np.ndarray      # float [P] global arc coordinate of the path's start
    path_kind: np.ndarray         # int [P] KIND_ROAD / KIND_SIDEWALK
    sample_global_s: np.ndarray          # float [N] global arc coordinate
    sample_xyhk: np.ndarray       # float [N, 4]
    sample_class: np.ndarray      # int [N, 2] limit classes of the sample's segment
    # Junction control (nan / False / 0 where a path has no connector).
    conn_start: np.ndarray        # float [P] s of the stop line (connector start)
    conn_end: np.ndarray          # float [P] s of the connector end
    stop_controlled: np.ndarray   # bool [P]
    rank: np.ndarray              # int [P] 0 main straight/right, 1 main left, 2 stop-controlled
    conflict: np.ndarray          # bool [P, P] connector sweeps overlap (False on the diagonal
    #                               and between paths leaving the same approach lane)
    # shadow[p, q]: paths from one approach lane diverge; while a driver on q has its centre at
    # most shadow[p, q] m into q's connector its box may still reach p's, so p's drivers follow
    # it as a leader (0 where unrelated).
    shadow: np.ndarray            # float [P, P] m
    # Straight road: direction along x and lane-change options.
    path_direction: np.ndarray    # int [P] +1 / -1 (0 for junction paths)
    # lane path -> [(s of the decision point, lane-change path, target lane path)]
    lane_changes: dict[int, list[tuple[float, int, int]]]
    lane_drop_path: int           # lane path that ends (must change lane), -1 if none
    lane_drop_stop_s: float       # where drivers on it wait for a gap
    # Road graph in the layout frame.
    road_polylines: list[np.ndarray]
    road_type: np.ndarray
    road_subtype: np.ndarray
    road_classes: np.ndarray      # int [R, 2] limit classes for lanes (-1 for other features)
    blocks: list[tuple[np.ndarray, float]]
    segment_road: np.ndarray      # int [NSEG] road polyline of a segment's lane, -1 if none
    path_arm: np.ndarray          # int [P] arm a junction path comes from (-1 elsewhere)
    signalised: bool = False      # traffic lights (by arm) instead of stop signs
    rejected_paths: list[int] = field(default_factory=list)
    setback_violations: int = 0
    envelopes: dict = field(default_factory=dict)   # cache: speed limits -> envelope, ...
    # Road-frame coordinates [N, 2] of the samples (station, offset) where the road curves:
    # drivers on corridors find leaders and gaps in this frame. None: the layout frame.
    sample_frame: np.ndarray | None = None
    _spacing: np.ndarray | None = None
    _last: np.ndarray | None = None

    def sample_index(self, path: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Index of the sample at or before arc length s on `path` and the fraction to the next
        one (paths are sampled uniformly); path and s broadcast."""
        if self._spacing is None:
            count = np.diff(np.append(self.path_first, len(self.sample_global_s)))
            self._last, self._spacing = count - 2, self.path_length / (count - 1)
        f = np.minimum(np.maximum(s, 0.0), self.path_length[path]) / self._spacing[path]
        i = np.minimum(f.astype(np.int64), self._last[path])
        return self.path_first[path] + i, f - i

    def interp(self, path: np.ndarray, s: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Linear interpolation of per-sample `values` [N] at arc length s on `path`."""
        idx, w = self.sample_index(path, s)
        return values[idx] * (1.0 - w) + values[idx + 1] * w

    def frame_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """Contiguous road-frame x and y columns of the samples (cached)."""
        if "xy" not in self.envelopes:
            xy = self.sample_xyhk if self.sample_frame is None else self.sample_frame
            self.envelopes["xy"] = (np.ascontiguousarray(xy[:, 0]),
                                    np.ascontiguousarray(xy[:, 1]))
        return self.envelopes["xy"]

    @property
    def num_paths(self) -> int:
        return int(self.path_length.shape[0])

    def paths_starting_with(self, seg: int) -> np.ndarray:
        return np.flatnonzero((self.path_segments[:, 0] == seg) & self.usable)

    def paths_through(self, seg: int) -> np.ndarray:
        return np.flatnonzero((self.path_segments == seg).any(1) & self.usable)

    @property
    def usable(self) -> np.ndarray:
        ok = np.ones(self.num_paths, bool)
        ok[self.rejected_paths] = False
        return ok


# ----------------------------------------------------------------------------- assembly


class _Builder:
    """Collects segments, paths and road features, then packs them into a `Layout`."""

    def __init__(self) -> None:
        self.segments: list[Segment] = []
        self.paths: list[list[int]] = []
        self.lines: list[tuple[np.ndarray, int, int, tuple[int, int]]] = []
        self.blocks: list[tuple[np.ndarray, float]] = []
        self.segment_road: list[int] = []

    def segment(self, seg: Segment, in_graph: bool = True) -> int:
        self.segments.append(seg)
        self.segment_road.append(-1)
        if in_graph and seg.kind != SEG_SIDEWALK:
            self.segment_road[-1] = len(self.lines)
            self.feature(seg.samples[:, :2], RoadType.LANE, LaneSubtype.SURFACE_STREET,
                         seg.limit_classes)
        return len(self.segments) - 1

    def feature(self, points: np.ndarray, road_type: int, subtype: int,
                classes: tuple[int, int] = (-1, -1), coarse: bool = True) -> None:
        pts = g.coarsen(points) if coarse and len(points) > 2 else points
        self.lines.append((np.asarray(pts, float), int(road_type), int(subtype), classes))

    def path(self, segs: list[int]) -> int:
        self.paths.append(segs)
        return len(self.paths) - 1

    def pack(self, family: str, key: tuple) -> Layout:
        P, nseg = len(self.paths), len(self.segments)
        path_segments = np.full((P, 3), -1, np.int64)
        path_seg_start = np.full((P, 3), np.inf)
        seg_offset = np.full((P, nseg), np.nan)
        samples, classes, S, first, length, g0, frames = [], [], [], [], [], [], []
        cursor, n_total = 0.0, 0
        for p, segs in enumerate(self.paths):
            pieces, s0 = [], 0.0
            for k, sid in enumerate(segs):
                seg = self.segments[sid]
                path_segments[p, k] = sid
                path_seg_start[p, k] = s0
                seg_offset[p, sid] = s0
                pieces.append(seg.samples)
                s0 += _length(seg.samples)
            joined, s_joined = g.join_pieces(pieces)
            xyhk, s = _uniform(joined, s_joined)
            if self.segments[segs[0]].frame is not None:
                frame = np.concatenate([self.segments[sid].frame[(k > 0):]
                                        for k, sid in enumerate(segs)])
                frames.append(np.column_stack([np.interp(s, s_joined, frame[:, k])
                                               for k in range(2)]))
            cls = np.zeros((len(s), 2), np.int64)
            for k, sid in enumerate(segs):
                cls[s >= path_seg_start[p, k] - 1e-9] = self.segments[sid].limit_classes
            samples.append(xyhk)
            classes.append(cls)
            S.append(cursor + s)
            first.append(n_total)
            length.append(s[-1])
            g0.append(cursor)
            n_total += len(s)
            cursor += s[-1] + PATH_GAP_M
        types = np.array([t for _, t, _, _ in self.lines], np.int8)
        return Layout(
            family=family, key=key, segments=self.segments,
            path_segments=path_segments, path_seg_start=path_seg_start, seg_offset=seg_offset,
            path_first=np.array(first), path_length=np.array(length), path_global0=np.array(g0),
            path_kind=np.array([KIND_SIDEWALK if self.segments[s[0]].kind == SEG_SIDEWALK
                                else KIND_ROAD for s in self.paths]),
            sample_global_s=np.concatenate(S), sample_xyhk=np.concatenate(samples),
            sample_class=np.concatenate(classes),
            conn_start=np.full(P, np.nan), conn_end=np.full(P, np.nan),
            stop_controlled=np.zeros(P, bool), rank=np.zeros(P, np.int64),
            conflict=np.zeros((P, P), bool), shadow=np.zeros((P, P)),
            path_direction=np.zeros(P, np.int64),
            lane_changes={}, lane_drop_path=-1,
            lane_drop_stop_s=np.inf,
            road_polylines=[pts for pts, _, _, _ in self.lines], road_type=types,
            road_subtype=np.array([s for _, _, s, _ in self.lines], np.int8),
            road_classes=np.array([c for _, _, _, c in self.lines], np.int64).reshape(-1, 2),
            blocks=self.blocks, segment_road=np.array(self.segment_road, np.int64),
            path_arm=np.full(P, -1, np.int64),
            sample_frame=np.concatenate(frames) if frames else None,
        )


def _uniform(xyhk: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Resample a path at equal arc-length steps of at most PATH_SPACING_M, so that positions
    along it are looked up by index arithmetic instead of a search."""
    n = max(2, int(np.ceil(s[-1] / g.PATH_SPACING_M)) + 1)
    su = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(su, s, xyhk[:, k]) for k in range(4)]), su


def _length(samples: np.ndarray) -> float:
    return float(np.sum(np.hypot(*np.diff(samples[:, :2], axis=0).T)))


def path_samples(layout: Layout, p: int) -> tuple[np.ndarray, np.ndarray]:
    """Samples [n, 4] and arc length [n] of path p."""
    i0 = layout.path_first[p]
    i1 = layout.path_first[p + 1] if p + 1 < layout.num_paths else len(layout.sample_global_s)
    return layout.sample_xyhk[i0:i1], layout.sample_global_s[i0:i1] - layout.path_global0[p]


# ----------------------------------------------------------------------------- helpers


def _close_mouth(b: _Builder, p0: np.ndarray, p1: np.ndarray, outward: np.ndarray,
                 big: float = 1000.0) -> None:
    """Road edge across the open end of a road (so the edges enclose the drivable surface) and
    the region beyond it (a half-plane, or a square of side 2 `big` on curving roads, which a
    half-plane could reach around) as a block. Paths end MOUTH_M before it, so boxes never
    reach it."""
    b.feature(g.line_piece(p0, p1, spacing=2.0)[:, :2], RoadType.ROAD_EDGE,
              RoadEdgeSubtype.BOUNDARY, coarse=False)
    side = g.left_normal(outward)
    mid = (p0 + p1) / 2
    poly = np.array([mid - big * side, mid + big * side, mid + big * side + big * outward,
                     mid - big * side + big * outward])
    b.blocks.append((_ccw(poly), 0.0))


def _ccw(poly: np.ndarray) -> np.ndarray:
    x, y = poly[:, 0], poly[:, 1]
    area = np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    return poly if area > 0 else poly[::-1]


# ----------------------------------------------------------------------------- checks


def _sweep_boxes(layout: Layout, p: int, s_lo: float, s_hi: float, length: float, width: float,
                 step: float = 0.5) -> np.ndarray:
    xyhk, s = path_samples(layout, p)
    q = np.arange(max(s_lo, 0.0), min(s_hi, s[-1]) + 1e-9, step)
    x, y = np.interp(q, s, xyhk[:, 0]), np.interp(q, s, xyhk[:, 1])
    h = np.interp(q, s, xyhk[:, 2])
    return box_corners(x, y, h, length, width)


def _junction_conflicts(layout: Layout) -> None:
    """conflict[p, q]: some position of a largest vehicle on p's junction part (stop line to
    connector end, plus half a car length either side) overlaps one on q's. Also counts stop-line
    setback violations: a connector sweep reaching a vehicle waiting at another stop line."""
    roads = np.flatnonzero(layout.path_kind == KIND_ROAD)
    L = MAX_VEHICLE_LENGTH_M + 2 * SWEEP_MARGIN_M
    W = MAX_VEHICLE_WIDTH_M + 2 * SWEEP_MARGIN_M
    hl = MAX_VEHICLE_LENGTH_M / 2
    sweeps = [_Sweep(_sweep_boxes(layout, p, layout.conn_start[p] - hl,
                                  layout.conn_end[p] + hl, L, W)) for p in roads]
    # Vehicles waiting at the stop line: centre from hl + 0.3 m to 20 m before it.
    waiting = [_Sweep(_sweep_boxes(layout, p, layout.conn_start[p] - 20.0,
                                   layout.conn_start[p] - hl - 0.3, L, W)) for p in roads]
    first_seg = layout.path_segments[:, 0]
    n = len(roads)
    i, j = np.triu_indices(n, 1)
    apart = first_seg[roads[i]] != first_seg[roads[j]]
    # Connector sweeps k < n, waiting sweeps n + k: each pair of other approach lanes is tested
    # for a conflict once and for setbacks both ways.
    wi, wj = np.nonzero(first_seg[roads][:, None] != first_seg[roads][None, :])
    hits = _sweep_pairs(sweeps + waiting, np.concatenate([i[apart], wi]),
                        np.concatenate([j[apart], n + wj]))
    conflict = hits[:int(apart.sum())]
    layout.conflict[roads[i[apart][conflict]], roads[j[apart][conflict]]] = True
    layout.conflict[roads[j[apart][conflict]], roads[i[apart][conflict]]] = True
    layout.setback_violations = int(hits[int(apart.sum()):].sum())
    for a, b in zip(i[~apart], j[~apart], strict=True):
        # Same approach lane: drivers queue in order and follow each other through the shared
        # start of their connectors instead of reserving against each other.
        p, q = roads[a], roads[b]
        layout.shadow[p, q] = _shadow(layout, q, sweeps[a], L, W)
        layout.shadow[q, p] = _shadow(layout, p, sweeps[b], L, W)


def _shadow(layout: Layout, q: int, sweep_p: _Sweep, length: float, width: float) -> float:
    """How far (m, centre along q's connector) a largest box on q still overlaps path p's sweep
    (the overlapping positions form a prefix because sibling connectors only diverge)."""
    conn_len = layout.conn_end[q] - layout.conn_start[q]
    u = np.arange(0.0, conn_len + 1e-9, 0.5)
    boxes = _sweep_boxes(layout, q, layout.conn_start[q], layout.conn_end[q], length, width)
    last = np.flatnonzero(_overlap_each(boxes, sweep_p))
    return float(u[last[-1]] + 0.5) if last.size else 0.0


class _Sweep:
    """Boxes [n, 4, 2] with what every overlap test of them needs, computed once: their centres,
    the smallest half-width (inscribed circles), the largest circumradius and the centres'
    bounds. One junction layout tests each sweep against dozens of others."""

    def __init__(self, boxes: np.ndarray):
        self.boxes = boxes
        self.centres = boxes.mean(1)
        self.inner = _norm(boxes[:, 1] - boxes[:, 2]).min() / 2
        self.outer = _norm(boxes - self.centres[:, None]).max()
        self.lo, self.hi = self.centres.min(0), self.centres.max(0)


def _norm(v: np.ndarray) -> np.ndarray:
    """Euclidean length over the last axis (of size 2), as `np.linalg.norm` computes it."""
    return np.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1])


def _sweep_pairs(sweeps: list[_Sweep], first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """Whether some box of sweeps[first[m]] overlaps some box of sweeps[second[m]], per m."""
    out = np.zeros(len(first), np.bool_)
    if not len(first):
        return out
    start = np.concatenate([[0], np.cumsum([len(w.boxes) for w in sweeps])]).astype(np.int64)
    layout_kernels.sweep_pairs_overlap(
        np.concatenate([w.boxes for w in sweeps]), np.concatenate([w.centres for w in sweeps]),
        start, np.array([w.inner for w in sweeps]), np.array([w.outer for w in sweeps]),
        np.array([w.lo for w in sweeps]), np.array([w.hi for w in sweeps]),
        first.astype(np.int64), second.astype(np.int64), out)
    return out


def _any_overlap(a: _Sweep, b: _Sweep) -> bool:
    """Whether some box of a overlaps some box of b."""
    return bool(_sweep_pairs([a, b], np.array([0]), np.array([1]))[0])


def _overlap_each(a: np.ndarray, b: _Sweep) -> np.ndarray:
    """Per box of a [n, 4, 2]: whether it overlaps some box of b (`_any_overlap` of each box
    alone, in one pass)."""
    ca = a.mean(1)
    inner = _norm(a[:, 1] - a[:, 2]) / 2 + b.inner
    outer = _norm(a - ca[:, None]).max(1) + b.outer
    hit = np.zeros(len(a), np.bool_)
    layout_kernels.boxes_overlap_sweep(a, ca, inner, outer, b.boxes, b.centres, hit)
    return hit


def check_layout_clearance(layout: Layout, stride: int = 1) -> None:
    """Reject paths on which a largest box (vehicle on roads, pedestrian on sidewalks) would
    touch a curb: road boxes must keep `SWEEP_MARGIN_M` outside every block, sidewalk boxes
    that far inside their block. Boxes at every `stride`-th sample and the last (long gently
    curving roads use a stride of 2 m: over it their curbs bend far less than the margin).

    All paths' boxes go to each (prepared) block in one call: distances to curbs of hundreds of
    vertices, box by box, were most of a curved layout's cost."""
    road, walk = [], []
    for p in range(layout.num_paths):
        xyhk, _ = path_samples(layout, p)
        if stride > 1:
            xyhk = np.vstack([xyhk[:-1:stride], xyhk[-1:]])
        if layout.path_kind[p] == KIND_ROAD:
            road.append((p, box_corners(xyhk[:, 0], xyhk[:, 1], xyhk[:, 2],
                                        MAX_VEHICLE_LENGTH_M + 2 * SWEEP_MARGIN_M,
                                        MAX_VEHICLE_WIDTH_M + 2 * SWEEP_MARGIN_M)))
        else:
            size = MAX_PEDESTRIAN_SIZE_M + 2 * SWEEP_MARGIN_M
            walk.append((p, box_corners(xyhk[:, 0], xyhk[:, 1], xyhk[:, 2], size, size)))
    blocks = [(shapely.Polygon(poly), r) for poly, r in layout.blocks]
    shapely.prepare([block for block, _ in blocks])
    rejected = _touching_a_block(road, blocks) | _outside_every_block(walk, blocks)
    layout.rejected_paths = sorted(rejected)


def _touching_a_block(paths: list[tuple[int, np.ndarray]], blocks) -> set[int]:
    """Paths some of whose boxes [n, 4, 2] come within a block's rounding radius + 1e-6 of its
    polygon (a block is polygon (+) disk(radius)). A box is that near when it is that near one
    edge of the polygon or lies inside it (then so does its first corner). The distances of
    boxes to the edges (cut short, so that each edge's bounds hold few boxes) come from a
    kernel; shapely settles the few boxes whose distance the kernel finds too close to the
    threshold to tell (a tree of shapely boxes for all of them was most of a layout's cost)."""
    if not paths:
        return set()
    corners = np.concatenate([b for _, b in paths])
    owner = np.repeat(np.arange(len(paths)), [len(b) for _, b in paths])
    near = np.zeros(len(corners), bool)
    edges, reach = [], []
    for block, radius in blocks:
        near |= shapely.intersects_xy(block, corners[:, 0, 0], corners[:, 0, 1])
        pieces = _short_edges(shapely.get_coordinates(block.exterior))
        edges.append(pieces)
        reach.append(np.full(len(pieces), radius + 1e-6))
    edges, reach = np.concatenate(edges), np.concatenate(reach)
    unsure = np.zeros(len(corners), bool)
    lo, hi = np.empty((len(corners), 2)), np.empty((len(corners), 2))
    layout_kernels.box_bounds(corners, lo, hi)
    layout_kernels.boxes_near_edges(corners, lo, hi, np.argsort(lo[:, 0], kind="stable"), edges,
                                   reach, NEAR_TOLERANCE_M, near, unsure)
    ask = np.flatnonzero(unsure & ~near)
    if ask.size:
        tree = shapely.STRtree(shapely.polygons(corners[ask]))
        _, hit = tree.query(shapely.linestrings(edges), predicate="dwithin", distance=reach)
        near[ask[hit]] = True
    return {paths[i][0] for i in np.unique(owner[near])}


def _short_edges(ring: np.ndarray, longest: float = 10.0) -> np.ndarray:
    """The edges [k, 2, 2] of a closed ring [n + 1, 2], those longer than `longest` m cut into
    equal pieces (so that each piece's bounding box holds few boxes)."""
    a, b = ring[:-1], ring[1:]
    count = np.maximum(1, np.ceil(np.hypot(*(b - a).T) / longest)).astype(np.int64)
    edge = np.repeat(np.arange(len(a)), count)
    k = np.arange(len(edge)) - np.repeat(np.cumsum(count) - count, count)
    t0, t1 = k / count[edge], (k + 1) / count[edge]
    d = (b - a)[edge]
    return np.stack([a[edge] + t0[:, None] * d, a[edge] + t1[:, None] * d], 1)


def _outside_every_block(paths: list[tuple[int, np.ndarray]], blocks) -> set[int]:
    """Paths no single block holds every box corner of (within its radius - 1e-6)."""
    held = set()
    for p, boxes in paths:
        corners = boxes.reshape(-1, 2)
        lo, hi = corners.min(0), corners.max(0)
        for block, radius in blocks:
            x0, y0, x1, y1 = shapely.bounds(block)
            # The corners' bounds must lie within the block's (grown by the radius) first.
            if (lo >= np.array([x0, y0]) - radius).all() and \
                    (hi <= np.array([x1, y1]) + radius).all() and \
                    _inside_block(corners, block, radius):
                held.add(p)
                break
    return {p for p, _ in paths} - held


def _inside_block(corners: np.ndarray, block, radius: float) -> bool:
    """Whether every point [N, 2] lies inside the (prepared) polygon (+) disk(radius), by at
    least 1e-6: the signed distance (negative inside) is <= radius - 1e-6. A kernel decides
    unless some point lies too close to its threshold to tell; shapely decides those."""
    verdict = layout_kernels.points_in_block(corners, shapely.get_coordinates(block.exterior),
                                             radius, NEAR_TOLERANCE_M)
    if verdict >= 0:
        return bool(verdict)
    points = shapely.points(corners)
    inside = shapely.intersects(block, points)
    if radius < 1e-6 and inside.any() and \
            shapely.dwithin(points[inside], block.exterior, 1e-6 - radius).any():
        return False
    outside = points[~inside]
    return outside.size == 0 or (
        radius > 1e-6 and bool(shapely.dwithin(block, outside, radius - 1e-6).all()))
