"""What MLflow holds after a tiny tracked `spiced train rl` run and a tracked `spiced eval`:
the artifacts (checkpoint, spec, summary, records), the git revision, dirty flag and command
line as tags, and the resolved spec (device and threads, not "auto"/None) with absolute paths
as parameters."""

from __future__ import annotations

import json
import subprocess

import pytest

from tests.cli_helpers import ROOT, spiced
from tests.sim_fixtures import write_traffic_store


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True,
                          check=True).stdout.strip()


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    """A 4-scene store, a tiny tracked PPO run on it and a tracked evaluation of its policy,
    both into one SQLite database; -> (root, MlflowClient)."""
    import logging

    import mlflow

    logging.getLogger("mlflow").setLevel(logging.WARNING)
    root = tmp_path_factory.mktemp("tracking_contents")
    write_traffic_store(root / "store", 4, "tc")
    db = root / "mlflow.db"
    train = spiced("train", "rl", root / "store", "--out", root / "run", "--preset", "cpu",
                   "--agents", "8", "--steps", "100", "--episode-steps", "30",
                   "--tracking-uri", db, "--json")
    assert train.returncode == 0, train.stderr
    evaluation = spiced("eval", root / "run" / "latest.pt", root / "store", "--split", "train",
                        "--limit", "2", "--episode-steps", "20", "--out", root / "eval",
                        "--tracking-uri", db, "--json")
    assert evaluation.returncode == 0, evaluation.stderr
    return root, mlflow.MlflowClient(tracking_uri=f"sqlite:///{db}")


def _only_run(client, experiment: str):
    runs = client.search_runs([client.get_experiment_by_name(experiment).experiment_id])
    assert len(runs) == 1
    return runs[0]


def _assert_code_tags(run, *command_words: str) -> None:
    tags = run.data.tags
    assert tags["git_revision"] == _git("rev-parse", "HEAD")
    dirty = bool(_git("status", "--porcelain", "--untracked-files=no"))
    assert tags["git_dirty"] == str(dirty).lower()
    assert tags["command"].startswith("spiced ")
    for word in command_words:
        assert word in tags["command"], (word, tags["command"])


def test_a_tracked_training_run_holds_its_artifacts_tags_and_resolved_params(tracked):
    import torch

    root, client = tracked
    run = _only_run(client, "ppo")
    assert run.info.status == "FINISHED"
    assert run.info.run_id == json.loads((root / "run" / "tracking.json").read_text())["run_id"]
    artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"latest.pt", "spec.json", "summary.json", "history.jsonl"} <= artifacts
    logged = client.download_artifacts(run.info.run_id, "summary.json", str(root / "dl"))
    assert json.loads(open(logged).read()) == json.loads((root / "run" / "summary.json")
                                                         .read_text())
    _assert_code_tags(run, "spiced train rl", str(root / "store"), "--steps 100")
    params = run.data.params
    assert params["ppo.device"] == ("cuda" if torch.cuda.is_available() else "cpu")
    # spec.json keeps what was asked (no --threads: None); MLflow what the run used.
    assert json.loads((root / "run" / "spec.json").read_text())["spec"]["torch_threads"] is None
    assert params["ppo.torch_threads"].isdigit() and int(params["ppo.torch_threads"]) >= 1
    assert params["ppo.total_steps"] == "100" and params["ppo.num_agents"] == "8"
    assert params["store"] == str((root / "store").resolve())
    assert params["out"] == str((root / "run").resolve())
    assert params["anchor"] == "none"


def test_a_tracked_evaluation_holds_its_records_summary_tags_and_params(tracked):
    root, client = tracked
    run = _only_run(client, "eval")
    assert run.info.status == "FINISHED"
    artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"episodes.parquet", "summary.json"} <= artifacts
    _assert_code_tags(run, "spiced eval", "--limit 2")
    params = run.data.params
    assert params["checkpoint"] == str((root / "run" / "latest.pt").resolve())
    assert params["store"] == str((root / "store").resolve())
    assert params["out"] == str((root / "eval").resolve())
    assert (params["threads"], params["device"], params["split"]) == ("1", "cpu", "train")
    summary = json.loads((root / "eval" / "summary.json").read_text())
    assert run.data.metrics["score"] == pytest.approx(summary["metrics"]["score"]["mean"])


def test_overwrite_replaces_a_tracked_run_by_a_fresh_untracked_one(tracked, tmp_path):
    import shutil

    root, _ = tracked
    run = tmp_path / "run"
    shutil.copytree(root / "run", run)
    old_steps = [json.loads(line)["global_step"]
                 for line in (run / "history.jsonl").read_text().splitlines()]
    assert min(old_steps) >= 100
    proc = spiced("train", "rl", root / "store", "--out", run, "--agents", "8", "--steps", "40",
                  "--episode-steps", "30", "--threads", "1", "--overwrite", "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["resumed_from_update"] is None and 40 <= summary["global_step"] < 48
    # The old run's MLflow id is gone (a later --resume must not continue that run) and the
    # history holds the new run's one update only.
    assert not (run / "tracking.json").exists()
    history = [json.loads(line) for line in (run / "history.jsonl").read_text().splitlines()]
    assert [row["global_step"] for row in history] == [summary["global_step"]]
    assert json.loads((run / "spec.json").read_text())["spec"]["total_steps"] == 40
