"""`spiced train rl` end to end through the CLI on a tiny store: a run, its resume, the KL
path with an anchor, and bad input (one line, exit 1, nothing written)."""

from __future__ import annotations

import json

import pytest
import torch

from experiments.pipeline.checkpoints import save_checkpoint
from experiments.pipeline.specs import BCSpec
from experiments.training.bc import grid_dict
from experiments.training.policy import BCNetwork, ObsSlices
from sim.core.dynamics import default_grid
from sim.core.observe import LAYOUT
from tests.cli_helpers import assert_clean_error, spiced, tree_digest
from tests.sim_fixtures import write_traffic_store

TINY = ("--agents", "8", "--seed", "3", "--json")


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return write_traffic_store(tmp_path_factory.mktemp("train_rl") / "store", 3, "rl")


@pytest.fixture(scope="module")
def anchor(tmp_path_factory):
    """An untrained BC checkpoint in the format `spiced train bc` writes (small width)."""
    grid = default_grid("delta_local")
    spec = BCSpec(width=8, hidden=16)
    torch.manual_seed(0)
    net = BCNetwork(ObsSlices.from_layout(LAYOUT), grid.bins, spec.width, spec.hidden)
    path = tmp_path_factory.mktemp("anchor") / "anchor.pt"
    conditioning = {"kl_coef": 0.0, "collision_weight": -1.0, "offroad_weight": -1.0,
                    "goal_weight": 1.0}
    save_checkpoint(path, kind="bc", state_dict=net.state_dict(), spec=spec.model_dump(),
                    obs_layout=LAYOUT.describe(), action_grid=grid_dict(grid),
                    extra={"demos_manifest": {"conditioning": conditioning}})
    return path


def _train(store, out, *args):
    return spiced("train", "rl", store, "--out", out, *TINY, *args)


def _history(out) -> list[dict]:
    return [json.loads(line) for line in (out / "history.jsonl").read_text().splitlines()]


def test_tiny_run_then_resume(store, tmp_path):
    out = tmp_path / "run"
    first = _train(store, out, "--steps", "300", "--threads", "1", "--episode-steps", "40")
    assert first.returncode == 0, first.stderr
    summary = json.loads(first.stdout)
    # 8 slots x horizon 32 = at most 256 steps per update: the second update stops at the env
    # step that reaches 300, so fewer than 8 (one step of every slot) past it.
    assert summary["updates"] == 2 and 300 <= summary["global_step"] < 308
    assert summary["requested_steps"] == 300 and summary["final"]["rollout_steps"] < 32
    assert {p.name for p in out.iterdir()} >= {"latest.pt", "spec.json", "summary.json",
                                              "history.jsonl"}
    for key in ("loss", "value_loss", "entropy", "clip_fraction", "steps_per_s", "env_s"):
        assert key in summary["final"], key
    rows = _history(out)
    assert [r["update"] for r in rows] == [1, 2]
    assert rows[-1]["global_step"] == summary["global_step"]
    written = json.loads((out / "spec.json").read_text())["spec"]
    assert (written["num_agents"], written["torch_threads"], written["episode_steps"]) == (8, 1, 40)

    again = _train(store, out, "--steps", "300")
    assert_clean_error(again, "already holds a run", "--resume")

    # Not given on --resume: --threads and --episode-steps keep the stored values.
    resumed = spiced("train", "rl", store, "--out", out, "--steps", "700", "--resume",
                     "--json")
    assert resumed.returncode == 0, resumed.stderr
    more = json.loads(resumed.stdout)
    assert more["resumed_from_update"] == 2 and more["updates"] > summary["updates"]
    assert 700 <= more["global_step"] < 708
    assert json.loads((out / "summary.json").read_text())["updates"] == more["updates"]
    assert [r["update"] for r in _history(out)] == list(range(1, more["updates"] + 1))
    assert json.loads((out / "spec.json").read_text())["spec"]["episode_steps"] == 40


def test_resume_refuses_another_spec_and_writes_nothing(store, tmp_path):
    out = tmp_path / "run"
    assert _train(store, out, "--steps", "100", "--episode-steps", "30").returncode == 0
    before = tree_digest(out)
    assert_clean_error(_train(store, out, "--resume", "--kl-coef", "0.5", "--anchor",
                              tmp_path / "nope.pt"), "nope.pt")
    assert_clean_error(_train(store, out, "--resume", "--episode-steps", "50"), "cannot resume",
                       "--episode-steps (30 -> 50)", "only --steps, --checkpoint-every, --threads")
    assert_clean_error(spiced("train", "rl", store, "--out", out, "--resume", "--agents", "16",
                              "--collision", "stop"), "--agents", "--collision")
    assert_clean_error(spiced("train", "rl", store, "--out", out, "--resume", "--preset",
                              "paper"), "cannot resume", "network")
    other = write_traffic_store(tmp_path / "other_store", 3, "rl2")
    assert_clean_error(spiced("train", "rl", other, "--out", out, "--resume"), "store")
    assert tree_digest(out) == before


def test_resume_of_an_empty_directory_starts_fresh(store, tmp_path):
    proc = _train(store, tmp_path / "fresh", "--steps", "50", "--resume")
    assert proc.returncode == 0, proc.stderr
    assert "starting a fresh run" in proc.stderr
    assert json.loads(proc.stdout)["resumed_from_update"] is None


