"""Sweeps in storage, end to end on a real Ray: a budget that fits nothing, storage that cannot
be reached, and (slow) a sweep stopped at its budget, killed with SIGKILL in the middle of a
PPO stage, its working copy deleted and resumed from storage alone in a new one, then logged
into a new MLflow database; and a two-node cluster whose nodes have their own working copies
and share no path."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sweeps.ledger import Ledger
from sweeps.storage import Storage
from tests.cli_helpers import ROOT, assert_clean_error, spiced
from tests.sweeps.test_sweeps import TINY_SCALE, _mlflow_runs

LONG_PPO_SCALE = TINY_SCALE.replace("total_steps = 256", "total_steps = 100000").replace(
    "checkpoint_every = 1", "checkpoint_every = 5")


def _status(storage: Path) -> dict:
    proc = spiced("sweep", "status", "--storage", storage, "--json")
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_a_budget_that_fits_nothing_defers_every_stage_and_says_how_to_resume(sweep_inputs,
                                                                               tmp_path):
    store, scale = sweep_inputs
    storage, work = tmp_path / "storage", tmp_path / "work"
    proc = spiced("sweep", "human-data-scaling", store, "--scale", scale, "--out", work,
                  "--storage", storage, "--num-cpus", "2", "--budget", "1s", timeout_s=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    line = proc.stdout.strip().splitlines()[-1]
    assert line.startswith("budget: 0 of 20 stages done, 20 left (~")
    assert line.endswith(f"--storage {storage} --num-cpus 2 --budget 1s")
    status = _status(storage)
    assert set(status["stages"].values()) == {"missing"}
    assert status["stored_bytes_total"] < 5_000  # the plan and the stage records only
    assert not list(storage.glob("stages/*/out/*"))


def test_unreachable_storage_is_one_line_and_writes_nothing(sweep_inputs, tmp_path):
    store, scale = sweep_inputs
    work = tmp_path / "work"
    env = {**os.environ, "AWS_ACCESS_KEY_ID": "x", "AWS_SECRET_ACCESS_KEY": "x",
           "AWS_EC2_METADATA_DISABLED": "true"}
    uri = "s3://no-bucket/p?endpoint_override=127.0.0.1:9&scheme=http&connect_timeout=2" \
          "&request_timeout=2&region=us-east-1"
    proc = subprocess.run([sys.executable, "-m", "spiced_cli", "sweep", "human-data-scaling",
                           str(store), "--scale", str(scale), "--out", str(work), "--storage",
                           uri], cwd=ROOT, capture_output=True, text=True, timeout=300, env=env)
    assert_clean_error(proc, "no-bucket")
    assert not work.exists() or not any(p for p in work.rglob("*") if ".stores" not in p.parts)


def _wait_for(condition, timeout_s: float, what: str, driver=None) -> None:
    deadline = time.time() + timeout_s
    while not condition():
        assert driver is None or driver.poll() is None, f"the driver ended before {what}"
        assert time.time() < deadline, f"timed out waiting for {what}"
        time.sleep(0.5)


def _ppo_published(storage: Path, key: str) -> bool:
    return (storage / "stages" / key / "out" / "run" / "latest.pt").exists()


@pytest.mark.slow  # several minutes: a budget stop, a SIGKILL mid-PPO and two resumes
def test_a_sweep_survives_its_budget_a_kill_and_the_loss_of_its_working_copy(sweep_inputs,
                                                                              tmp_path):
    store, _ = sweep_inputs
    scale = tmp_path / "long.toml"
    scale.write_text(LONG_PPO_SCALE)
    storage = tmp_path / "storage"
    base = ["sweep", "human-data-scaling", str(store), "--scale", str(scale), "--storage",
            str(storage), "--num-cpus", "2"]
    # 1. A budget: the lambda 0 PPO stage starts (its estimate fits), is stopped at the
    #    budget with its state published, and the driver exits 0 with the resume line.
    first = spiced(*base, "--out", tmp_path / "work-1", "--budget", "60s", timeout_s=600)
    assert first.returncode == 0, first.stderr[-2000:]
    assert "resume with: spiced sweep" in first.stdout
    plan = Ledger(tmp_path / "w", Storage(storage)).require_plan()
    ppo = {k for k, n in plan.stages.items() if n.kind == "ppo"}
    assert any(_ppo_published(storage, k) for k in ppo)
    # 2. Resume in a second working copy, SIGKILL the driver and its workers in the middle of
    #    a PPO stage once it has published newer state, and delete that working copy.
    args = [sys.executable, "-m", "spiced_cli", *base, "--out", str(tmp_path / "work-2")]
    driver = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        stamp = {k: (storage / "stages" / k / "out" / "run" / "latest.pt").stat().st_mtime
                 for k in ppo if _ppo_published(storage, k)}
        _wait_for(lambda: any((storage / "stages" / k / "out" / "run" / "latest.pt").exists()
                              and (storage / "stages" / k / "out" / "run" / "latest.pt"
                                   ).stat().st_mtime > stamp.get(k, 0) for k in ppo),
                  400, "a PPO stage to publish newer state", driver)
    finally:
        os.killpg(driver.pid, signal.SIGKILL)  # the driver and the Ray workers it started
        driver.wait(timeout=60)
    # The private Ray the driver started shares its fate (never `ray stop`: it would stop every
    # Ray of this machine's user, other sweeps' too).
    done_before = {p.parent.name: json.loads(p.read_text())["finished_at"]
                   for p in storage.glob("stages/*/done.json")}
    published = {k for k in ppo if k not in done_before and _ppo_published(storage, k)}
    assert published
    shutil.rmtree(tmp_path / "work-1")
    shutil.rmtree(tmp_path / "work-2")
    # 3. Resume from storage alone in a new working copy: the dead lock is taken over (same
    #    host, pid gone), every stage ends done, and none that was done is run again.
    third = spiced(*base, "--out", tmp_path / "work-3", "--json", timeout_s=900)
    assert third.returncode == 0, third.stderr[-2000:]
    status = _status(storage)
    assert set(status["stages"].values()) == {"done"}, status["stages"]
    for key, finished in done_before.items():
        assert json.loads((storage / "stages" / key / "done.json").read_text())[
            "finished_at"] == finished, key
    resumed = [json.loads((storage / "stages" / k / "done.json").read_text())["metrics"]
               for k in published]  # continued from storage, not from the start
    assert all((m.get("resumed_from_update") or 0) > 0 for m in resumed), resumed
    assert all(size <= 1_000_000 for k, size in status["stored_bytes"].items()
               if plan.stages[k].kind == "ppo")
    # 4. MLflow as a view of storage: a new database gets one parent and a child per stage.
    db = tmp_path / "view.db"
    for expected in (len(plan.stages), 0):
        proc = spiced("sweep", "log", "--storage", storage, "--tracking-uri", db, "--json")
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert json.loads(proc.stdout)["logged"] == expected
    runs = _mlflow_runs(db)
    parents = [r for r in runs if r.data.tags.get("spiced.role") == "sweep"]
    assert len(parents) == 1
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId")
                == parents[0].info.run_id]
    assert sorted(r.data.tags["spiced.stage_key"] for r in children) == sorted(plan.stages)


@pytest.mark.slow  # a two-node cluster runs 20 stages
def test_two_nodes_with_their_own_working_copies_and_no_shared_path(sweep_inputs, tmp_path):
    from ray.cluster_utils import Cluster

    store, scale = sweep_inputs
    storage = tmp_path / "storage"
    nodes = [tmp_path / "node-a", tmp_path / "node-b"]
    cluster = Cluster(initialize_head=True, head_node_args={
        "num_cpus": 1, "env_vars": {"SPICED_WORK_DIR": str(nodes[0])}})
    try:
        cluster.add_node(num_cpus=1, env_vars={"SPICED_WORK_DIR": str(nodes[1])})
        cluster.wait_for_nodes()
        proc = spiced("sweep", "human-data-scaling", store, "--scale", scale, "--out",
                      tmp_path / "driver", "--storage", storage, "--address", cluster.address,
                      "--json", timeout_s=900)
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert json.loads(proc.stdout)["ran"] == 20
    finally:
        cluster.shutdown()
    assert set(_status(storage)["stages"].values()) == {"done"}
    ran_in = {folder.name for folder in nodes if list(folder.glob("stages/*/log.txt"))}
    assert ran_in == {"node-a", "node-b"}
    assert not (tmp_path / "driver" / "stages").exists()  # the driver ran no stage
