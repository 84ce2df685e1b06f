"""Closed-loop evaluation: standard errors by hand, determinism, and sanity of the metrics."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

import numpy as np
import pytest

from experiments.evaluation.eval_records import REPORTED
from experiments.evaluation.evaluate import (
    RandomActor,
    collect_episodes,
    evaluate,
    evaluate_checkpoint,
    evaluate_expert,
    mean_se,
)
from experiments.pipeline.specs import EvalSpec, ExpertEvalSpec
from sim.core.events import EVENT_NAMES, Events
from sim.core.metrics import METRICS, Rollout
from sim.data.scenario import RoadType
from sim.data.store import write_store
from sim.errors import SpicedError
from sweeps.results import EPISODE_COLUMNS
from tests.cli_helpers import assert_clean_error, spiced, tree_digest
from tests.eval_fixtures import untrained_bc, untrained_ppo
from tests.sim_fixtures import make_scenario, straight_track, traffic_scene, write_traffic_store


@dataclass
class ConstantActor:
    """Always the same bins (e.g. dx = 0: stand still)."""

    bins: tuple[int, int, int]
    kl_coef: float = 0.0

    def start(self, n: int, seed: int) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.tile(np.array(self.bins), (obs.shape[0], 1))


SCENES = [traffic_scene(seed=k, scenario_id=f"eval-{k}") for k in range(4)]


def test_mean_se_by_hand():
    # samples 1, 2, 3, 6: mean 3, sample std sqrt(14/3), se = sqrt(14/3)/2 = 1.0801
    m = mean_se(np.array([1.0, 2.0, 3.0, 6.0]))
    assert m["mean"] == 3.0 and m["n"] == 4
    assert m["se"] == pytest.approx(np.sqrt(14 / 3) / 2)
    assert mean_se(np.array([]))["mean"] is None and mean_se(np.array([2.0]))["se"] is None


def test_standing_still_makes_no_progress_and_reaches_no_goal():
    result = evaluate(ConstantActor((25, 25, 63)), SCENES, EvalSpec(rollouts=1))
    m = result["metrics"]
    assert result["agents"] == len(SCENES)
    assert m["goal_reached"]["mean"] == 0.0 and m["score"]["mean"] == 0.0
    assert m["route_progress"]["mean"] < 0.05
    # the SDC drives 6 m/s on the log; standing still it ends ~54 m behind its final log state
    assert m["ade"]["mean"] > 20


def test_random_policy_is_deterministic_per_seed_and_rollouts_multiply_samples():
    twice = EvalSpec(mode="self-play", rollouts=2, seed=3)
    a = evaluate(RandomActor((51, 51, 127)), SCENES, twice)
    b = evaluate(RandomActor((51, 51, 127)), SCENES, twice)
    assert a == b
    single = evaluate(RandomActor((51, 51, 127)), SCENES, twice.model_copy(update={"rollouts": 1}))
    assert a["agents"] == 2 * single["agents"] == 2 * sum(s.num_agents for s in SCENES)


def test_eval_cli_end_to_end(tmp_path):
    write_traffic_store(tmp_path / "store", 12, "cli", fractions=(0.5, 0.0, 0.5))
    assert spiced("demos", "extract", tmp_path / "store", tmp_path / "demos",
                  "--scenarios", 6).returncode == 0
    proc = spiced("train", "bc", tmp_path / "demos", "--out", tmp_path / "bc.pt",
                  "--max-epochs", 2, "--batch-size", 128, "--device", "cpu", "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["epochs_run"] == 2
    proc = spiced("eval", tmp_path / "bc.pt", tmp_path / "store", "--json",
                  "--episode-steps", 40)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["mode"] == "human-replay" and result["agents"] >= 1
    assert result["episode_steps"] == 40 and result["metrics"]["episode_length"]["mean"] <= 40
    assert set(result["metrics"]) >= {"score", "collision", "offroad", "route_progress", "ade"}
    assert_clean_error(spiced("eval", tmp_path / "missing.pt", tmp_path / "store"),
                       "missing.pt")
    assert_clean_error(spiced("train", "bc", tmp_path / "store", "--out", tmp_path / "x.pt"),
                       "is not a demonstration set")


def test_episode_steps_sets_the_episode_length():
    still = ConstantActor((25, 25, 63))
    full = evaluate(still, SCENES)["metrics"]["episode_length"]["mean"]
    short = evaluate(still, SCENES, EvalSpec(episode_steps=30))
    assert short["episode_steps"] == 30
    assert short["metrics"]["episode_length"]["mean"] == 30 < full


def test_out_dir_writes_episode_records_that_pandas_reads(tmp_path):
    import pandas as pd


    store = write_traffic_store(tmp_path / "store", 3, "rec")
    spec = EvalSpec(mode="self-play", split="train", rollouts=2, seed=5, episode_steps=30)
    reports = []
    result = evaluate_checkpoint("random", store, spec, out_dir=tmp_path / "eval",
                                 on_progress=lambda done, total: reports.append((done, total)))
    # One report per batch of scenarios (one batch of 3 here) per rollout.
    assert reports == [(3, 6), (6, 6)]
    df = pd.read_parquet(tmp_path / "eval" / "episodes.parquet")
    assert len(df) == result["agents"] == 2 * 3 * 12
    assert list(df.columns[:7]) == ["scenario_id", "rollout", "agent", "is_sdc", "agent_type",
                                    "mode", "seed"]
    assert str(df["rollout"].dtype) == "int32" and str(df["agent_type"].dtype) == "int8"
    assert set(df["rollout"]) == {0, 1} and set(df["mode"]) == {"self-play"}
    assert set(df["seed"]) == {5, 1005} and df["is_sdc"].sum() == 6
    assert sorted(df.loc[df["rollout"] == 0, "agent"]) == sorted(list(range(12)) * 3)
    assert df["kl_to_anchor"].isna().all()
    assert all(isinstance(v, np.ndarray) for v in df["at_fault_delta_v_mps"])
    summary = json.loads((tmp_path / "eval" / "summary.json").read_text())
    for key in ("mode", "split", "scenarios", "rollouts", "episode_steps", "agents", "metrics",
                "severity"):
        assert summary[key] == result[key], key
    # The summary is computed from the records: the clustered mean is the mean of scenario means.
    means = df.groupby("scenario_id")["route_progress"].mean()
    assert summary["metrics"]["route_progress"]["mean"] == pytest.approx(means.mean())
    assert summary["metrics"]["route_progress"]["n_scenarios"] == 3
    events = sum(len(v) for v in df["at_fault_delta_v_mps"])
    assert summary["severity"]["events"] == events
    lo, hi = summary["metrics"]["ade"]["ci95"]
    assert lo <= summary["metrics"]["ade"]["mean"] <= hi
    assert not [p for p in (tmp_path / "eval").iterdir() if p.name.startswith(".")]


def test_kl_to_anchor_on_visited_states(tmp_path):
    store = write_traffic_store(tmp_path / "store", 2, "kl")
    ppo, bc = untrained_ppo(tmp_path / "ppo.pt"), untrained_bc(tmp_path / "bc.pt")
    spec = EvalSpec(split="train", episode_steps=20)
    result = evaluate_checkpoint(ppo, store, spec, anchor=bc)
    kl = result["metrics"]["kl_to_anchor"]
    assert kl["n"] == 2 and kl["mean"] > 0
    with_kl = evaluate_checkpoint(ppo, store, spec)
    assert "kl_to_anchor" not in with_kl["metrics"]
    # The KL does not change the rollouts.
    assert with_kl["metrics"]["ade"] == result["metrics"]["ade"]


def test_eval_bad_input_is_one_line_and_writes_nothing(tmp_path):
    store = write_traffic_store(tmp_path / "store", 2, "bad", fractions=(0.0, 0.0, 1.0))
    no_sdc = tmp_path / "nosdc"

    write_store([dataclasses.replace(traffic_scene(seed=1, scenario_id="nosdc-0"), sdc_index=-1)],
                no_sdc, fractions=(0.0, 0.0, 1.0))
    ppo, bc = untrained_ppo(tmp_path / "ppo.pt"), untrained_bc(tmp_path / "bc.pt")
    before = tree_digest(tmp_path)
    out = tmp_path / "eval"
    assert_clean_error(spiced("eval", "random", store, "--rollouts", 0, "--out", out),
                       "--rollouts", "greater than or equal to 1")
    assert_clean_error(spiced("eval", ppo, store, "--anchor", ppo, "--out", out),
                       "'ppo' checkpoint", "BC anchor")
    assert_clean_error(spiced("eval", bc, store, "--anchor", bc, "--out", out),
                       "not a PPO policy")
    assert_clean_error(spiced("eval", "random", no_sdc, "--mode", "human-replay", "--out", out),
                       "no SDC", "nosdc-0")
    (tmp_path / "file").write_text("x")
    assert_clean_error(spiced("eval", "random", store, "--out", tmp_path / "file"),
                       "--out", "exists")
    assert tree_digest(tmp_path) == {**before, "file": tree_digest(tmp_path)["file"]}
    assert not out.exists()


def test_sdc_scenes_only_skips_and_counts_the_scenes_without_an_sdc(tmp_path):
    """What a sweep's eval stage does on a store mixing scenes with and without an SDC (real
    WOMD and GPUDrive/Nocturne JSON scenes): the modes that drive the SDC evaluate the scenes
    that have one and count the rest; `spiced eval` itself still refuses the mix."""
    scenes = [traffic_scene(seed=k, scenario_id=f"mix-{k}") for k in range(3)]
    scenes[1] = dataclasses.replace(scenes[1], sdc_index=-1)
    write_store(scenes, tmp_path / "mix", fractions=(0.0, 0.0, 1.0))
    with pytest.raises(SpicedError, match="1 of 3 scenarios have no SDC.*'mix-1'"):
        evaluate_checkpoint("random", tmp_path / "mix", EvalSpec(mode="human-replay"))
    for mode in ("human-replay", "idm"):
        result = evaluate_checkpoint("random", tmp_path / "mix",
                                     EvalSpec(mode=mode, sdc_scenes_only=True))
        assert (result["scenarios"], result["skipped_without_sdc"]) == (2, 1)
        assert result["metrics"]["score"]["n_scenarios"] == 2
    result = evaluate_checkpoint("random", tmp_path / "mix",
                                 EvalSpec(mode="self-play", sdc_scenes_only=True))
    assert (result["scenarios"], result["skipped_without_sdc"]) == (3, 0)
    write_store([scenes[1]], tmp_path / "none", fractions=(0.0, 0.0, 1.0))
    with pytest.raises(SpicedError, match="none of the 1 scenarios"):
        evaluate_checkpoint("random", tmp_path / "none",
                            EvalSpec(mode="idm", sdc_scenes_only=True))


def _queue_scene():
    """The SDC at 10 m/s behind three parked cars in its lane, then a road edge across the
    road at x = 80 m: flat out it rear-ends each car in turn and crosses the edge."""
    tracks = [straight_track(0.0, -2.0, 0.0, 10.0)]
    tracks += [straight_track(x, -2.0, 0.0, 0.0) for x in (20.0, 40.0, 60.0)]
    edge = (RoadType.ROAD_EDGE, np.array([[80.0, -8.0], [80.0, 8.0]]))
    return make_scenario(tracks, [edge], sdc_index=0, scenario_id="queue")


FLAT_OUT = ConstantActor((50, 25, 63))  # dx 3.5 m per step (speed limited by 8 m/s^2), no turn


def test_remove_at_collision_gives_one_event_per_agent_episode():
    scene = [_queue_scene()]
    drive_on = collect_episodes(FLAT_OUT, scene, EvalSpec(collision="continue",
                                                          offroad="continue"))
    # Driving on, the SDC hits all three parked cars (three at-fault events) and then
    # crosses the road edge.
    assert len(drive_on.at_fault_delta_v_mps[0]) == 3
    assert drive_on.columns["offroad"][0] == 1.0
    removed = collect_episodes(FLAT_OUT, scene, EvalSpec())
    c = removed.columns
    # Removed at its first collision: one at-fault event, and it never reaches the edge.
    assert len(removed.at_fault_delta_v_mps[0]) == 1
    assert removed.at_fault_delta_v_mps[0][0] == drive_on.at_fault_delta_v_mps[0][0]
    assert (c["collision"][0], c["at_fault_collision"][0], c["offroad"][0]) == (1.0, 1.0, 0.0)
    assert c["episode_length"][0] < drive_on.columns["episode_length"][0]
    stopped = collect_episodes(FLAT_OUT, scene, EvalSpec(collision="stop"))
    assert len(stopped.at_fault_delta_v_mps[0]) == 1 and stopped.columns["offroad"][0] == 0.0


def test_evaluate_reports_its_weighting_and_event_behaviour():
    result = evaluate(FLAT_OUT, [_queue_scene()],
                      EvalSpec(weighting="scenes", collision="stop", offroad="continue"))
    assert (result["weighting"], result["collision_behaviour"],
            result["offroad_behaviour"]) == ("scenes", "stop", "continue")
    assert result["severity"]["events"] == 1
    # Safe task completion = completion - at-fault: no goal, one at-fault collision.
    assert result["metrics"]["safe_task_completion"]["mean"] == -1.0


def test_expert_replay_is_an_evaluation_of_the_sdcs_inferred_actions(tmp_path):
    write_traffic_store(tmp_path / "store", 4, "expert", fractions=(0.0, 0.0, 1.0))
    discrete = evaluate_expert(tmp_path / "store", ExpertEvalSpec(mode="expert-discrete"),
                               out_dir=tmp_path / "d")
    continuous = evaluate_expert(tmp_path / "store", ExpertEvalSpec(mode="expert-continuous"))
    assert discrete["agents"] == continuous["agents"] == 4  # one SDC per scene
    assert discrete["skipped_without_sdc"] == 0
    m, c = discrete["metrics"], continuous["metrics"]
    assert m["route_progress"]["mean"] > 0.99 and m["collision"]["mean"] == 0.0
    # Snapping to the bins leaves centimetres; continuous actions follow the log exactly.
    assert c["ade"]["mean"] < 1e-3 < m["ade"]["mean"] < 0.5
    assert (tmp_path / "d" / "episodes.parquet").exists()


def test_eval_cli_takes_weighting_and_event_behaviour(tmp_path):
    write_traffic_store(tmp_path / "store", 2, "flags", fractions=(0.0, 0.0, 1.0))
    proc = spiced("eval", "random", tmp_path / "store", "--mode", "self-play", "--json",
                  "--episode-steps", 5, "--weighting", "scenes", "--collision", "stop",
                  "--offroad", "continue")
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert (result["weighting"], result["collision_behaviour"],
            result["offroad_behaviour"]) == ("scenes", "stop", "continue")
    assert_clean_error(spiced("eval", "random", tmp_path / "store", "--weighting", "rollouts"),
                       "--weighting")


def test_the_events_keep_one_name_from_the_simulator_to_the_records():
    # The step's event arrays, the recorded rollout, the per-episode metrics, the evaluation
    # records and the sweep's episode table all name the four events alike.
    assert set(EVENT_NAMES) == {"collision", "offroad", "goal_reached", "at_fault_collision"}
    for names in (Events._fields, Rollout.__annotations__, METRICS, REPORTED, EPISODE_COLUMNS):
        assert set(EVENT_NAMES) <= set(names), names
