"""The procedural generator: plausibility (independent shapely/numpy oracle), determinism, prefix
stability, families, traffic side, agent counts, the SDC, settings errors, the store."""

from __future__ import annotations

import copy
import itertools
import json

import numpy as np
import pytest
import shapely

from sim.data.scenario import AgentType, RoadLineSubtype, RoadType
from sim.data.store import ScenarioStore
from sim.errors import SpicedError
from sim.generator import (
    DEFAULT_FAMILIES,
    FAMILIES,
    GENERATOR_VERSION,
    GeneratorError,
    driving,
    generate_scenarios,
    generate_scene,
    generate_store,
    scene,
)
from sim.generator.junction import JunctionSpec, junction_layout
from sim.generator.plausibility import red_light_runners
from sim.generator.straight import StraightSpec, straight_layout
from tests import generator_oracle as oracle
from tests.cli_helpers import ROOT, assert_clean_error, spiced

ORACLE_SCENES = 240
JUNCTIONS = ("four_way", "t_junction", "skewed")


@pytest.fixture(scope="module")
def scenes():
    return [generate_scene(i, seed=3) for i in range(ORACLE_SCENES)]


def test_every_scene_passes_the_independent_oracle(scenes):
    found = {}
    for g in scenes:
        problems = oracle.violations(g.scenario, g.lane_speed_limit_mps)
        if problems:
            found[g.scenario.scenario_id] = problems[:3]
    assert not found, found
    assert {g.family for g in scenes} == set(DEFAULT_FAMILIES[GENERATOR_VERSION])


@pytest.mark.slow
@pytest.mark.parametrize("side", ["right", "left"])
def test_many_scenes_pass_the_oracle(side):
    for i in range(1500):
        g = generate_scene(i, seed=11, traffic_side=side)
        problems = oracle.violations(g.scenario, g.lane_speed_limit_mps)
        assert not problems, (g.scenario.scenario_id, problems[:3])


def test_left_hand_scenes_pass_the_oracle():
    for i in range(30):
        g = generate_scene(i, seed=5, traffic_side="left")
        assert not oracle.violations(g.scenario, g.lane_speed_limit_mps)


def test_scenes_validate_and_have_the_womd_shape(scenes):
    for g in scenes:
        s = g.scenario.validate()
        assert s.num_steps == 91 and s.current_time_index == 10 and s.dt_s == pytest.approx(0.1)
        assert s.source == "generated"
        assert s.scenario_id.startswith(f"gen-{g.family}-s3-")
        np.testing.assert_array_equal(s.goal[s.valid.any(1)], _last_valid(s)[s.valid.any(1)])
        for road_type in (RoadType.LANE, RoadType.ROAD_LINE, RoadType.ROAD_EDGE):
            assert s.count_roads(road_type) > 0
    assert len({g.scenario.scenario_id for g in scenes}) == len(scenes)


def _last_valid(s):
    last = s.num_steps - 1 - np.argmax(s.valid[:, ::-1], axis=1)
    rows = np.arange(s.num_agents)
    return np.stack([s.x[rows, last], s.y[rows, last]], 1)


def test_sdc_is_a_vehicle_valid_throughout_and_predicted(scenes):
    for g in scenes:
        s = g.scenario
        assert s.agent_type[s.sdc_index] == AgentType.VEHICLE
        assert s.valid[s.sdc_index].all()
        assert s.sdc_index in s.tracks_to_predict
        assert len(set(s.tracks_to_predict.tolist())) == len(s.tracks_to_predict)
        assert s.valid[s.tracks_to_predict, s.current_time_index].all()
    assert np.mean([len(g.scenario.tracks_to_predict) >= 3 for g in scenes]) > 0.8


def test_typical_scenes_have_10_to_40_agents_of_all_types(scenes):
    counts = np.array([g.scenario.num_agents for g in scenes])
    assert counts.max() <= 40
    assert np.mean((counts >= 10) & (counts <= 40)) >= 0.9, np.bincount(counts)
    types = np.concatenate([g.scenario.agent_type for g in scenes])
    for t in AgentType:
        assert (types == t).sum() > 0, t
    assert np.mean(types == AgentType.VEHICLE) > 0.6


def test_vehicle_sizes_are_typical(scenes):
    for g in scenes:
        s = g.scenario
        car = s.agent_type == AgentType.VEHICLE
        assert ((s.length[car] >= 4.0) & (s.length[car] <= 5.2)).all()
        assert ((s.width[car] >= 1.7) & (s.width[car] <= 2.1)).all()