def test_a_checkpoint_with_a_pickle_payload_is_refused(store, tmp_path):
    import pickle


    out = tmp_path / "run"
    assert _train(store, out, "--steps", "50").returncode == 0
    payload = torch.load(out / "latest.pt", weights_only=True)
    # A pickle payload: the environment pickled into a byte tensor.
    payload["extra"]["env"] = torch.frombuffer(bytearray(pickle.dumps({"a": 1})), dtype=torch.uint8)
    del payload["extra"]["env_meta"]
    save_checkpoint(out / "latest.pt", kind="ppo", state_dict=payload["state_dict"],
                    spec=payload["spec"], obs_layout=payload["obs_layout"],
                    action_grid=payload["action_grid"], extra=payload["extra"])
    assert_clean_error(_train(store, out, "--steps", "100", "--resume"), "pickle",
                       "start a new run")
    # A file whose pickle would build an arbitrary object: weights_only loading refuses it.
    torch.save({"format_version": 1, "evil": _Gadget()}, out / "latest.pt")
    assert_clean_error(_train(store, out, "--steps", "100", "--resume"), "cannot read checkpoint")


class _Gadget:
    """An object a plain unpickler would rebuild (and could run code for)."""


def test_kl_to_anchor_is_trained_and_logged(store, anchor, tmp_path):
    proc = _train(store, tmp_path / "run", "--steps", "200", "--anchor", anchor,
                  "--kl-coef", "0.075")
    assert proc.returncode == 0, proc.stderr
    final = json.loads(proc.stdout)["final"]
    assert final["kl_to_anchor"] > 0.0
    sampled = _train(store, tmp_path / "sampled", "--steps", "200", "--anchor", anchor,
                     "--kl-coef", "0.075", "--kl-sample", "0.25")
    assert sampled.returncode == 0, sampled.stderr
    assert json.loads(sampled.stdout)["final"]["kl_to_anchor"] > 0.0


def test_bad_input(store, tmp_path):
    out = tmp_path / "run"
    assert_clean_error(_train(store, out, "--anchor", tmp_path / "missing.pt", "--kl-coef",
                              "0.075"), "missing.pt", "does not exist")
    assert_clean_error(_train(store, out, "--kl-coef", "0.075"), "needs an anchor")
    assert_clean_error(_train(store, out, "--preset", "gpu"), "--preset", "'gpu'")
    assert_clean_error(_train(store, out, "--kl-sample", "0"), "--kl-sample", "greater than 0")
    assert_clean_error(_train(tmp_path / "no_store", out), "no_store")
    assert not out.exists()


def test_bench_train_times_the_anchored_trainer_and_a_trained_policy(store, anchor, tmp_path):
    run = tmp_path / "run"
    assert _train(store, run, "--steps", "200", "--threads", "1").returncode == 0
    proc = spiced("bench", "train", store, "--agents", "8", "--repeats", "1", "--minibatch",
                  "128", "--anchor", anchor, "--kl-sample", "0.5", "--policy", run / "latest.pt",
                  "--json")
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert (result["kl_coef"], result["kl_sample_fraction"]) == (0.075, 0.5)
    assert result["policy"].endswith("latest.pt") and result["steps_per_s"] > 0
    assert_clean_error(spiced("bench", "train", store, "--policy", tmp_path / "none.pt"),
                       "none.pt", "does not exist")


def test_bench_train_reports_rates_and_the_time_split(store, tmp_path):
    proc = spiced("bench", "train", store, "--agents", "8", "--repeats", "1", "--minibatch",
                  "128", "--json")
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["preset"] == "cpu" and result["params"] > 100_000
    assert result["steps_per_s"] > 0 and result["net_limit_steps_per_s"] > 0
    assert result["ratio_to_net_limit"] == pytest.approx(
        result["steps_per_s"] / result["net_limit_steps_per_s"])
    assert set(result["seconds_per_update"]) == {"env_s", "rollout_forward_s", "rollout_other_s",
                                                 "update_s"}
    assert sum(result["time_share"].values()) == pytest.approx(1.0)
    # Active transitions are the live share of the slot-steps (one repeat: no medians mixed).
    assert 0 < result["live_fraction"] <= 1 and result["anchor"] is None
    assert result["steps_per_s"] == pytest.approx(result["live_fraction"]
                                                  * result["slot_steps_per_s"])
    assert_clean_error(spiced("bench", "train", tmp_path / "nowhere"), "nowhere",
                       "does not exist")
    assert_clean_error(spiced("bench", "train", store, "--preset", "gpu"), "--preset", "gpu")


def test_resume_of_a_finished_run_keeps_its_summary_and_damaged_state_is_named(store, tmp_path):
    """A resume with nothing left to train keeps summary.json (does not rewrite it with
    `"final": {}`); and a damaged checkpoint or a cut history is one line naming the way out."""
    out = tmp_path / "run"
    assert _train(store, out, "--steps", "50").returncode == 0
    summary = (out / "summary.json").read_bytes()
    again = _train(store, out, "--steps", "50", "--resume")
    assert again.returncode == 0, again.stderr
    assert (out / "summary.json").read_bytes() == summary
    assert json.loads(again.stdout)["final"] == json.loads(summary)["final"] != {}

    checkpoint = (out / "latest.pt").read_bytes()
    (out / "latest.pt").write_bytes(checkpoint[: len(checkpoint) // 2])
    assert_clean_error(_train(store, out, "--steps", "100", "--resume"), "damaged",
                       "--overwrite")
    (out / "latest.pt").write_bytes(checkpoint)
    rows = (out / "history.jsonl").read_text().splitlines()
    (out / "history.jsonl").write_text("\n".join(rows[1:]) + "\n")
    assert_clean_error(_train(store, out, "--steps", "100", "--resume"), "lacks 1 of the",
                       "--overwrite")
