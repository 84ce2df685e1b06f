"""The either-way family on the scene contract (no overlap, no road edge touched, plausible
motion, log replay without a collision or an off-road event), and what makes it either-way:
starts and goals on the centre line, no lane, opposing traffic that meets, logs that keep
right in some scenes and left in others."""

from __future__ import annotations

import numpy as np
import pytest

from sim.core.driving_side import centre_segments, lateral_offsets, log_right_share
from sim.core.env import SimSettings, VecEnv
from sim.core.metrics import episode_metrics
from sim.data.scenario import RoadType
from sim.data.store import ScenarioStore
from sim.generator import DEFAULT_FAMILIES, GeneratorError, generate_scene, generate_store
from sim.generator.either_way import START_JITTER_M
from tests import generator_oracle as oracle

SCENES = 24


@pytest.fixture(scope="module", params=["right", "left"])
def scenes(request):
    return [generate_scene(i, seed=7, families=["either_way"], traffic_side=request.param)
            for i in range(SCENES)]


def test_scene_contract(scenes):
    for g in scenes:
        s = g.scenario.validate()
        found = (oracle.overlaps(s) + oracle.curb_crossings(s) + oracle.hard_accelerations(s)
                 + oracle.motion_consistency(s))
        assert not found, (s.scenario_id, found[:3])
        assert s.num_steps == 91 and s.valid.all() and s.valid[s.sdc_index].all()
        assert s.tracks_to_predict[0] == s.sdc_index
        assert g.family == "either_way" and s.scenario_id.startswith("gen-either_way")


def test_log_replay_has_no_collision_or_off_road(scenes):
    env = VecEnv([g.scenario for g in scenes], SimSettings(mode="log-replay", record=True))
    env.reset(0)
    while not env.step(None)[-1]["episode_done"]:
        pass
    metrics = episode_metrics(env.rollout())
    for name in ("collision", "offroad"):
        value, defined = metrics[name]
        assert defined.all() and (value[defined] == 0).all(), name


def test_nothing_in_the_scene_forces_a_side(scenes):
    """No lanes; every vehicle starts (now) and ends on the centre line; both directions
    drive in every scene."""
    for g in scenes:
        s = g.scenario
        assert not (s.road_type == RoadType.LANE).any()
        seg = centre_segments(s)
        t = s.current_time_index
        for step in (0, t, -1):
            off = lateral_offsets(s.x[:, step], s.y[:, step], s.heading[:, step], seg)
            assert np.abs(off).max() <= START_JITTER_M + 1e-3, (s.scenario_id, step)
        forward = np.cos(s.heading[:, t] - s.heading[s.sdc_index, t])
        assert (forward > 0.9).any() and (forward < -0.9).any()


def test_the_road_graph_is_its_own_mirror(scenes):
    """Every road edge is there in both directions (observations see a segment's direction),
    and nothing but edges and one centre line."""
    for g in scenes:
        s = g.scenario
        edges = [p[:, :2] for p in s.roads_of_type(RoadType.ROAD_EDGE)]
        assert len(edges) == 4 and len(s.roads_of_type(RoadType.ROAD_LINE)) == 1
        for e in edges:
            assert any(len(f) == len(e) and np.allclose(f[::-1], e) for f in edges)


def test_logs_keep_either_side_and_the_mirror_swaps_it():
    right = [log_right_share(generate_scene(i, seed=7, families=["either_way"]).scenario)
             for i in range(SCENES)]
    left = [log_right_share(generate_scene(i, seed=7, families=["either_way"],
                                           traffic_side="left").scenario)
            for i in range(SCENES)]
    assert set(np.round(right, 6)) == {0.0, 1.0}
    np.testing.assert_allclose(np.add(right, left), 1.0)


def test_opt_in_only():
    """Named, it is drawn at every version; unnamed, no default mix holds it."""
    assert all("either_way" not in mix for mix in DEFAULT_FAMILIES.values())
    assert generate_scene(0, seed=1, families=["either_way"], version=1).family == "either_way"
    with pytest.raises(GeneratorError, match="either_way"):
        generate_scene(0, seed=1, families=["either-way"])


def test_a_store_of_the_family(tmp_path):
    generate_store(tmp_path / "s", n=6, seed=2, families=["either_way"])
    ids = ScenarioStore(tmp_path / "s").ids()
    assert len(ids) == 6 and all(i.startswith("gen-either_way-s2-") for i in ids)
