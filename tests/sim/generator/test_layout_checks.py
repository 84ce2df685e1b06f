"""The layout checks' fast paths (a tree of boxes against cut curb edges, prepared blocks,
overlap tests of whole sweeps at once) decide exactly what the plain shapely computation
decides, box by box, including on layouts where some paths do touch a curb."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from sim.generator import layout as lay
from sim.generator.corridor import CorridorSpec, corridor_layout
from sim.generator.junction import JunctionSpec, junction_layout
from sim.generator.layout import path_samples
from sim.generator.roundabout import RoundaboutSpec, roundabout_layout
from sim.geometry import box_corners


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
