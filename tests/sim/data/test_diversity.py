"""Layout signatures from the road graph alone, and the diversity summary of a store."""

from __future__ import annotations

import numpy as np
import pytest

from sim.data import diversity as dv
from sim.data.scenario import RoadType
from sim.data.store import ScenarioStore, write_store
from tests.scenario_factory import random_scenario


def _graph(polylines: list[tuple[np.ndarray, int]]):
    pts = np.concatenate([np.column_stack([p, np.zeros(len(p))]) for p, _ in polylines])
    offsets = np.concatenate([[0], np.cumsum([len(p) for p, _ in polylines])])
    return pts.astype(np.float32), offsets.astype(np.int32), np.array(
        [t for _, t in polylines], np.int8)


def _line(x0, y0, x1, y1, n: int = 50) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)[:, None]
    return np.array([x0, y0]) + t * np.array([x1 - x0, y1 - y0])


def straight_road() -> list[tuple[np.ndarray, int]]:
    """Two lanes one each way and two curbs, 200 m along x."""
    return [(_line(-100, -1.75, 100, -1.75), RoadType.LANE),
            (_line(100, 1.75, -100, 1.75), RoadType.LANE),
            (_line(-100, -3.5, 100, -3.5), RoadType.ROAD_EDGE),
            (_line(-100, 3.5, 100, 3.5), RoadType.ROAD_EDGE)]


def roundabout() -> list[tuple[np.ndarray, int]]:
    """A ring of radius 15 m in four quarter arcs; four arms each with a lane in (ending where
    two arcs meet) and a lane out (starting there)."""
    out = []
    for k in range(4):
        a = np.linspace(k * np.pi / 2, (k + 1) * np.pi / 2, 40)
        out.append((15.0 * np.column_stack([np.cos(a), np.sin(a)]), RoadType.LANE))
        d = np.array([np.cos(k * np.pi / 2), np.sin(k * np.pi / 2)])
        node = 15.0 * d
        out.append((_line(*(node + 80.0 * d), *node), RoadType.LANE))
        out.append((_line(*node, *(node + 80.0 * d)), RoadType.LANE))
        a = np.linspace(k * np.pi / 2 + 0.3, (k + 1) * np.pi / 2 - 0.3, 30)
        out.append((21.0 * np.column_stack([np.cos(a), np.sin(a)]), RoadType.ROAD_EDGE))
    return out


def _moved(polylines, theta: float, shift, mirror: bool):
    c, s = np.cos(theta), np.sin(theta)
    out = []
    for p, t in polylines:
        q = p * np.array([1.0, -1.0]) if mirror else p
        out.append((q @ np.array([[c, s], [-s, c]]) + np.asarray(shift), t))
    return out


def test_one_layout_moved_rotated_or_mirrored_keeps_its_signature():
    for layout in (straight_road(), roundabout()):
        base = dv.signature(*_graph(layout))
        for theta, shift, mirror in ((0.0, (3000.0, -700.0), False),
                                     (np.pi / 2, (5.0, 5.0), False), (np.pi, (0.0, 0.0), True)):
            assert dv.signature(*_graph(_moved(layout, theta, shift, mirror))) == base


def test_a_straight_road_and_a_roundabout_differ_where_they_should():
    road = dict(zip(dv.FIELDS, dv.signature(*_graph(straight_road())), strict=True))
    ring = dict(zip(dv.FIELDS, dv.signature(*_graph(roundabout())), strict=True))
    assert road["junctions"] == 0 and ring["junctions"] == 1
    assert road["curvature_sharp"] == 0 and ring["curvature_sharp"] > 0
    assert road["orientation_2"] == 4 and ring["orientation_2"] < 2
    assert road["lanes"] < ring["lanes"]
    assert dv.distance(road.values(), ring.values()) > 0


def test_a_scene_without_lanes_has_a_signature():
    empty = dv.signature(np.zeros((0, 3), np.float32), np.zeros(1, np.int32), np.zeros(0, np.int8))
    assert empty == (0,) * len(dv.FIELDS)
    edges_only = dv.signature(*_graph(straight_road()[2:]))
    assert edges_only[dv.FIELDS.index("edges")] > 0 and edges_only[0] == 0


def test_junctions_are_counted_apart_when_far_apart():
    """Two plus-shaped crossings of one lane in and three out each: one junction each, two
    when 300 m apart, one when their branch points are within the link distance."""
    def crossing(x: float):
        c = np.array([x, 0.0])
        lanes = [(_line(*(c - [60, 0]), *c), RoadType.LANE)]
        lanes += [(_line(*c, *(c + 60 * np.array(d))), RoadType.LANE)
                  for d in ((1, 0), (0, 1), (0, -1))]
        return lanes

    sig = dict(zip(dv.FIELDS, dv.signature(*_graph(crossing(0.0) + crossing(300.0))),
                   strict=True))
    assert sig["junctions"] == 2
    near = dict(zip(dv.FIELDS, dv.signature(*_graph(crossing(0.0) + crossing(30.0))),
                    strict=True))
    assert near["junctions"] == 1


def test_nearest_train_distances_worked_by_hand():
    train = np.array([[0, 0], [3, 1], [3, 1]])
    test = np.array([[0, 0], [2, 2], [5, 1]])
    # [0, 0] is a training signature; [2, 2] is 1 + 1 from [3, 1]; [5, 1] is 2 from [3, 1].
    assert dv.nearest_distances(test, train).tolist() == [0, 2, 2]
    out = dv.summary({"train": train, "val": np.zeros((0, 2), np.int64), "test": test})
    assert out["signatures"] == 6 and out["distinct"] == 4
    assert out["distinct_by_split"] == {"train": 2, "val": 0, "test": 3}
    near = out["test_nearest_train"]
    assert near["mean"] == pytest.approx(4 / 3) and near["median"] == 2.0
    assert near["zero_share"] == pytest.approx(1 / 3) and near["max"] == 2
    assert dv.summary({"train": train, "test": test[:0]})["test_nearest_train"] is None


def test_store_signatures_read_the_road_graph_of_each_scene(tmp_path):
    rng = np.random.default_rng(2)
    scenes = []
    for i, layout in enumerate([straight_road(), roundabout()] * 6):
        pts, offsets, types = _graph(layout)
        s = random_scenario(rng, f"s-{i:03d}", roads=0)
        s.road_points, s.road_offsets, s.road_type = pts, offsets, types
        s.road_subtype = np.zeros(len(types), np.int8)
        s.road_id = np.arange(len(types), dtype=np.int64)
        scenes.append(s.validate())
    write_store(scenes, tmp_path / "st")
    store = ScenarioStore(tmp_path / "st")
    by_split = dv.store_signatures(store)
    expected = {s.scenario_id: dv.signature(s.road_points, s.road_offsets, s.road_type)
                for s in scenes}
    for split, sigs in by_split.items():
        assert [tuple(r) for r in sigs] == [expected[i] for i in store.ids(split)]
    assert dv.store_diversity(store)["distinct"] == 2