def test_traffic_moves_and_stops(scenes):
    """Not a frozen picture: most vehicles move, and at junctions some stand still (stop signs,
    yielding) at some time."""
    moving, stopped = [], []
    for g in scenes:
        s = g.scenario
        car = np.flatnonzero((s.agent_type == AgentType.VEHICLE) & s.valid.all(1))
        speed = np.hypot(s.vx[car], s.vy[car])
        moving.append(speed.max(1) > 3.0)
        if g.family in JUNCTIONS:
            stopped.append(speed.min(1) < 0.3)
    assert np.mean(np.concatenate(moving)) > 0.7
    assert np.mean(np.concatenate(stopped)) > 0.1


def test_road_graph_uses_womd_subtypes(scenes):
    for g in scenes[:20]:
        s = g.scenario
        lines = s.road_subtype[s.road_type == RoadType.ROAD_LINE]
        assert RoadLineSubtype.SOLID_DOUBLE_YELLOW in lines
        assert (s.road_subtype[s.road_type == RoadType.ROAD_EDGE] == 1).all()  # BOUNDARY
        assert (s.road_subtype[s.road_type == RoadType.LANE] == 2).all()  # SURFACE_STREET
        if g.family in JUNCTIONS:
            assert s.count_roads(RoadType.CROSSWALK) >= 3
            assert s.count_roads(RoadType.STOP_SIGN) >= 1 or s.tl_lane_id.size > 0


def test_road_edges_enclose_the_drivable_surface(scenes):
    """Road edges (curbs, curb returns, the closed road ends) form a closed boundary: they
    polygonise into one area holding every vehicle and cyclist, and no pedestrian."""
    for g in scenes[:60]:
        if g.family == "roundabout":
            continue  # its island is a second area (test_families checks it as a hole)
        s = g.scenario
        edges = [shapely.LineString(p[:, :2].astype(float))
                 for p in s.roads_of_type(RoadType.ROAD_EDGE)]
        areas = list(shapely.polygonize(edges).geoms)
        assert len(areas) == 1, (s.scenario_id, len(areas))
        on_road = s.agent_type != AgentType.PEDESTRIAN
        for who, expected in ((on_road, True), (~on_road, False)):
            a, t = np.nonzero(s.valid & who[:, None])
            inside = shapely.contains_xy(areas[0], s.x[a, t].astype(float),
                                         s.y[a, t].astype(float))
            assert (inside == expected).all(), s.scenario_id


def test_deterministic_per_seed_bit_exact():
    a = list(generate_scenarios(6, seed=7))
    b = list(generate_scenarios(6, seed=7))
    assert all(x.equals(y) for x, y in zip(a, b, strict=True))
    c = list(generate_scenarios(6, seed=8))
    assert not any(x.equals(y) for x, y in zip(a, c, strict=True))


def test_scene_i_does_not_depend_on_n():
    few = list(generate_scenarios(5, seed=2))
    many = list(generate_scenarios(20, seed=2))
    assert len(many) == 20
    assert all(x.equals(y) for x, y in zip(few, many[:5], strict=False))


@pytest.mark.parametrize("family", FAMILIES)
def test_each_family_alone(family):
    for s in generate_scenarios(4, seed=1, families=[family]):
        s.validate()
        assert s.scenario_id.startswith(f"gen-{family}-")


def _side_of_centre_line(s) -> np.ndarray:
    """For vehicles at the current step: +1 left of the centre line (seen along their heading),
    -1 right, 0 where not beside the centre line."""
    t = s.current_time_index
    centre = [r for r in np.flatnonzero(s.road_type == RoadType.ROAD_LINE)
              if s.road_subtype[r] == RoadLineSubtype.SOLID_DOUBLE_YELLOW]
    line = shapely.MultiLineString([s.polyline(r)[:, :2].astype(float) for r in centre])
    sides = []
    for a in np.flatnonzero((s.agent_type == AgentType.VEHICLE) & s.valid[:, t]):
        p = shapely.Point(float(s.x[a, t]), float(s.y[a, t]))
        q = line.interpolate(line.project(p))
        h = np.array([np.cos(s.heading[a, t]), np.sin(s.heading[a, t])])
        off = np.array([p.x - q.x, p.y - q.y])
        if np.linalg.norm(off) > 12.0:
            sides.append(0)
            continue
        sides.append(int(np.sign(h[0] * off[1] - h[1] * off[0])))
    return np.array(sides)


