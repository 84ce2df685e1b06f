"""The layout checks' fast paths (a tree of boxes against cut curb edges, prepared blocks,
overlap tests of whole sweeps at once) decide exactly what the plain shapely computation
decides, box by box, including on layouts where some paths do touch a curb."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from sim.generator import geometry as g
from sim.generator import layout as lay
from sim.generator import layout_kernels
from sim.generator import roundabout as rb
from sim.generator.corridor import CorridorSpec, corridor_layout
from sim.generator.junction import JunctionSpec, junction_layout
from sim.generator.layout import path_samples
from sim.generator.roundabout import RoundaboutSpec, roundabout_layout
from sim.geometry import box_corners
from tests import layout_twins as twins


def _reference_rejected(layout, stride: int = 1) -> list[int]:
    """The clearance check written plainly: every box's distance to every block polygon."""
    rejected = []
    for p in range(layout.num_paths):
        xyhk, _ = path_samples(layout, p)
        if stride > 1:
            xyhk = np.vstack([xyhk[:-1:stride], xyhk[-1:]])
        road = layout.path_kind[p] == lay.KIND_ROAD
        length = lay.MAX_VEHICLE_LENGTH_M if road else lay.MAX_PEDESTRIAN_SIZE_M
        width = lay.MAX_VEHICLE_WIDTH_M if road else lay.MAX_PEDESTRIAN_SIZE_M
        boxes = box_corners(xyhk[:, 0], xyhk[:, 1], xyhk[:, 2], length + 2 * lay.SWEEP_MARGIN_M,
                            width + 2 * lay.SWEEP_MARGIN_M)
        if road:
            ok = all((shapely.distance(shapely.polygons(boxes), shapely.Polygon(poly))
                      > r + 1e-6).all() for poly, r in layout.blocks)
        else:
            ok = any(_corners_inside(boxes, poly, r) for poly, r in layout.blocks)
        if not ok:
            rejected.append(p)
    return rejected


def _corners_inside(boxes, poly, radius) -> bool:
    block = shapely.Polygon(poly)
    corners = shapely.points(boxes.reshape(-1, 2))
    signed = np.where(shapely.intersects(corners, block),
                      -shapely.distance(corners, block.exterior), shapely.distance(corners, block))
    return bool((signed <= radius - 1e-6).all())


def _layouts():
    yield junction_layout(JunctionSpec("skewed", (0.0, 70.0, 190.0, 250.0), (2, 1, 2, 1),
                                       (2, 1, 2, 1), (True, False, True, False), False, 3.5,
                                       6.0)), 1
    yield roundabout_layout(RoundaboutSpec("roundabout", (0.0, 110.0, 240.0),
                                           (True, False, True), 3.5, 14.0)), 1
    yield corridor_layout(CorridorSpec("curved", 2, 1, 3.7, ((30.0, 0.0), (60.0, 1 / 90.0),
                                                             (120.0, 1 / 90.0),
                                                             (150.0, 0.0)))), 8


@pytest.mark.parametrize("case", range(3))
def test_clearance_check_agrees_with_the_plain_computation(case):
    layout, stride = list(_layouts())[case]
    assert layout.rejected_paths == _reference_rejected(layout, stride)
    # A block dropped on the road, large enough to swallow whole boxes (no curb edge near
    # them): the paths under it (and only those) go.
    xy = layout.sample_xyhk[layout.path_first[0] + 40, :2]
    square = xy + 8.0 * np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    layout.blocks = layout.blocks + [(square, 0.3)]
    try:
        lay.check_layout_clearance(layout, stride)
        expected = _reference_rejected(layout, stride)
        assert 0 in expected and len(expected) < layout.num_paths
        assert layout.rejected_paths == expected
        # A block around the whole layout: no curb edge is near any box, only the corners
        # tell that every road box lies inside it.
        layout.blocks[-1] = (3000.0 * np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0],
                                                [-1.0, 1.0]]), 0.0)
        lay.check_layout_clearance(layout, stride)
        roads = np.flatnonzero(layout.path_kind == lay.KIND_ROAD).tolist()
        assert layout.rejected_paths == _reference_rejected(layout, stride)
        assert set(roads) <= set(layout.rejected_paths)
    finally:
        layout.blocks = layout.blocks[:-1]
        lay.check_layout_clearance(layout, stride)


def test_sweep_overlaps_agree_with_shapely():
    rng = np.random.default_rng(4)
    for _ in range(40):
        a = box_corners(*rng.uniform(-10, 10, (2, 6)), rng.uniform(-3, 3, 6), 4.0, 1.8)
        b = box_corners(*rng.uniform(-10, 10, (2, 9)), rng.uniform(-3, 3, 9), 5.0, 2.0)
        union_b = shapely.union_all(shapely.polygons(b))
        each = shapely.intersects(shapely.polygons(a), union_b)
        assert lay._overlap_each(a, lay._Sweep(b)).tolist() == each.tolist()
        assert lay._any_overlap(lay._Sweep(a), lay._Sweep(b)) == bool(each.any())


