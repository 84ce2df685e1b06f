"""The scene contract every generated family keeps, as checks over a list of generated scenes
(`sim.generator.GeneratedScene`): the independent oracle finds nothing, the WOMD shape and the
SDC, goals at the last valid positions, road edges that enclose every on-road track, and log
replay in the simulator without a collision or an off-road event."""

from __future__ import annotations

import numpy as np
import shapely

from sim.core.env import SimSettings, VecEnv
from sim.core.metrics import episode_metrics
from sim.data.scenario import AgentType, RoadType, last_valid_positions
from tests import generator_oracle as oracle


def assert_oracle_finds_nothing(scenes) -> None:
    found = {g.scenario.scenario_id: p[:3] for g in scenes
             if (p := oracle.violations(g.scenario, g.lane_speed_limit_mps))}
    assert not found, found


def assert_shape_sdc_and_goals(scenes) -> None:
    """91 steps with the current step at 10, an SDC vehicle valid throughout and predicted
    first, each agent's goal its last valid position."""
    for g in scenes:
        s = g.scenario.validate()
        assert s.num_steps == 91 and s.current_time_index == 10
        assert s.agent_type[s.sdc_index] == AgentType.VEHICLE and s.valid[s.sdc_index].all()
        assert s.tracks_to_predict[0] == s.sdc_index
        np.testing.assert_array_equal(s.goal, last_valid_positions(s.x, s.y, s.valid))


def assert_edges_enclose_on_road_tracks(scenes) -> None:
    """The edges polygonise into the drivable area (holes, such as a roundabout's island,
    are its interior rings): every vehicle and cyclist centre lies inside, no pedestrian."""
    for g in scenes:
        s = g.scenario
        edges = [shapely.LineString(p[:, :2].astype(float))
                 for p in s.roads_of_type(RoadType.ROAD_EDGE)]
        areas = sorted(shapely.polygonize(edges).geoms, key=lambda a: -a.area)
        outer = areas[0]
        hull = shapely.Polygon(outer.exterior)
        holes = [a for a in areas[1:] if hull.contains(a.representative_point())]
        assert len(areas) == 1 + len(holes), (s.scenario_id, len(areas))
        drivable = shapely.Polygon(outer.exterior, [h.exterior for h in holes])
        on_road = s.agent_type != AgentType.PEDESTRIAN
        for who, expected in ((on_road, True), (~on_road, False)):
            a, t = np.nonzero(s.valid & who[:, None])
            inside = shapely.contains_xy(drivable, s.x[a, t].astype(float),
                                         s.y[a, t].astype(float))
            assert (inside == expected).all(), s.scenario_id


def assert_log_replay_is_clean(scenes) -> None:
    """Replaying the logs, no on-road agent collides or leaves the road."""
    env = VecEnv([g.scenario for g in scenes], SimSettings(mode="log-replay", record=True))
    env.reset(0)
    while not env.step(None)[-1]["episode_done"]:
        pass
    r = env.rollout()
    metrics = episode_metrics(r)
    on_road = r.agent_type != AgentType.PEDESTRIAN
    for name in ("collision", "offroad"):
        value, defined = metrics[name]
        assert defined[on_road].any()
        assert (value[defined & on_road] == 0).all(), name


def assert_scene_contract(scenes) -> None:
    """Every check above."""
    assert_oracle_finds_nothing(scenes)
    assert_shape_sdc_and_goals(scenes)
    assert_edges_enclose_on_road_tracks(scenes)
    assert_log_replay_is_clean(scenes)