@pytest.mark.parametrize("family", ["straight", "t_junction"])
def test_traffic_side_left_drives_on_the_left(family):
    right = np.concatenate([_side_of_centre_line(s) for s in
                            generate_scenarios(8, seed=4, families=[family])])
    left = np.concatenate([_side_of_centre_line(s) for s in
                           generate_scenarios(8, seed=4, families=[family], traffic_side="left")])
    right, left = right[right != 0], left[left != 0]
    assert right.size > 20 and left.size > 20
    # Beside the centre line nearly every vehicle keeps to its side (turning ones may not).
    assert np.mean(right == -1) > 0.9
    assert np.mean(left == 1) > 0.9


def test_left_hand_ids_differ():
    s = next(generate_scenarios(1, seed=0, traffic_side="left"))
    assert "-left-" in s.scenario_id


@pytest.mark.parametrize("kwargs, fragment", [
    ({"families": ["hovercraft_lane"]}, "straight, four_way, t_junction"),
    ({"families": ["curved"], "version": 1}, "version >= 2"),
    ({"version": 7}, "version 7"),
    ({"geometry_spread": 1.5}, "geometry spread must be in"),
    ({"geometry_spread": 0.5, "version": 2}, "geometry spread needs generator version >= 3"),
    ({"traffic_side": "middle"}, "right, left"),
    ({"seed": -1}, "seed"),
])
def test_bad_settings_raise_a_domain_error(kwargs, fragment):
    with pytest.raises(GeneratorError, match=fragment) as info:
        list(generate_scenarios(2, **kwargs))
    assert isinstance(info.value, SpicedError)


def test_store_round_trip_and_metadata(tmp_path):
    out = tmp_path / "gen"
    manifest = generate_store(out, n=6, seed=9, families=["four_way", "straight"])
    assert manifest["counts"]["scenarios"] == 6
    meta = manifest["metadata"]["generator"]
    assert meta["seed"] == 9 and meta["n"] == 6 and meta["traffic_side"] == "right"
    assert meta["families"] == ["four_way", "straight"]
    store = ScenarioStore(out)
    expected = {s.scenario_id: s for s in generate_scenarios(6, 9, ["four_way", "straight"])}
    for s in store.read(store.ids()):
        assert s.equals(expected[s.scenario_id])


def test_cli_generate_and_bad_family(tmp_path):
    proc = spiced("data", "generate", tmp_path / "ok", "--n", "3", "--seed", "1",
                  "--family", "t_junction", "--traffic-side", "left")
    assert proc.returncode == 0, proc.stderr
    assert len(ScenarioStore(tmp_path / "ok").ids()) == 3
    bad = spiced("data", "generate", tmp_path / "bad", "--n", "3", "--family",
                 "hovercraft_lane")
    assert_clean_error(bad, "hovercraft_lane", "four_way")
    assert not (tmp_path / "bad").exists()


