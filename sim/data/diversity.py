"""How varied a store's maps are: layout signatures of its scenes and how far each test scene
is from the nearest training scene in that signature space.

A signature is computed from a scene's road graph alone (polylines and their types), so it
means the same for generated and real (WOMD) scenes, and is unchanged by moving, rotating or
mirroring a map. It is a vector of small integers, each a binned measure of the layout:

  lanes, edges   lane / road-edge polyline counts, on a log scale (two bins per doubling)
  junctions      places where lanes branch or merge: lane-polyline endpoints where three or
                 more lane ends meet, chained together when within `JUNCTION_LINK_M` (capped);
                 a generated junction grid (`sim.generator.grid`) counts each of its 2-4
                 junctions, every other generated family at most one
  lane_length    total lane length, on a log scale (a bin per factor `LENGTH_STEP`)
  curvature      share of the lane length on gently / sharply curving lanes, in quarters
  orientation_k  how much the lanes' directions repeat every 360/k degrees, k = 2, 4, 6: the
                 length-weighted |mean of exp(i k heading)| (1 for one straight road at k = 2,
                 for a right-angle crossing at k = 4, 0 for a ring), in quarters; these do not
                 change when the map turns or mirrors, as direction bins would at their edges

Two scenes share a signature when every component agrees; the distance between signatures is
the sum of the components' absolute differences (L1), so 0 means the same signature.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from sim.data.scenario import SPLITS, RoadType
from sim.data.store import ScenarioStore, StoreError

FIELDS = ("lanes", "edges", "junctions", "lane_length", "curvature_gentle", "curvature_sharp",
          "orientation_2", "orientation_4", "orientation_6")
ORIENTATION_ORDERS = (2, 4, 6)
# Lane ends closer than this are one node of the lane graph.
ENDPOINT_CELL_M = 0.5
JUNCTION_LINK_M = 60.0
MAX_JUNCTIONS = 9
LENGTH_STEP = 1.5
# Mean |curvature| (1/m) of a lane above which it counts as curving gently / sharply (radii
# below 1000 m / 50 m).
GENTLE_CURVATURE = 1.0 / 1000.0
SHARP_CURVATURE = 1.0 / 50.0
ROAD_COLUMNS = ["road_points", "road_offsets", "road_type"]


def signature(road_points: np.ndarray, road_offsets: np.ndarray,
              road_type: np.ndarray) -> tuple[int, ...]:
    """The layout signature (`FIELDS`) of one road graph: points [P, 2+] (x, y first),
    offsets [R + 1] into them, a type per polyline [R]."""
    xy = np.asarray(road_points, np.float64)[:, :2]
    offsets = np.asarray(road_offsets, np.int64)
    types = np.asarray(road_type)
    pts, counts = _lane_points(xy, offsets, types)
    n_edges = int(np.sum(types == RoadType.ROAD_EDGE))
    length, turning, orient = _lane_measures(pts, counts)
    total = float(length.sum())
    gentle = float(length[(turning > GENTLE_CURVATURE) & (turning <= SHARP_CURVATURE)].sum())
    sharp = float(length[turning > SHARP_CURVATURE].sum())
    ends = np.cumsum(counts)
    junctions = _junctions(np.concatenate([pts[ends - counts], pts[ends - 1]]))
    return (_log_bin(len(counts)), _log_bin(n_edges), min(junctions, MAX_JUNCTIONS),
            int(np.floor(np.log1p(total / 50.0) / np.log(LENGTH_STEP))),
            _quarters(gentle, total), _quarters(sharp, total), *_orientation(orient, total))


def _lane_points(xy: np.ndarray, offsets: np.ndarray,
                 types: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The points of the lane polylines of two or more points, one after the other [n, 2], and
    each one's point count (gathered by index arithmetic: a scene has hundreds of lanes)."""
    lane = np.flatnonzero(types == RoadType.LANE)
    counts = offsets[lane + 1] - offsets[lane]
    lane, counts = lane[counts >= 2], counts[counts >= 2]
    within = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    return xy[np.repeat(offsets[lane], counts) + within], counts


def _log_bin(count: int) -> int:
    return int(np.round(2.0 * np.log2(1.0 + count)))


def _quarters(part: float, whole: float) -> int:
    return int(np.round(4.0 * part / whole)) if whole > 0 else 0


