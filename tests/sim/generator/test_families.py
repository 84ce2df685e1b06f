"""The generator's newer families (version 2 on), each on the scene contract: the independent
shapely oracle (no overlap, no curb touched, plausible speeds and accelerations, no red-light
crossing), road edges that enclose every on-road track, log replay in the simulator without a
collision or an off-road event, an SDC valid throughout, and family-specific geometry."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from sim.core.env import SimSettings, VecEnv
from sim.core.metrics import episode_metrics
from sim.data.scenario import AgentType, RoadType
from sim.generator import FAMILY_SINCE, generate_scene, scene, spread
from sim.generator.roundabout import RoundaboutSpec, roundabout_layout
from tests import generator_contract as contract
from tests import generator_oracle as oracle

NEW_FAMILIES = tuple(f for f, since in FAMILY_SINCE.items() if since >= 2)
SCENES = 10


@pytest.fixture(scope="module", params=NEW_FAMILIES)
def family_scenes(request):
    family = request.param
    return family, [generate_scene(i, seed=21, families=[family]) for i in range(SCENES)]


def test_oracle_finds_nothing(family_scenes):
    family, scenes = family_scenes
    contract.assert_oracle_finds_nothing(scenes)
    assert all(g.scenario.scenario_id.startswith(f"gen-{family}-s21-") for g in scenes)


@pytest.mark.slow
@pytest.mark.parametrize("family", NEW_FAMILIES)
@pytest.mark.parametrize("side", ["right", "left"])
def test_many_scenes_of_each_family_pass_the_oracle(family, side):
    for i in range(300):
        g = generate_scene(i, seed=31, families=[family], traffic_side=side)
        problems = oracle.violations(g.scenario, g.lane_speed_limit_mps)
        assert not problems, (g.scenario.scenario_id, problems[:3])


def test_contract_shape_and_sdc(family_scenes):
    _, scenes = family_scenes
    contract.assert_shape_sdc_and_goals(scenes)
    counts = np.array([g.scenario.num_agents for g in scenes])
    assert counts.max() <= 40 and np.mean(counts >= 10) >= 0.8, counts


def test_road_edges_enclose_every_on_road_track(family_scenes):
    """The edges polygonise into the drivable area (holes, such as a roundabout's island,
    are its interior rings): every vehicle and cyclist centre lies inside, no pedestrian."""
    contract.assert_edges_enclose_on_road_tracks(family_scenes[1])


def test_log_replay_has_no_collision_or_off_road(family_scenes):
    contract.assert_log_replay_is_clean(family_scenes[1])


def _lane_heading_span(s) -> float:
    """Largest heading change (deg) along one lane polyline of the scene."""
    spans = []
    for pts in s.roads_of_type(RoadType.LANE):
        d = np.diff(pts[:, :2].astype(float), axis=0)
        h = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        spans.append(np.ptp(h))
    return float(np.rad2deg(max(spans)))


def test_curved_roads_bend():
    spans = [_lane_heading_span(generate_scene(i, seed=2, families=["curved"]).scenario)
             for i in range(8)]
    assert min(spans) > 10.0 and max(spans) > 40.0, spans


@pytest.mark.parametrize("version", [2, 3])
def test_on_ramp_vehicles_merge(version):
    """Some vehicle starts off every through lane (on the ramp or its acceleration lane, more
    than 2.5 m from their centre lines: beyond a lane's half width) and ends within 1 m of a
    through lane's centre line."""
    merged = 0
    for i in range(6):
        s = generate_scene(i, seed=2, families=["on_ramp"], version=version).scenario
        lanes = shapely.MultiLineString([p[:, :2].astype(float)
                                         for p in s.roads_of_type(RoadType.LANE)[:-1]])
        for a in np.flatnonzero(s.valid[:, 0] & s.valid[:, -1]
                                & (s.agent_type == AgentType.VEHICLE)):
            start = shapely.Point(float(s.x[a, 0]), float(s.y[a, 0]))
            end = shapely.Point(float(s.x[a, -1]), float(s.y[a, -1]))
            merged += lanes.distance(start) > 2.5 and lanes.distance(end) < 1.0
    assert merged > 0


def test_skewed_junctions_meet_at_60_to_120_degrees_with_own_lane_counts():
    """The side road crosses the main road (its arm at 0 degrees) at 60-120 degrees; a kinked
    main road turns the far side arm by up to 15 more."""
    mixed, skews = 0, set()
    for i in range(8):
        rng = np.random.default_rng([4, i])
        spec = scene._skewed_spec(rng, 3.5, 6.0, int(rng.choice([1, 2])))
        assert spec.arm_deg[0] == 0.0 and spec.main[0]
        side = [a % 180.0 for a, m in zip(spec.arm_deg, spec.main, strict=True) if not m]
        assert all(45.0 <= a <= 135.0 for a in side), spec.arm_deg
        assert any(60.0 <= a <= 120.0 for a in side), spec.arm_deg
        skews.update(side)
        mixed += len(set(spec.lanes_in)) > 1
    assert mixed > 0 and len(skews) > 3


def test_roundabout_traffic_circulates_counter_clockwise_around_an_island():
    """Right-hand traffic: near the island, vehicles turn counter-clockwise about its centre
    (a closed road edge inside the drivable area)."""
    turning = []
    for i in range(4):
        s = generate_scene(i, seed=2, families=["roundabout"]).scenario
        rings = [p[:, :2].astype(float) for p in s.roads_of_type(RoadType.ROAD_EDGE)
                 if np.allclose(p[0, :2], p[-1, :2])]
        assert len(rings) == 1
        centre = rings[0].mean(0)
        radius = np.hypot(*(rings[0] - centre).T).mean()
        car = s.agent_type == AgentType.VEHICLE
        dx, dy = s.x[car] - centre[0], s.y[car] - centre[1]
        near = s.valid[car] & (np.hypot(dx, dy) < radius + 6.0)
        angular = dx * s.vy[car] - dy * s.vx[car]
        turning.append(angular[near & (np.hypot(s.vx[car], s.vy[car]) > 1.0)])
    turning = np.concatenate(turning)
    assert turning.size > 50 and (turning > 0).all()


def _two_lane_rings(count: int) -> list:
    """Roundabout scenes of seed 23 whose ring has two lanes (a closed lane divider)."""
    found = []
    for i in range(count):
        g = generate_scene(i, seed=23, families=["roundabout"])
        lines = g.scenario.roads_of_type(RoadType.ROAD_LINE)
        if any(len(p) > 3 and np.allclose(p[0, :2], p[-1, :2]) for p in lines):
            found.append(g)
    return found


def test_two_lane_roundabouts_keep_the_contract():
    """Version 3 builds two-lane rings: their scenes pass the oracle and replay without a
    collision or an off-road event, and some vehicle circulates on each ring lane."""
    scenes = _two_lane_rings(24)
    assert len(scenes) >= 2
    for g in scenes:
        problems = oracle.violations(g.scenario, g.lane_speed_limit_mps)
        assert not problems, (g.scenario.scenario_id, problems[:3])
    env = VecEnv([g.scenario for g in scenes], SimSettings(mode="log-replay", record=True))
    env.reset(0)
    while not env.step(None)[-1]["episode_done"]:
        pass
    metrics = episode_metrics(env.rollout())
    for name in ("collision", "offroad"):
        value, defined = metrics[name]
        assert (value[defined] == 0).all(), name


def test_two_lane_ring_lane_use():
    """On a two-lane ring the kerb lane serves the first exits and the inner lane the last
    ones; both serve about straight on; every path clears the curbs."""
    spec = RoundaboutSpec("roundabout", (0.0, 90.0, 180.0, 270.0), (True, False, True, False),
                          3.6, 20.0, lanes=2)
    layout = roundabout_layout(spec)
    assert not layout.rejected_paths and layout.setback_violations == 0
    by_lane = {}
    for p in np.flatnonzero(layout.path_arm >= 0):
        lane = layout.segments[layout.path_segments[p, 0]].lane
        exit_arm = layout.segments[layout.path_segments[p, 2]].arm
        turn = (exit_arm - layout.path_arm[p]) % 4  # 1 right, 2 straight on, 3 left
        by_lane.setdefault(int(lane), set()).add(int(turn))
    assert by_lane == {0: {2, 3}, 1: {1, 2}}


def test_geometry_spread_zero_draws_few_layouts_one_many():
    """The dial: at spread 0 a family's layouts come in a few specs (lane counts, bend side), at
    1 nearly every
    draw is its own."""
    for family in ("four_way", "roundabout", "curved"):
        draw = {"four_way": spread._four_way, "roundabout": spread._roundabout,
                "curved": spread._curved}[family]
        counts = {}
        for x in (0.0, 1.0):
            specs = set()
            for i in range(40):
                rng = np.random.default_rng([5, i])
                specs.add(draw(rng, spread.draw(rng, *spread.LANE_WIDTH_M, x), x))
            counts[x] = len(specs)
        assert counts[0.0] <= 16 and counts[1.0] >= 38, (family, counts)
