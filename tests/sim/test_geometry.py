"""Geometry kernels against their numpy twins and against shapely on random cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from numba import njit

from sim import geometry as g
from tests import sim_twins as tw


def _random_boxes(rng, n, spread=4.0):
    boxes = np.empty((n, 5))
    boxes[:, 0:2] = rng.uniform(-spread, spread, (n, 2))
    boxes[:, 2] = rng.uniform(-np.pi, np.pi, n)
    boxes[:, 3] = rng.uniform(0.3, 8.0, n)
    boxes[:, 4] = rng.uniform(0.3, 3.0, n)
    return boxes


def _polygon(box):
    return shapely.Polygon(tw.corners_np(*box))


@njit
def _corner_points_in_kernel(x, y, heading, length, width):
    return g.box_corner_points(x, y, math.cos(heading), math.sin(heading), length, width)


def test_box_corners_match_twin():
    out = g.box_corners(1.0, -2.0, 0.7, 4.5, 1.8)
    np.testing.assert_allclose(out, tw.corners_np(1.0, -2.0, 0.7, 4.5, 1.8), atol=1e-12)
    # A heading-aligned box: front-left corner at (+l/2, +w/2).
    np.testing.assert_allclose(g.box_corners(0.0, 0.0, 0.0, 4.0, 2.0)[0], [2.0, 1.0])
    # Broadcast over boxes, and the kernels' corner tuple is the same formula.
    many = g.box_corners(np.array([1.0, 0.0]), np.array([-2.0, 0.0]), np.array([0.7, 0.0]),
                         np.array([4.5, 4.0]), 1.8)
    np.testing.assert_allclose(many[0], out, atol=0)
    corners_jit = _corner_points_in_kernel(1.0, -2.0, 0.7, 4.5, 1.8)
    np.testing.assert_allclose(np.reshape(corners_jit, (4, 2)), out, atol=1e-12)


def test_box_overlap_agrees_with_shapely_and_twin():
    rng = np.random.default_rng(0)
    a, b = _random_boxes(rng, 3000), _random_boxes(rng, 3000)
    out = np.zeros(3000, np.bool_)
    g.boxes_overlap_many(a, b, out)
    checked = 0
    for k in range(3000):
        pa, pb = _polygon(a[k]), _polygon(b[k])
        # Skip near-tangent cases, where floating-point rounding decides either way.
        if pa.distance(pb) < 1e-9 and pa.intersection(pb).area < 1e-9:
            continue
        assert out[k] == pa.intersects(pb), k
        assert out[k] == tw.boxes_overlap_np(a[k], b[k]), k
        checked += 1
    assert checked > 2900
    assert 0.2 < out.mean() < 0.8  # both outcomes well represented


def test_box_overlap_hand_cases():
    assert g.boxes_overlap(0, 0, 0, 4, 2, 3.9, 0, 0, 4, 2)  # bumpers overlap by 0.1 m
    assert not g.boxes_overlap(0, 0, 0, 4, 2, 4.1, 0, 0, 4, 2)
    # A 2 x 2 box turned 45 deg reaches 1.414 m from its centre: tip at 1.49 m, then 2.09 m.
    assert g.boxes_overlap(0, 0, 0, 4, 2, 2.9, 0, np.pi / 4, 2, 2)
    assert not g.boxes_overlap(0, 0, 0, 4, 2, 3.5, 0, np.pi / 4, 2, 2)


def _random_segments(rng, n, spread=5.0):
    return rng.uniform(-spread, spread, (n, 4))


def test_segments_intersect_agrees_with_shapely_and_twin():
    rng = np.random.default_rng(1)
    p, q = _random_segments(rng, 5000), _random_segments(rng, 5000)
    # Some exactly collinear and touching cases, on an integer lattice so the arithmetic is exact.
    lattice = rng.integers(-3, 4, (400, 4)).astype(np.float64)
    p = np.concatenate([p, lattice, lattice])
    q = np.concatenate([q, rng.integers(-3, 4, (400, 4)).astype(np.float64), lattice[::-1]])
    out = np.zeros(len(p), np.bool_)
    g.segments_intersect_many(p, q, out)
    for k in range(len(p)):
        expected = shapely.LineString(p[k].reshape(2, 2)).intersects(
            shapely.LineString(q[k].reshape(2, 2)))
        if p[k, :2].tolist() == p[k, 2:].tolist() or q[k, :2].tolist() == q[k, 2:].tolist():
            continue  # shapely refuses degenerate (point) linestrings as lines
        assert out[k] == expected, (k, p[k], q[k])
        assert out[k] == tw.segments_intersect_np(p[k], q[k]), k
    assert 0.1 < out.mean() < 0.9


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-10, 10), min_size=5, max_size=5),
       st.lists(st.floats(-10, 10), min_size=4, max_size=4))
def test_box_edge_crossing_matches_twin_and_shapely(box, seg):
    box[3], box[4] = abs(box[3]) + 0.5, abs(box[4]) + 0.5
    got = g.box_edge_crosses_segment(*box, *seg)
    assert got == tw.box_edge_crosses_segment_np(box, seg)
    ring = shapely.LinearRing(tw.corners_np(*box))
    line = shapely.LineString(np.reshape(seg, (2, 2)))
    if line.length > 1e-6 and line.distance(ring) > 1e-9:
        assert got == ring.intersects(line)
    elif line.length > 1e-6 and ring.intersects(line) and line.distance(ring) == 0:
        # Clear crossings must agree; tangent contacts are left to rounding.
        if ring.intersection(line).length == 0 and line.crosses(shapely.Polygon(ring)):
            assert got


def test_segment_inside_box_is_not_an_edge_crossing():
    assert not g.box_edge_crosses_segment(0, 0, 0, 4, 2, -1, 0, 1, 0)
    assert g.box_edge_crosses_segment(0, 0, 0, 4, 2, -1, 0, 3, 0)


@pytest.mark.parametrize("by_midpoint", [False, True])
def test_grid_matches_twin(by_midpoint):
    rng = np.random.default_rng(2)
    seg = rng.uniform(0, 40, (300, 4))
    seg[:, 2:] = seg[:, :2] + rng.normal(0, 4, (300, 2))
    nx, ny = 9, 7
    start, items = g.build_grid(seg, 0.0, 0.0, 5.0, nx, ny, by_midpoint)
    twin = tw.grid_np(seg, 0.0, 0.0, 5.0, nx, ny, by_midpoint)
    for c in range(nx * ny):
        assert items[start[c]:start[c + 1]].tolist() == twin[c]
    if by_midpoint:
        assert len(items) == 300


def test_decimate_matches_twin_and_keeps_shape():
    rng = np.random.default_rng(3)
    for trial in range(30):
        n = int(rng.integers(2, 80))
        s = np.cumsum(rng.uniform(0.2, 0.8, n))
        px = s + rng.normal(0, 0.05, n)
        py = np.sin(s / rng.uniform(3, 30)) * rng.uniform(0, 10)
        keep = np.zeros(n, np.bool_)
        g.decimate_polyline(px, py, 0.1, 10.0, keep)
        np.testing.assert_array_equal(keep, tw.decimate_np(px, py, 0.1, 10.0), err_msg=str(trial))
        kept = shapely.LineString(np.stack([px[keep], py[keep]], 1)) if keep.sum() > 1 else None
        if kept is not None:
            # Every original point stays within tolerance of the simplified line.
            assert max(kept.distance(shapely.Point(a, b)) for a, b in zip(px, py, strict=True)) \
                <= 0.1 + 1e-9
    straight = np.linspace(0, 30, 61)
    keep = np.zeros(61, np.bool_)
    g.decimate_polyline(straight, np.zeros(61), 0.1, 10.0, keep)
    assert keep.sum() == 4  # 30 m of straight line in 10 m chords