def test_cli_generate_geometry_spread(tmp_path):
    proc = spiced("data", "generate", tmp_path / "narrow", "--n", "2", "--geometry-spread", "0",
                  "--family", "four_way", "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["geometry_spread"] == 0.0
    manifest = ScenarioStore(tmp_path / "narrow").manifest["metadata"]["generator"]
    assert manifest["geometry_spread"] == 0.0 and manifest["version"] == 3
    bad = spiced("data", "generate", tmp_path / "bad", "--n", "2", "--geometry-spread", "1.5")
    assert_clean_error(bad, "--geometry-spread")
    assert not (tmp_path / "bad").exists()


# ----------------------------------------------------------------------------- layouts


def _all_layouts():
    for w, rc, n_main, n_side, control in itertools.product(
            (3.5, 3.7), (6.0, 9.0), (1, 2), (1, 2), ("two_way", "all_way", "signal")):
        if n_side > n_main:
            continue
        lanes = (n_main, n_side, n_main, n_side)
        yield junction_layout(JunctionSpec(
            "four_way", (0.0, 90.0, 180.0, 270.0), lanes, lanes, (True, False, True, False),
            control == "all_way", w, rc, signal=control == "signal"))
    for w, rc, n_main in itertools.product((3.5, 3.7), (6.0, 9.0), (1, 2)):
        yield junction_layout(JunctionSpec("t_junction", (0.0, 180.0, 270.0), (n_main, n_main, 1),
                                           (n_main, n_main, 1), (True, True, False), False, w, rc))
    for w, lanes, drop in itertools.product((3.5, 3.7), (2, 3), (False, True)):
        yield straight_layout(StraightSpec("straight", lanes, w, drop))


def test_every_layout_keeps_all_paths_clear_of_curbs():
    """The sweep of the largest vehicle (pedestrian) box along every path stays off (inside)
    the curbs, and no junction connector reaches a vehicle waiting at a stop line."""
    for layout in _all_layouts():
        assert layout.rejected_paths == [], layout.key
        assert layout.setback_violations == 0, layout.key


# ----------------------------------------------------------------------------- the oracle


@pytest.fixture(scope="module")
def one():
    return generate_scene(0, seed=12, families=["four_way"])


def _copy(s):
    c = copy.copy(s)
    for name in ("x", "y", "vx", "vy", "heading"):
        setattr(c, name, getattr(s, name).copy())
    return c


def test_oracle_sees_planted_overlap(one):
    s = _copy(one.scenario)
    a, b = np.flatnonzero(s.valid.all(1))[:2]
    s.x[b], s.y[b], s.heading[b] = s.x[a] + 0.5, s.y[a], s.heading[a]
    assert oracle.overlaps(s)


def test_oracle_sees_planted_curb_crossing(one):
    s = _copy(one.scenario)
    edge = s.roads_of_type(RoadType.ROAD_EDGE)[0]
    a = s.sdc_index
    s.x[a, 40], s.y[a, 40] = edge[len(edge) // 2, 0], edge[len(edge) // 2, 1]
    assert oracle.curb_crossings(s)


def test_oracle_sees_planted_hard_braking(one):
    s = _copy(one.scenario)
    a = s.sdc_index
    h = float(s.heading[a, 50])
    s.x[a, 50] += 0.05 * np.cos(h)
    s.y[a, 50] += 0.05 * np.sin(h)
    assert oracle.hard_accelerations(s)


def test_signalised_junctions_carry_womd_light_states():
    lit = [g.scenario for g in (generate_scene(i, seed=22, families=["four_way"])
                                for i in range(12)) if g.scenario.tl_lane_id.size]
    assert len(lit) >= 3
    for s in lit:
        assert set(np.unique(s.tl_state)) <= {4, 5, 6}  # STOP, CAUTION, GO
        assert (s.tl_state == 4).any() and (s.tl_state == 6).any()
        lanes = set(s.road_id[s.road_type == RoadType.LANE].tolist())
        assert set(s.tl_lane_id.tolist()) <= lanes
        assert s.count_roads(RoadType.STOP_SIGN) == 0
        # Independent check: vehicles do cross stop lines, but never on red.
        assert not oracle.red_light_crossings(s)
    everything_red = copy.copy(lit[0])
    everything_red.tl_state = np.full_like(lit[0].tl_state, 4)
    assert oracle.red_light_crossings(everything_red)


def test_oracle_sees_planted_speeding(one):
    s = _copy(one.scenario)
    a = s.sdc_index
    assert not oracle.speeding(s, one.lane_speed_limit_mps)
    limit = max(one.lane_speed_limit_mps.values())
    speed, _ = oracle.speeds(s)
    # Stretch one step along the heading so that it is 20 % above the fastest lane's limit.
    extra = (1.2 * limit - speed[a, 30]) * s.dt_s
    h = float(s.heading[a, 30])
    s.x[a, 31:] += extra * np.cos(h)
    s.y[a, 31:] += extra * np.sin(h)
    found = oracle.speeding(s, one.lane_speed_limit_mps)
    assert any("over step 30" in f for f in found), found


# ----------------------------------------------------------------------------- numba twin


@pytest.mark.parametrize("family", FAMILIES)
def test_traffic_kernel_matches_numpy_twin(family):
    """The numba step loop and its plain numpy twin give the same histories."""
    switched, controls = 0, set()
    for index in range(6):
        # Seed 22 covers every junction control (two-way stop, all-way stop, lights).
        rng = np.random.default_rng([22, index, 0])
        layout, limits = scene.choose_layout(family, rng)
        pop = scene._Population(rng)
        scene.populate(family, layout, limits, pop)
        drivers, _ = pop.drivers()
        signal = scene.signal_plan(layout, rng, 111)
        s_fast, p_fast = driving.simulate(layout, drivers, limits, 111, signal)
        s_slow, p_slow = oracle.simulate_numpy(layout, drivers, limits, 111, signal)
        if family in JUNCTIONS:
            controls.add("signal" if layout.signalised else
                         "all" if layout.stop_controlled[layout.path_arm >= 0].all()
                         else "two_way")
        np.testing.assert_array_equal(p_fast, p_slow)
        np.testing.assert_allclose(s_fast, s_slow, rtol=0, atol=1e-9)
        switched += int((p_fast[:, -1] != p_fast[:, 0]).sum())
    if family in ("straight", "curved", "on_ramp"):
        assert switched > 0  # lane changes happened, so their branch was compared too
    if family == "four_way":
        assert controls == {"signal", "all", "two_way"}


def _digest(scenarios) -> str:
    import hashlib

    h = hashlib.sha256()
    for s in scenarios:
        h.update(s.scenario_id.encode())
        for name in ("x", "y", "heading", "vx", "vy", "valid", "length", "road_points"):
            h.update(getattr(s, name).tobytes())
    return h.hexdigest()


def test_same_scenes_in_a_fresh_process():
    """Nothing depends on process state (hash seeds, caches, compilation)."""
    import os
    import subprocess
    import sys

    code = ("from sim.generator import generate_scenarios; "
            "from tests.sim.generator.test_generator import _digest; "
            "print(_digest(generate_scenarios(4, seed=13)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                         timeout=300, env={**os.environ, "PYTHONHASHSEED": "123"})
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == _digest(generate_scenarios(4, seed=13))


def test_generator_drops_red_light_runners_by_its_own_check():
    s = np.array([[8.0, 9.0, 10.0, 11.0], [1.0, 2.0, 3.0, 4.0]])  # agent 0 reaches s=12 front
    paths = np.zeros((2, 4), np.int64)
    line = np.array([11.5])
    red_late = np.array([[0, 0, 0, 2]], np.int8)
    red_early = np.array([[2, 2, 0, 0]], np.int8)
    half = np.array([1.0, 1.0])
    assert red_light_runners(s, paths, line, red_late, half).tolist() == [True, False]
    assert red_light_runners(s, paths, line, red_early, half).tolist() == [False, False]


def test_version_1_stores_regenerate_scene_for_scene(tmp_path):
    """A store made with version 1 records it, and draws from version 1's families only; its
    scenes (so its content digest) are those the old three families give under any version."""
    v1 = generate_store(tmp_path / "v1", n=8, seed=4, version=1)
    assert v1["metadata"]["generator"]["version"] == 1
    assert v1["metadata"]["generator"]["families"] == list(DEFAULT_FAMILIES[1])
    pinned = generate_store(tmp_path / "pinned", n=8, seed=4, families=DEFAULT_FAMILIES[1],
                            version=2)
    assert pinned["metadata"]["generator"]["version"] == 2
    assert "geometry_spread" not in pinned["metadata"]["generator"]
    a, b = ScenarioStore(tmp_path / "v1"), ScenarioStore(tmp_path / "pinned")
    assert a.content_digest() == b.content_digest()
    fresh = generate_store(tmp_path / "v2", n=8, seed=4, version=2)
    assert fresh["metadata"]["generator"]["families"] == list(DEFAULT_FAMILIES[2])
    assert ScenarioStore(tmp_path / "v2").content_digest() != a.content_digest()


def test_version_3_is_the_default_and_records_its_geometry_spread(tmp_path):
    """Version 3 draws its own layouts (the old families' scenes change), the manifest records
    the version and the spread, and the spread is the dial it says."""
    assert GENERATOR_VERSION == 3
    v3 = generate_store(tmp_path / "v3", n=4, seed=4, families=DEFAULT_FAMILIES[1])
    assert v3["metadata"]["generator"]["version"] == 3
    assert v3["metadata"]["generator"]["geometry_spread"] == 1.0
    narrow = generate_store(tmp_path / "narrow", n=4, seed=4, families=DEFAULT_FAMILIES[1],
                            geometry_spread=0.0)
    assert narrow["metadata"]["generator"]["geometry_spread"] == 0.0
    generate_store(tmp_path / "v1", n=4, seed=4, version=1)
    digests = {ScenarioStore(tmp_path / name).content_digest() for name in ("v3", "narrow", "v1")}
    assert len(digests) == 3