# ----------------------------------------------------------------------------- numba twins


def _random_boxes(rng, n: int, spread: float = 10.0) -> np.ndarray:
    return box_corners(*rng.uniform(-spread, spread, (2, n)), rng.uniform(-3, 3, n),
                       rng.uniform(0.5, 6.0, n), rng.uniform(0.5, 2.5, n))


def test_layout_kernels_match_numpy_twins():
    rng = np.random.default_rng(7)
    seen = set()
    for _ in range(200):
        a = _random_boxes(rng, int(rng.integers(1, 12)))
        b = _random_boxes(rng, int(rng.integers(1, 12)))
        expect = twins.sweeps_overlap_numpy(a, b)
        seen.add(expect)
        assert lay._any_overlap(lay._Sweep(a), lay._Sweep(b)) == expect
        assert lay._overlap_each(a, lay._Sweep(b)).tolist() == \
            twins.overlap_each_numpy(a, b).tolist()
    assert seen == {True, False}


def test_box_segment_distances_match_the_twin_and_shapely():
    rng = np.random.default_rng(8)
    boxes = _random_boxes(rng, 300)
    for _ in range(20):
        seg = rng.uniform(-12, 12, (2, 2))
        kernel = np.array([layout_kernels.box_segment_distance(b, *seg[0], *seg[1])
                           for b in boxes])
        exact = shapely.distance(shapely.polygons(boxes), shapely.LineString(seg))
        assert np.allclose(kernel, twins.box_segment_distance_numpy(boxes, seg), atol=1e-12)
        assert np.allclose(kernel, exact, atol=1e-12)
        assert (kernel == 0).any() and (kernel > 0).any()


def test_boxes_near_edges_leaves_the_close_calls_to_the_caller():
    """Boxes clearly inside the reach are near, clearly outside are not, and those within the
    tolerance of it are marked unsure (here a box whose corner lies exactly at the reach)."""
    rng = np.random.default_rng(9)
    boxes = _random_boxes(rng, 400)
    edges = rng.uniform(-12, 12, (30, 2, 2))
    reach = rng.uniform(0.0, 2.0, 30)
    square = box_corners(0.0, 50.0, 0.0, 2.0, 2.0)  # corners at x = +-1, y = 49, 51
    boxes = np.concatenate([boxes, square[None]])
    edges = np.concatenate([edges, [[[1.5, 40.0], [1.5, 60.0]]]])
    reach = np.append(reach, 0.5)
    near, unsure = np.zeros(len(boxes), bool), np.zeros(len(boxes), bool)
    lo, hi = np.empty((len(boxes), 2)), np.empty((len(boxes), 2))
    layout_kernels.box_bounds(boxes, lo, hi)
    assert np.array_equal(lo, boxes.min(1)) and np.array_equal(hi, boxes.max(1))
    layout_kernels.boxes_near_edges(boxes, lo, hi, np.argsort(lo[:, 0], kind="stable"), edges,
                                   reach, 1e-9, near, unsure)
    dist = np.stack([twins.box_segment_distance_numpy(boxes, e) for e in edges], 1)
    assert near.tolist() == (dist < reach - 1e-9).any(1).tolist()
    assert unsure[-1] and not near[-1]
    assert (near | unsure).tolist() == (dist <= reach + 1e-9).any(1).tolist()
    assert 0 < near.sum() < len(boxes)


def _star(rng, k: int) -> np.ndarray:
    """A closed non-convex ring of k points round the origin."""
    angle = np.sort(rng.uniform(0, 2 * np.pi, k))
    r = rng.uniform(3.0, 10.0, k)
    ring = np.column_stack([r * np.cos(angle), r * np.sin(angle)])
    return np.vstack([ring, ring[:1]])


def test_points_in_block_matches_the_twin_and_shapely():
    rng = np.random.default_rng(10)
    verdicts = set()
    for case in range(120):
        ring = _star(rng, int(rng.integers(3, 30)))
        radius = (0.0, 0.5, 2.0)[case % 3]
        points = rng.uniform(-4, 4, (int(rng.integers(1, 8)), 2))
        if case % 10 == 0:
            # A point right at its threshold (1e-6 inside, or radius - 1e-6 outside, a square's
            # side): too close to tell.
            ring = 5.0 * np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0],
                                   [-1.0, -1.0]])
            points[0] = [5.0 + radius - 1e-6, 0.3]
        kernel = layout_kernels.points_in_block(points, ring, radius, 1e-9)
        assert kernel == twins.points_in_block_numpy(points, ring, radius, 1e-9)
        verdicts.add(kernel)
        if kernel >= 0:
            assert kernel == _corners_inside(points[None], ring[:-1], radius)
    assert verdicts == {-1, 0, 1}


