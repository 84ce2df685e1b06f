"""Realism of a policy's own rollouts: the WOSAC protocol, the baselines, and the submission it
writes reading back to identical numbers."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pytest

from experiments.evaluation.evaluate import RandomActor
from experiments.evaluation.realism_rollouts import (
    hold_at_goal,
    log_rollouts,
    policy_rollouts,
    realism_of_policy,
)
from experiments.pipeline.specs import RealismSpec
from sim.data.store import ScenarioStore, write_store
from sim.errors import SpicedError
from tests.cli_helpers import assert_clean_error, spiced, tree_digest
from tests.paths import SHARED_DATA
from tests.sim_fixtures import make_scenario, straight_road, straight_track

DATA = SHARED_DATA / "womd"
SCENE = DATA / "motion_data_one_scenario.tfrecord"
SKIP = RealismSpec(rollouts=2, skip_without_targets=True)
needs_data = pytest.mark.skipif(not SCENE.exists(), reason="../shared/data/womd is absent")


def short_log_scene(scenario_id: str = "short-log"):
    """Three cars; the log of car 1 ends at step 30, car 2 appears only at step 40."""
    tracks = [straight_track(-40.0 + 12.0 * k, 2.0 if k % 2 else -2.0, 0.0, 6.0)
              for k in range(3)]
    tracks[1].valid[31:] = False
    tracks[2].valid[:40] = False
    return make_scenario(tracks, straight_road(), sdc_index=0, scenario_id=scenario_id)


@dataclass
class Cruise:
    """Always dx = 0.56 m per step (bin 29 of 51 over [-3.5, 3.5]), straight on."""

    kl_coef: float = 0.0

    def start(self, n: int, seed: int) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.tile(np.array([29, 25, 63]), (obs.shape[0], 1))


def test_policy_drives_every_sim_agent_for_the_whole_future():
    scene = short_log_scene()
    cruise = policy_rollouts(Cruise(), scene, n_rollouts=2, protocol="drive-on")
    assert cruise["x"].shape == (2, 3, 80)
    # Car 1 is a sim agent: it drives on after its log ends at step 30 (future index 19) and
    # past its goal there, never removed or frozen; the SDC likewise.
    np.testing.assert_allclose(np.diff(cruise["x"][:, :2, 15:], axis=-1), 0.56, atol=1e-3)
    arrays = policy_rollouts(RandomActor((51, 51, 127)), scene, n_rollouts=3, seed=1,
                             protocol="drive-on")
    assert np.all(np.abs(arrays["x"][:, :2]) < 500)
    # Car 2 is not a sim agent (absent at step 10): its rows hold the log as stored.
    np.testing.assert_array_equal(arrays["x"][:, 2], log_rollouts(scene, 3)["x"][:, 2])
    # Rollouts are sampled independently.
    assert not np.array_equal(arrays["x"][0], arrays["x"][1])
    again = policy_rollouts(RandomActor((51, 51, 127)), scene, n_rollouts=3, seed=1,
                            protocol="drive-on")
    np.testing.assert_array_equal(arrays["x"], again["x"])


def goal_scene(scenario_id: str = "goals"):
    """Car 0 (SDC) drives 6 m/s all along; car 1 is parked (its goal is where it stands); car 2
    drives 6 m/s and its log ends at step 30, 12 m past its step-10 position (its goal); a
    pedestrian walks across the road at 1.5 m/s, speeding up by 0.5 m/s^2 (2 m/s at step 10)."""
    tracks = [straight_track(-40.0, -2.0, 0.0, 6.0), straight_track(10.0, 2.0, 0.0, 0.0),
              straight_track(-20.0, 2.0, 0.0, 6.0),
              straight_track(30.0, -5.0, np.pi / 2, 1.5, accel=0.5, agent_type=2, length=0.5,
                             width=0.5)]
    tracks[2].valid[31:] = False
    return make_scenario(tracks, straight_road(), sdc_index=0, scenario_id=scenario_id)


def test_stop_at_goal_parks_agents_at_their_goal_and_holds_those_that_reach_it():
    scene = goal_scene()
    c = scene.current_time_index
    out = policy_rollouts(Cruise(), scene, n_rollouts=2)  # stop-at-goal is the default
    # The parked car's submitted trajectory is its step-10 state, at every future step.
    for name in ("x", "y", "heading"):
        np.testing.assert_array_equal(out[name][:, 1], getattr(scene, name)[1, c])
    # Car 2 cruises 0.56 m per step toward its goal 12 m ahead; from the first step within
    # 2 m of it, it stays exactly there.
    distance = np.hypot(out["x"][:, 2] - scene.goal[2, 0], out["y"][:, 2] - scene.goal[2, 1])
    first = int(np.argmax(distance[0] <= 2.0))
    assert 10 < first < 30 and (distance[:, first:] <= 2.0).all()
    np.testing.assert_allclose(np.diff(out["x"][:, 2, :first], axis=-1), 0.56, atol=1e-3)
    assert (out["x"][:, 2, first:] == out["x"][:, 2, first, None]).all()
    # The SDC, far from its goal, drives on; under drive-on the parked car drives off.
    np.testing.assert_allclose(np.diff(out["x"][:, 0, 15:], axis=-1), 0.56, atol=1e-3)
    drive_on = policy_rollouts(Cruise(), scene, n_rollouts=2, protocol="drive-on")
    assert drive_on["x"][0, 1, -1] > scene.x[1, c] + 20
    assert drive_on["x"][0, 2, -1] > scene.goal[2, 0] + 20


def test_pedestrians_at_constant_velocity_use_no_future():
    scene = goal_scene()
    c = scene.current_time_index
    out = policy_rollouts(Cruise(), scene, n_rollouts=2, pedestrians_cyclists="constant-velocity")
    # The pedestrian walks on at its step-10 velocity (2 m/s north), not its log's speed-up.
    line = np.broadcast_to(scene.y[3, c] + scene.vy[3, c] * np.arange(1, 81) * 0.1, (2, 80))
    assert scene.vy[3, c] == pytest.approx(2.0, abs=1e-3)
    np.testing.assert_allclose(out["y"][:, 3], line, atol=1e-3)
    np.testing.assert_allclose(out["x"][:, 3], np.full((2, 80), scene.x[3, c]), atol=1e-3)
    assert abs(scene.y[3, -1] - line[0, -1]) > 5
    # The vehicles are still the policy's.
    np.testing.assert_array_equal(out["x"][:, 1], scene.x[1, c])


def test_baselines_under_stop_at_goal_hold_at_the_goal():
    scene = goal_scene()
    c = scene.current_time_index
    log = log_rollouts(scene, 1)
    held = hold_at_goal(scene, log)
    np.testing.assert_array_equal(held["x"][0, 1], scene.x[1, c])
    # Car 2's log (0.6 m per step) comes within 2 m of its goal (x at step 30) at step 27
    # (1.8 m; future index 16) and holds there instead of the invalid fill values after 30.
    assert (held["x"][0, 2, 16:] == scene.x[2, 27]).all()
    np.testing.assert_array_equal(held["x"][0, 2, :16], log["x"][0, 2, :16])
    # The SDC's log ends at its goal: the last 3 steps (within 2 m) hold at step 87's state.
    np.testing.assert_array_equal(held["x"][0, 0, :77], log["x"][0, 0, :77])
    assert (held["x"][0, 0, 77:] == scene.x[0, 87]).all()


def test_written_submission_reads_back_to_identical_numbers(tmp_path):
    write_store([short_log_scene("rt-0"), short_log_scene("rt-1")], tmp_path / "store")
    proc = spiced("eval", "realism", "--scenarios", tmp_path / "store", "--policy", "random",
                  "--rollouts", 4, "--out", tmp_path / "out", "--json")
    assert proc.returncode == 0, proc.stderr
    direct = json.loads(proc.stdout)
    assert sorted(s["scenario_id"] for s in direct["scenes"]) == ["rt-0", "rt-1"]
    assert (tmp_path / "out" / "submission.binproto").stat().st_size > 0
    back = spiced("eval", "realism", "--scenarios", tmp_path / "store", "--submission",
                  tmp_path / "out" / "submission.binproto", "--rollouts", 4, "--json")
    assert back.returncode == 0, back.stderr
    read = json.loads(back.stdout)
    assert read["scenes"] == direct["scenes"] and read["mean"] == direct["mean"]
    assert json.loads((tmp_path / "out" / "realism.json").read_text())["mean"] == direct["mean"]


def test_bad_realism_input(tmp_path):
    write_store([short_log_scene("bad-0")], tmp_path / "store")
    before = tree_digest(tmp_path)
    base = ("eval", "realism", "--scenarios", tmp_path / "store")
    assert_clean_error(spiced(*base, "--policy", "log", "--rollouts", 0,
                              "--out", tmp_path / "o"), "--rollouts", "greater than or equal to 1")
    assert_clean_error(spiced(*base), "exactly one of --submission")
    assert_clean_error(spiced(*base, "--policy", tmp_path / "none.pt"), "none.pt")
    assert tree_digest(tmp_path) == before and not (tmp_path / "o").exists()


@needs_data
def test_log_baseline_on_the_shared_scene(tmp_path):
    result = realism_of_policy("log", SCENE, RealismSpec(protocol="drive-on"))
    # Log replay as stored scores 0.827 on this scene.
    assert result["scenes"][0]["metametric"] == pytest.approx(0.827, abs=5e-4)
    assert result["scenes"][0]["min_average_displacement_error"] == 0.0
    assert result["protocol"] == "drive-on"


def test_scenes_without_targets_are_skipped_and_counted_when_asked(tmp_path):
    """A sweep's realism stage on real stores mixing WOMD and old JSON scenes: a scene with no
    SDC and no tracks_to_predict cannot be scored, so it is left out and counted; asked plainly,
    such a scene is refused."""
    import dataclasses


    scored = short_log_scene("scored")
    blank = dataclasses.replace(short_log_scene("blank"), sdc_index=-1,
                                tracks_to_predict=np.zeros(0, np.int32))
    write_store([scored, blank], tmp_path / "mix", fractions=(0.0, 0.0, 1.0))
    with pytest.raises(SpicedError, match="'blank': no SDC and no tracks_to_predict"):
        realism_of_policy("log", tmp_path / "mix", RealismSpec(rollouts=2))
    result = realism_of_policy("log", tmp_path / "mix", SKIP)
    assert [s["scenario_id"] for s in result["scenes"]] == ["scored"]
    assert result["skipped_without_targets"] == 1
    write_store([blank], tmp_path / "none", fractions=(0.0, 0.0, 1.0))
    with pytest.raises(SpicedError, match="none of the 1 scenes"):
        realism_of_policy("log", tmp_path / "none", SKIP)


def test_a_split_takes_that_splits_scenes_of_a_store_in_order_and_reports_each(tmp_path):
    """What a sweep's realism stage asks: the first `limit` scenes of one split, with a progress
    report after each scene; a TFRecord file has no splits."""
    scenes = [short_log_scene(f"split-{k}") for k in range(6)]
    write_store(scenes, tmp_path / "store", fractions=(0.5, 0.0, 0.5))
    test_ids = ScenarioStore(tmp_path / "store").ids("test")
    assert len(test_ids) >= 2
    reports = []
    result = realism_of_policy("log", tmp_path / "store",
                               RealismSpec(split="test", limit=2, rollouts=2),
                               on_progress=lambda done, total: reports.append((done, total)))
    assert [s["scenario_id"] for s in result["scenes"]] == list(test_ids[:2])
    assert reports == [(1, 2), (2, 2)]
    with pytest.raises(SpicedError, match="split.*not of a TFRecord"):
        realism_of_policy("log", tmp_path / "not-a-store.tfrecord",
                          RealismSpec(split="test", rollouts=2))
