"""Demonstration extraction: row counts, teleported observations equal the env's, budgets."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sim.core.dynamics import infer_log_actions
from sim.core.env import SimSettings, VecEnv
from sim.core.world import WorldSettings
from sim.data.gpudrive_json import read_json_file
from sim.data.store import write_store
from sim.data.womd import read_womd_file
from sim.demos.extract import DemoSettings, budget_size, demonstrators, extract, extract_from_store
from sim.demos.store import DemosError, read_demos
from sim.generator import generate_store
from tests.paths import SHARED_DATA
from tests.sim_fixtures import traffic_scene

DATA = SHARED_DATA


def _real_scenes():
    if not (DATA / "womd").is_dir():
        pytest.skip(f"real data not found at {DATA}")

    scenes = [s for f in sorted((DATA / "womd").glob("*.tfrecord")) for s in read_womd_file(f)]
    for f in sorted((DATA / "gpudrive_json").glob("*.json"))[:12]:
        s = read_json_file(f)
        if s.sdc_index >= 0 and s.num_steps > 11:
            scenes.append(s)
    return scenes


def _with_gaps(scene):
    """A copy whose SDC log misses a few steps (so rows != steps - 1)."""
    valid = scene.valid.copy()
    valid[scene.sdc_index, [5, 6, 40]] = False
    return dataclasses.replace(scene, valid=valid)


def _env_observation_at(scene, t: int) -> np.ndarray:
    env = VecEnv([scene], SimSettings(mode="human-replay", world=WorldSettings(init_step=t)))
    return env.reset(0)[0].copy()


def _check_rows_and_observations(scenes, steps_to_check):
    demos = extract(scenes, DemoSettings())
    expected_rows = 0
    for s in scenes:
        v = s.valid[s.sdc_index]
        expected_rows += int((v[:-1] & v[1:]).sum())
    assert len(demos) == expected_rows
    for s in scenes:
        for t in steps_to_check:
            rows = np.flatnonzero((demos.scenario_id == s.scenario_id) & (demos.step == t))
            if not (s.valid[s.sdc_index, t] and s.valid[s.sdc_index, t + 1]):
                assert rows.size == 0
                continue
            assert rows.size == 1
            np.testing.assert_array_equal(demos.obs[rows[0]], _env_observation_at(s, t))
    return demos


def test_generated_like_scene_rows_and_observations():
    scenes = [traffic_scene(seed=k, scenario_id=f"t{k}") for k in range(3)]
    scenes[1] = _with_gaps(scenes[1])
    demos = _check_rows_and_observations(scenes, [0, 4, 5, 7, 30, 89])
    assert set(np.unique(demos.agent)) == {0}


def test_actions_are_the_inverse_dynamics_of_the_log():
    scene = traffic_scene(seed=4)
    demos = extract([scene], DemoSettings())
    a = scene.sdc_index
    cont, disc, ok = infer_log_actions(scene.x[a : a + 1], scene.y[a : a + 1],
                                       scene.heading[a : a + 1], scene.vx[a : a + 1],
                                       scene.vy[a : a + 1], scene.valid[a : a + 1])
    np.testing.assert_array_equal(demos.action, disc[0][ok[0]].astype(np.int16))
    np.testing.assert_allclose(demos.action_continuous, cont[0][ok[0]], rtol=1e-6)
    # The SDC drives at 6 m/s, 0.6 m per step: bin 25 + 0.6 / 0.14 = 29.3 -> 29 on the dx axis.
    assert np.all(demos.action[:, 0] == 29)


@pytest.mark.shared_data
def test_real_scenes_rows_and_observations():
    scenes = _real_scenes()
    assert len(scenes) >= 4
    _check_rows_and_observations(scenes[:4], [0, 10, 50, 89])


def test_vehicles_mode_takes_fully_valid_moving_vehicles():
    scene = traffic_scene(n_agents=6, seed=2)
    valid = scene.valid.copy()
    valid[3, 10] = False
    scene = dataclasses.replace(scene, valid=valid)
    assert list(demonstrators(scene, "vehicles")) == [0, 1, 2, 4, 5]
    demos = extract([scene], DemoSettings(agents="vehicles"))
    assert sorted(np.unique(demos.agent)) == [0, 1, 2, 4, 5]
    assert len(demos) == 5 * 90


def test_store_budgets_nest_and_skip_scenes_without_sdc(tmp_path):
    scenes = [traffic_scene(seed=k, scenario_id=f"scene-{k:03d}") for k in range(40)]
    scenes[3] = dataclasses.replace(scenes[3], sdc_index=-1)
    write_store(scenes, tmp_path / "store", fractions=(1.0, 0.0, 0.0))
    small = extract_from_store(tmp_path / "store", tmp_path / "small", n_scenarios=5)
    large = extract_from_store(tmp_path / "store", tmp_path / "large", n_scenarios=20)
    assert set(small["scenario_ids"]) <= set(large["scenario_ids"])
    assert "scene-003" not in large["scenario_ids"] and len(large["scenario_ids"]) == 20
    assert large["minutes_covered"] == pytest.approx(20 * 90 * 0.1 / 60)
    demos, manifest = read_demos(tmp_path / "large")
    assert len(demos) == 20 * 90 and manifest["obs_layout"]["dim"] == 1124
    with pytest.raises(DemosError, match="already exists"):
        extract_from_store(tmp_path / "store", tmp_path / "large", n_scenarios=2)
    with pytest.raises(DemosError, match="no scenario of split 'val'"):
        extract_from_store(tmp_path / "store", tmp_path / "v", n_scenarios=2, split="val")


def test_budget_sizes():
    assert budget_size(30, None) == 200 and budget_size(None, 7) == 7
    with pytest.raises(DemosError, match="exactly one"):
        budget_size(None, None)
    with pytest.raises(DemosError, match="at least one"):
        budget_size(None, 0)


def test_vehicle_budget_in_minutes_counts_driving_not_scenes(tmp_path):
    """A vehicle scene holds many trajectories: a minute budget counts their driving time, in
    whole scenes of the budget order, so the 1-minute set is a prefix of the 8-minute set (a
    generated scene holds up to about 5 minutes of vehicle driving: 8 minutes needs several)."""
    store = generate_store(tmp_path / "store", n=24, seed=3) and tmp_path / "store"
    small = extract_from_store(store, tmp_path / "d1", minutes=1.0, agents="vehicles")
    large = extract_from_store(store, tmp_path / "d8", minutes=8.0, agents="vehicles")
    for manifest, minutes in ((small, 1.0), (large, 8.0)):
        assert manifest["budget_met"]
        assert manifest["minutes_covered"] >= minutes
        # Whole scenes: dropping the last chosen scene would leave the budget unmet.
        assert manifest["scenarios_used"] < 24
    assert large["scenario_ids"][: len(small["scenario_ids"])] == small["scenario_ids"]
    assert large["scenarios_used"] > small["scenarios_used"]