def test_close_calls_are_settled_by_shapely():
    """A box exactly at a block's reach, and corners exactly at a block's inner margin: the
    kernels cannot tell, and the checks decide what shapely decides."""
    square = np.array([[1.5, -5.0], [10.0, -5.0], [10.0, 5.0], [1.5, 5.0]])
    box = box_corners(0.0, 0.0, 0.0, 2.0, 2.0)  # right side at x = 1: 0.5 m from the square
    for radius in (0.5 - 1e-6, 0.5 - 2e-6, 0.5):
        block = shapely.Polygon(square)
        shapely.prepare(block)
        expect = shapely.dwithin(shapely.Polygon(box), block, radius + 1e-6)
        assert lay._touching_a_block([(3, box[None])], [(block, radius)]) == (
            {3} if expect else set())
    corners = np.array([[1.5 + 1e-6, 0.0], [5.0, 0.0]])  # 1e-6 inside the square's side
    block = shapely.Polygon(square)
    shapely.prepare(block)
    assert layout_kernels.points_in_block(corners, shapely.get_coordinates(block.exterior), 0.0,
                                          lay.NEAR_TOLERANCE_M) == -1
    assert lay._inside_block(corners, block, 0.0) == _corners_inside(corners[None], square, 0.0)


def test_points_along_match_the_twin_and_shapely_bit_for_bit():
    """Roundabout sidewalks are sampled by the kernel: the very points shapely interpolates,
    on offset curves of one piece or several (and at a part's end exactly)."""
    rng = np.random.default_rng(11)
    lines = [shapely.MultiLineString([[(0.0, 0.0), (1.0, 0.0)], [(5.0, 5.0), (5.0, 6.0)]])]
    for case in range(60):
        m = int(rng.integers(2, 120))
        if case % 2:
            t = np.sort(rng.uniform(0, 2 * np.pi, m))
            line = rng.uniform(5, 40) * np.column_stack([np.cos(t), np.sin(t)])
        else:
            line = np.cumsum(rng.uniform(-3, 3, (m, 2)), 0)
        lines.append(shapely.offset_curve(shapely.LineString(line), -rng.uniform(0.5, 3),
                                          quad_segs=16))
    kinds = set()
    for walk in lines:
        kinds.add(shapely.get_type_id(walk))
        dist = np.linspace(0.0, walk.length, max(2, int(np.ceil(walk.length / 0.25)) + 1))
        dist = np.concatenate([[-1.0], dist, [walk.length + 5.0]])
        out = rb._points_along(walk, dist)
        exact = shapely.get_coordinates(shapely.line_interpolate_point(walk, np.maximum(dist,
                                                                                         0.0)))
        assert np.array_equal(out, exact)
        parts = shapely.get_parts(walk)
        offsets = np.concatenate([[0], np.cumsum(shapely.get_num_coordinates(parts))])
        assert np.array_equal(out, twins.points_along_numpy(shapely.get_coordinates(parts),
                                                            offsets, dist))
    assert kinds == {shapely.GeometryType.LINESTRING, shapely.GeometryType.MULTILINESTRING}


def test_unwrap_is_numpys_bit_for_bit():
    rng = np.random.default_rng(12)
    cases = [np.array([-0.0, -0.0, 0.5]), np.array([3.0, -3.0, 3.1]), np.array([1.0]),
             np.zeros(0), np.array([0.0, np.pi, 0.0]), np.array([0.0, np.nan, 1.0])]
    cases += [np.cumsum(rng.uniform(-1, 1, 50) * scale) for scale in (0.1, 1.0, 4.0)]
    for angles in cases:
        ours, theirs = g.unwrap(angles), np.unwrap(angles)
        assert ours.dtype == theirs.dtype
        assert ours.tobytes() == theirs.tobytes()
        assert np.shares_memory(ours, angles) is False


def test_sidewalks_behind_one_curb_are_built_once_and_kept_read_only():
    """A roundabout tried at several entry angles has the same curbs at each: their sidewalks
    come from the cache, unchangeable, and are those a fresh build gives."""
    curb = np.column_stack([np.linspace(0.0, 30.0, 61), np.sin(np.linspace(0.0, 3.0, 61))])
    rb._sidewalk_samples.cache_clear()
    first = rb._sidewalk_samples(curb.tobytes(), curb.shape)
    again = rb._sidewalk_samples(curb.copy().tobytes(), curb.shape)
    assert again is first and rb._sidewalk_samples.cache_info().hits == 1
    assert not any(samples.flags.writeable for samples in first)
    rb._sidewalk_samples.cache_clear()
    fresh = rb._sidewalk_samples(curb.tobytes(), curb.shape)
    assert all(np.array_equal(a, b) for a, b in zip(first, fresh, strict=True))