def _lane_measures(pts: np.ndarray,
                   counts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per lane (points `pts` [n, 2], `counts` per lane): length (m) and mean |curvature|
    (total turning / length); per lane segment: (unit direction as a complex number, length)."""
    n_lanes = len(counts)
    if n_lanes == 0:
        return np.zeros(0), np.zeros(0), np.zeros((0, 2), complex)
    ends = np.cumsum(counts)
    d = np.diff(pts, axis=0)
    inside = np.ones(len(d), bool)
    inside[ends[:-1] - 1] = False  # the step from one lane's last point to the next lane's first
    seg_len = np.hypot(d[:, 0], d[:, 1])
    heading = np.arctan2(d[:, 1], d[:, 0])
    turn = np.abs((np.diff(heading) + np.pi) % (2 * np.pi) - np.pi)
    turn_ok = inside[1:] & inside[:-1] & (seg_len[1:] > 0) & (seg_len[:-1] > 0)
    lane_of_seg = np.repeat(np.arange(n_lanes), counts - 1)
    # Turn j is at the point between segments j and j + 1, which starts in lane k when
    # ends[k - 1] <= j < ends[k].
    lane_of_turn = np.searchsorted(ends, np.arange(len(d) - 1), side="right")
    length = np.bincount(lane_of_seg, seg_len[inside], n_lanes)
    turning = np.bincount(lane_of_turn[turn_ok], turn[turn_ok], n_lanes)
    mean_curv = np.divide(turning, length, out=np.zeros(n_lanes), where=length > 0)
    keep = inside & (seg_len > 0)
    unit = (d[keep, 0] + 1j * d[keep, 1]) / seg_len[keep]
    orient = np.column_stack([unit, seg_len[keep]])
    return length, mean_curv, orient


def _orientation(orient: np.ndarray, total: float) -> list[int]:
    """Length-weighted circular moments of the lane directions (`ORIENTATION_ORDERS`), in
    quarters. `orient` holds each segment's unit direction as a complex number and its
    length; powers of the direction replace trigonometry (real maps have 10^5 segments)."""
    if total <= 0:
        return [0] * len(ORIENTATION_ORDERS)
    z2 = orient[:, 0] * orient[:, 0]
    z4 = z2 * z2
    powers = {2: z2, 4: z4, 6: z4 * z2}
    weight = orient[:, 1].real
    return [_quarters(float(np.hypot((weight * powers[k].real).sum(),
                                     (weight * powers[k].imag).sum())), total)
            for k in ORIENTATION_ORDERS]


def _junctions(ends: np.ndarray) -> int:
    """Branch points of the lane graph (a node where three or more of the lane ends [k, 2]
    meet), counted as groups of branch points chained within `JUNCTION_LINK_M` of each
    other."""
    if len(ends) == 0:
        return 0
    cells = np.round(ends / ENDPOINT_CELL_M).astype(np.int64)
    # One integer per cell (|cell| < 2^31 for maps within 1000 km), which np.unique sorts
    # far faster than rows.
    _, first, degree = np.unique(cells[:, 0] * (1 << 32) + cells[:, 1], return_index=True,
                                 return_counts=True)
    branch = cells[first[degree >= 3]] * ENDPOINT_CELL_M
    return _groups(branch, JUNCTION_LINK_M)


def _groups(points: np.ndarray, link: float) -> int:
    """Connected components of the points under 'closer than `link`' (single linkage)."""
    n = len(points)
    label = np.arange(n)
    if n == 0:
        return 0
    close = np.hypot(*(points[:, None] - points[None]).transpose(2, 0, 1)) < link
    for _ in range(n):
        # Each pass gives every point the smallest label among its neighbours.
        new = np.where(close, label[None, :], n).min(1)
        if (new == label).all():
            break
        label = new
    return int(len(np.unique(label)))


def distance(a: Iterable[int], b: Iterable[int]) -> int:
    """L1 distance between two signatures (0: the same signature)."""
    return int(np.abs(np.asarray(tuple(a)) - np.asarray(tuple(b))).sum())


def nearest_distances(test: np.ndarray, train: np.ndarray) -> np.ndarray:
    """For each test signature [n, F], the L1 distance to the nearest train signature [m, F]."""
    if len(test) == 0 or len(train) == 0:
        return np.zeros(0, np.int64)
    unique = np.unique(train, axis=0)
    return np.abs(test[:, None, :] - unique[None]).sum(-1).min(1)


def summary(by_split: dict[str, np.ndarray]) -> dict:
    """The diversity block of `data info`: how many signatures, how many distinct (over the
    store and per split), and the test scenes' distances to their nearest training scene."""
    every = [s for s in by_split.values() if len(s)]
    allsig = np.concatenate(every) if every else np.zeros((0, len(FIELDS)), np.int64)
    out = {"fields": list(FIELDS), "signatures": int(len(allsig)),
           "distinct": int(len(np.unique(allsig, axis=0))) if len(allsig) else 0,
           "distinct_by_split": {k: int(len(np.unique(v, axis=0))) if len(v) else 0
                                 for k, v in by_split.items()}}
    near = nearest_distances(by_split.get("test", allsig[:0]), by_split.get("train", allsig[:0]))
    out["test_nearest_train"] = None if near.size == 0 else {
        "mean": float(near.mean()), "median": float(np.median(near)),
        "zero_share": float(np.mean(near == 0)), "max": int(near.max())}
    return out


def store_signatures(store: ScenarioStore) -> dict[str, np.ndarray]:
    """Signatures [n, F] of every scene of each split, in id order, reading only the road
    columns of the store's files."""
    out = {}
    for split in SPLITS:
        rows = []
        for entry in store.manifest["splits"][split]["files"]:
            rows += [signature(*r) for r in _road_rows(store.path / entry["file"])]
        out[split] = np.array(rows, np.int64).reshape(-1, len(FIELDS))
    return out


def _road_rows(target) -> Iterable[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    try:
        table = pq.read_table(target, columns=ROAD_COLUMNS, page_checksum_verification=True)
    except (OSError, KeyError, pa.ArrowException) as exc:
        raise StoreError(f"cannot read the road graph of {target}: "
                         f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
                         ) from exc
    cols = {}
    for name in ROAD_COLUMNS:
        col = table.column(name).combine_chunks()
        cols[name] = (col.offsets.to_numpy(), col.values.to_numpy(zero_copy_only=False))
    for i in range(table.num_rows):
        pts, offs, types = (cols[n][1][cols[n][0][i]:cols[n][0][i + 1]] for n in ROAD_COLUMNS)
        yield pts.reshape(-1, 3), offs, types


def store_diversity(store: ScenarioStore) -> dict:
    """`summary` of a store's signatures."""
    return summary(store_signatures(store))
