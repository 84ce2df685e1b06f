"""Sweeps: grid expansion, stage keys, ledger status, plan checks (pure), then real Ray runs of a
tiny sweep: end to end with MLflow, rerun, resume after SIGKILL and SIGTERM of the driver, a
two-node cluster through --address, and bad input."""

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

from experiments.pipeline.specs import SpecError
from experiments.stages import BCStage, DemosStage, EvalStage, PPOStage, stage_key
from sim.data.store import split_of
from sweeps.driver import SweepRequest, plan_sweep
from sweeps.grids import Plan
from sweeps.ledger import Ledger, SweepError, file_digest
from sweeps.paper import SCALES
from sweeps.plans import build_plan
from tests.cli_helpers import ROOT, assert_clean_error, spiced, tree_digest
from tests.sim.data.test_interactive import crossing_scene
from tests.sim_fixtures import traffic_scene

TINY_SCALE = """
name = "tiny"
anchor_minutes = [0.6]
reference_minutes = 0.6
map_train_scenarios = [2]
eval_limit = 2
eval_rollouts = 1
interactive_top = 6
realism_limit = 1
realism_rollouts = 2
co_player_shares = [0.0, 0.5]
[bc]
max_epochs = 1
patience = 1
batch_size = 256
width = 8
hidden = 16
[ppo]
total_steps = 256
num_agents = 8
horizon = 16
minibatch_size = 128
checkpoint_every = 1
"""


def _plan(grid: str, seeds: int = 2, scale: str = "smoke") -> Plan:
    return build_plan(grid, SCALES[scale], range(seeds), "/data/store", "digest-0")


# ------------------------------------------------------------------------------- pure


def test_human_data_grid_names_counts_and_shared_anchors():
    plan = _plan("human-data-scaling")
    names = [c.name for c in plan.cells]
    assert len(names) == 10 and len(set(names)) == 10
    assert "human-data/anchor=2m/kl=0.075/seed=1" in names
    assert "human-data/anchor=none/kl=0/seed=0" in names
    kinds = [n.kind for n in plan.stages.values()]
    # 4 demonstration sets shared by both seeds, each fitted by a BC anchor of each seed (and
    # evaluated closed-loop); 10 PPO runs, each evaluated in three modes, in human-replay and
    # IDM on the interactive subset (one, shared) and for realism; two inferred-expert replays
    # (discrete, continuous) per store.
    assert kinds.count("demos") == 4 and kinds.count("bc") == 8
    assert kinds.count("ppo") == 10 and kinds.count("eval") == 8 + 30 + 2 * 10 + 2
    assert kinds.count("interactive") == 1 and kinds.count("realism") == 10
    a = next(c for c in plan.cells if c.name == "human-data/anchor=2m/kl=0.075/seed=0")
    b = next(c for c in plan.cells if c.name == "human-data/anchor=2m/kl=0.075/seed=1")
    assert a.stages["demos"] == b.stages["demos"] and a.stages["bc"] != b.stages["bc"]
    assert [plan.stages[c.stages["bc"]].spec.bc.seed for c in (a, b)] == [0, 1]
    baseline = next(c for c in plan.cells if c.name == "human-data/anchor=none/kl=0/seed=0")
    assert "bc" not in baseline.stages and set(baseline.stages) == {
        "ppo", "eval/self-play", "eval/human-replay", "eval/idm", "interactive",
        "eval/human-replay/interactive", "eval/idm/interactive", "eval/expert-discrete",
        "eval/expert-continuous", "eval/realism"}
    order = plan.order()
    for key, node in plan.stages.items():
        assert all(order.index(dep) < order.index(key) for dep in node.inputs.values())


def test_small_scale_trains_150_step_episodes_and_shares_the_1000_map_cells():
    hd, maps = _plan("human-data-scaling", 3, "small"), _plan("map-scaling", 3, "small")
    ppo = [n.spec.ppo for n in hd.stages.values() if n.kind == "ppo"]
    assert len(ppo) == 12 and {p.episode_steps for p in ppo} == {150}
    assert {p.train_scenarios for p in ppo} == {1000} and {p.seed for p in ppo} == {0, 1, 2}
    self_play = {n.spec.episode_steps for n in hd.stages.values()
                 if n.kind == "eval" and n.spec.mode == "self-play"}
    assert self_play == {150}
    # The human-data grid's lambda 0 and 30-minute cells are the map grid's 1000-scenario ones.
    shared = {k for k, n in hd.stages.items() if n.kind == "ppo"} & {
        k for k, n in maps.stages.items() if n.kind == "ppo"}
    assert len(shared) == 2 * 3


def test_other_grids_and_stages_shared_across_grids():
    kl = _plan("kl-coef", seeds=1)
    assert [c.name for c in kl.cells] == [
        "kl/kl=0/anchor=none/seed=0", "kl/kl=0.01/anchor=4m/seed=0",
        "kl/kl=0.025/anchor=4m/seed=0", "kl/kl=0.075/anchor=4m/seed=0",
        "kl/kl=0.2/anchor=4m/seed=0"]
    assert [n.kind for n in kl.stages.values()].count("bc") == 1
    maps = _plan("map-scaling", seeds=1)
    assert len(maps.cells) == 6
    assert {n.spec.ppo.train_scenarios for n in maps.stages.values() if n.kind == "ppo"} == {
        4, 16, 64}
    single = _plan("single-vs-multi", seeds=1)
    human_replay = [n.spec.ppo for n in single.stages.values()
                    if n.kind == "ppo" and n.spec.ppo.co_players == "human-replay"]
    assert len(human_replay) == 2 and all(p.episode_steps == 90 for p in human_replay)
    # The same work is the same stage whichever grid asks for it.
    hd = _plan("human-data-scaling", seeds=1)
    baseline = {c.name: c for c in hd.cells}["human-data/anchor=none/kl=0/seed=0"]
    assert baseline.stages["ppo"] == {c.name: c for c in kl.cells}[
        "kl/kl=0/anchor=none/seed=0"].stages["ppo"]
    assert baseline.stages["ppo"] == {c.name: c for c in single.cells}[
        "agents/co-players=self-play/kl=0/seed=0"].stages["ppo"]


def test_paper_scale_has_the_papers_numbers():
    plan = _plan("human-data-scaling", seeds=1, scale="paper")
    ppo = next(n.spec.ppo for n in plan.stages.values() if n.kind == "ppo")
    assert ppo.total_steps == 20_000_000_000 and ppo.batch_size == 524_288
    assert ppo.network == "paper" and ppo.kl_coef in (0.0, 0.075)
    assert sorted(n.spec.minutes for n in plan.stages.values() if n.kind == "demos") == [
        10, 30, 180, 1800]
    assert {n.spec.limit for n in plan.stages.values() if n.kind == "eval"} == {10000}


def test_stage_keys_are_stable_and_change_with_any_input():
    ppo = PPOStage(ppo=SCALES["smoke"].ppo)
    key = stage_key(ppo, {"anchor": "a" * 16}, "store-1")
    assert key == stage_key(PPOStage(ppo=SCALES["smoke"].ppo.model_copy()), {"anchor": "a" * 16},
                            "store-1")
    changed = {stage_key(ppo, {"anchor": "b" * 16}, "store-1"),
               stage_key(ppo, {"anchor": "a" * 16}, "store-2"),
               stage_key(ppo, {}, "store-1")}
    for field, value in (("kl_coef", 0.2), ("seed", 7), ("total_steps", 9999),
                         ("episode_steps", 150), ("train_scenarios", 3), ("entropy_coef", 0.0)):
        changed.add(stage_key(PPOStage(ppo=ppo.ppo.model_copy(update={field: value})),
                              {"anchor": "a" * 16}, "store-1"))
    assert key not in changed and len(changed) == 9
    # BC reads no store: its key follows its demonstrations' key, not the store digest.
    bc = BCStage(bc=SCALES["smoke"].bc)
    assert stage_key(bc, {"demos": "d" * 16}, "s1") == stage_key(bc, {"demos": "d" * 16}, "s2")
    assert stage_key(DemosStage(minutes=10), {}, "s1") != stage_key(DemosStage(minutes=30), {},
                                                                     "s1")
    with pytest.raises(SpecError, match="cannot take inputs"):
        stage_key(EvalStage(mode="idm"), {"demos": "x"}, "s1")


def test_ledger_status_done_stale_failed_partial(tmp_path):
    plan = _plan("human-data-scaling", seeds=1)
    ledger = Ledger(tmp_path / "sweep")
    ledger.save_plan(plan)
    node = next(n for n in plan.stages.values() if n.kind == "bc")
    assert ledger.status(node.key) == "missing"
    out = ledger.prepare(node)
    (out / "anchor.pt").write_bytes(b"weights")
    assert ledger.status(node.key) == "partial"
    ledger.mark_done(node, {"val": 1.0}, 1.5, {"git_revision": "abc"})
    assert ledger.status(node.key) == "done"
    (out / "anchor.pt").write_bytes(b"weightz")  # same size, other bytes
    assert ledger.status(node.key) == "stale"
    (out / "anchor.pt").unlink()
    assert ledger.status(node.key) == "stale"
    ledger.prepare(node)
    ledger.mark_failed(node, "RuntimeError: boom")
    assert ledger.status(node.key) == "failed"
    assert Ledger(tmp_path / "sweep").load_plan().to_json() == plan.to_json()


def test_plans_extend_but_not_across_stores_or_scales():
    a = _plan("human-data-scaling", seeds=1)
    more = a.merged(_plan("human-data-scaling", seeds=2))
    assert len(more.cells) == 10 and len(more.stages) == len(_plan("human-data-scaling").stages)
    both = a.merged(_plan("kl-coef", seeds=1))
    assert both.grids == ["human-data-scaling", "kl-coef"]
    with pytest.raises(SpecError, match="different scenario store"):
        a.merged(build_plan("kl-coef", SCALES["smoke"], [0], "/x", "digest-1"))
    with pytest.raises(SpecError, match="holds scale 'smoke'"):
        a.merged(_plan("kl-coef", seeds=1, scale="small"))


# ------------------------------------------------------------------------------- on Ray


def _scenes_with_crossings(fractions: tuple[float, float, float]) -> list:
    """Straight-road traffic plus crossing scenes in both splits (the interactive subset's)."""
    scenes = [traffic_scene(seed=k, scenario_id=f"sw-{k:02d}") for k in range(12)]
    ids = [f"cross-{k:02d}" for k in range(40)]
    for split in ("train", "test"):
        chosen = [i for i in ids if split_of(i, fractions) == split][:3]
        scenes += [crossing_scene(scenario_id=i) for i in chosen]
    return scenes


def _sweep(store, scale, out, *args, timeout_s=400):
    return spiced("sweep", "human-data-scaling", store, "--scale", scale, "--out", out,
                  "--num-cpus", "2", "--json", *args, timeout_s=timeout_s)


def _mlflow_runs(db: Path) -> list:
    import mlflow

    client = mlflow.MlflowClient(f"sqlite:///{db}")
    experiment = client.get_experiment_by_name("sweeps")
    return client.search_runs([experiment.experiment_id]) if experiment else []


def _finals(sweep_dir: Path) -> dict:
    plan = Ledger(sweep_dir).load_plan()
    return {k: json.loads((sweep_dir / "stages" / k / "done.json").read_text())["metrics"]
            for k, n in plan.stages.items() if n.kind in ("eval", "ppo")}


def test_tiny_sweep_runs_every_stage_and_tracks_parent_and_children(finished_sweep):
    out, db, summary = finished_sweep
    plan = Ledger(out).load_plan()
    # 16 stages, plus IDM on the interactive subset (one per cell, two cells) and two
    # inferred-expert replays.
    assert summary["ran"] == len(plan.stages) == 20 and summary["failed"] == 0
    assert all(Ledger(out).status(k) == "done" for k in plan.stages)
    episodes = out / "stages" / plan.cells[0].stages["eval/idm"] / "out" / "eval"
    import pandas as pd

    assert len(pd.read_parquet(episodes / "episodes.parquet")) > 0
    runs = _mlflow_runs(db)
    parents = [r for r in runs if r.data.tags.get("spiced.role") == "sweep"]
    assert len(parents) == 1 and parents[0].info.status == "FINISHED"
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId")
                == parents[0].info.run_id]
    assert sorted(r.data.tags["spiced.stage_key"] for r in children) == sorted(plan.stages)
    ppo = next(r for r in children if r.data.tags["spiced.kind"] == "ppo")
    assert ppo.data.params["spec.ppo.total_steps"] == "256"
    assert ppo.data.metrics["global_step"] >= 256


def test_rerun_skips_everything_and_logs_no_run(finished_sweep, sweep_inputs):
    out, db, _ = finished_sweep
    store, scale = sweep_inputs
    before = len(_mlflow_runs(db))
    proc = _sweep(store, scale, out, "--tracking-uri", db)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads(proc.stdout)
    assert summary["ran"] == 0 and summary["already_done"] == 20
    assert len(_mlflow_runs(db)) == before


@pytest.mark.slow  # 100 s; the default suite keeps the SIGINT-from-a-script resume test
def test_killed_driver_resumes_to_the_same_results(finished_sweep, sweep_inputs, tmp_path):
    store, scale = sweep_inputs
    out, db = tmp_path / "sweep", tmp_path / "mlflow.db"
    args = [sys.executable, "-m", "spiced_cli", "sweep", "human-data-scaling", str(store),
            "--scale", str(scale), "--out", str(out), "--num-cpus", "2", "--tracking-uri",
            str(db), "--json"]
    for done_before_kill, sig in ((1, signal.SIGKILL), (4, signal.SIGTERM)):
        driver = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)
        deadline = time.time() + 300
        while len(list(out.glob("stages/*/done.json"))) < done_before_kill:
            assert driver.poll() is None and time.time() < deadline
            time.sleep(0.2)
        os.kill(driver.pid, sig)
        code = driver.wait(timeout=120)
        if sig == signal.SIGTERM:  # stopped as Ctrl-C stops it, parent run closed KILLED
            assert code == 130
            assert {r.info.status for r in _mlflow_runs(db)
                    if "spiced.stage_key" not in r.data.tags} == {"KILLED"}
    proc = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stderr[-2000:]
    plan = Ledger(out).load_plan()
    assert all(Ledger(out).status(k) == "done" for k in plan.stages)
    children = [r for r in _mlflow_runs(db) if "spiced.stage_key" in r.data.tags]
    assert sorted(r.data.tags["spiced.stage_key"] for r in children) == sorted(plan.stages)
    assert all(r.info.status == "FINISHED" for r in _mlflow_runs(db))
    reference, resumed = _finals(finished_sweep[0]), _finals(out)
    for key in reference:
        if plan.stages[key].kind == "eval":
            # The same episodes; torch's KL may differ in the last bits when the stage ran with
            # another thread count (stages are scheduled differently after a kill).
            assert _close(resumed[key]["metrics"], reference[key]["metrics"]), key


def _close(a, b, rel: float = 1e-6) -> bool:
    """Nested dicts equal, numbers to a relative tolerance."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k], rel) for k in a)
    if isinstance(a, float) or isinstance(b, float):
        return a == pytest.approx(b, rel=rel, abs=1e-12, nan_ok=True)
    return a == b


def test_two_node_cluster_runs_a_sweep_through_address(finished_sweep, sweep_inputs, tmp_path):
    """A sweep through --address runs its stages on both nodes of a real two-node cluster. The
    evaluations of a copy of the finished sweep are taken back (their done records removed), so
    the cluster runs those independent stages, one CPU each, and needs both nodes to hold two."""
    from ray.cluster_utils import Cluster

    store, scale = sweep_inputs
    out = _copy_sweep(finished_sweep[0], tmp_path / "sweep")
    plan = Ledger(out).load_plan()
    evals = sorted(k for k, n in plan.stages.items() if n.kind == "eval")
    for key in evals:
        (out / "stages" / key / "done.json").unlink()
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    try:
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        proc = spiced("sweep", "human-data-scaling", store, "--scale", scale, "--out", out,
                      "--address", cluster.address, "--json", timeout_s=400)
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert json.loads(proc.stdout)["ran"] == len(evals) >= 8
        nodes = {json.loads((out / "stages" / k / "done.json").read_text())["ray_node"]
                 for k in evals}
        assert len(nodes) == 2  # both nodes ran stages
    finally:
        cluster.shutdown()


def test_bad_input_is_one_line_and_marks_nothing_done(sweep_inputs, tmp_path):
    store, scale = sweep_inputs
    out = tmp_path / "sweep"
    assert_clean_error(spiced("sweep", "no-such-grid", store, "--out", out), "no-such-grid")
    assert_clean_error(spiced("sweep", "human-data-scaling", tmp_path / "nope", "--out", out),
                       "does not exist")
    assert_clean_error(spiced("sweep", "human-data-scaling", store, "--out", out),
                       "training scenarios with an SDC", "--allow-short")
    assert_clean_error(spiced("sweep", "human-data-scaling", store, "--scale", scale, "--out",
                              out, "--address", "127.0.0.1:9"), "cannot reach", "127.0.0.1:9")
    assert not list(out.glob("stages/*/done.json"))
    other = tmp_path / "other"
    proc = spiced("sweep", "kl-coef", store, "--scale", scale, "--out", other, "--plan")
    assert proc.returncode == 0, proc.stderr
    (other / "sweep.json").parent.mkdir(exist_ok=True)

    plan, ledger, _ = plan_sweep(SweepRequest("kl-coef", store, str(scale), 1, other))
    ledger.save_plan(plan)
    before = tree_digest(other)
    assert_clean_error(spiced("sweep", "human-data-scaling", store, "--scale", scale, "--out",
                              other), "holds a sweep of kl-coef", "--add")
    assert tree_digest(other) == before


# ---------------------------------------------------------------------- faults of the ledger


def _copy_sweep(source: Path, dest: Path) -> Path:
    import shutil

    shutil.copytree(source, dest)
    return dest


def test_a_bad_scale_file_leaves_the_sweep_directory_as_it_was(finished_sweep, sweep_inputs,
                                                              tmp_path):
    """Fault 1's repro: a negative kl_coefs value in a copy of the directory's own scale."""
    store, _ = sweep_inputs
    sweep = _copy_sweep(finished_sweep[0], tmp_path / "x-sweep")
    before = tree_digest(sweep)
    recorded = json.loads((sweep / "sweep.json").read_text())["scale_spec"]
    neg = tmp_path / "neg.json"
    neg.write_text(json.dumps({**recorded, "kl_coefs": [0.0, -0.5]}))
    assert_clean_error(spiced("sweep", "kl-coef", store, "--scale", neg, "--out", sweep,
                              "--add"), "kl_coefs", str(neg))
    other = tmp_path / "other.json"
    other.write_text(json.dumps({**recorded, "name": "renamed", "kl_coefs": [0.0, 0.5],
                                 "eval_rollouts": 3}))
    assert_clean_error(spiced("sweep", "kl-coef", store, "--scale", other, "--out", sweep,
                              "--add", "--plan"), "kl_coefs", "eval_rollouts", "other values")
    assert tree_digest(sweep) == before
    status = spiced("sweep", "status", sweep, "--json")
    assert status.returncode == 0, status.stderr
    assert set(json.loads(status.stdout)["stages"].values()) == {"done"}


def test_failed_start_writes_nothing(sweep_inputs, tmp_path):
    """An unreachable tracking URI or cluster: one line, and no sweep.json claims --out."""
    store, scale = sweep_inputs
    out = tmp_path / "sweep"
    assert_clean_error(_sweep(store, scale, out, "--tracking-uri", "http://127.0.0.1:9"),
                       "127.0.0.1:9")
    assert_clean_error(_sweep(store, scale, out, "--address", "127.0.0.1:9"), "cannot reach")
    assert not out.exists()


def _dead_pid() -> int:
    proc = subprocess.Popen(["true"])
    proc.wait()
    return proc.pid


def test_one_driver_per_directory_and_interrupts_from_a_script(sweep_inputs, finished_sweep,
                                                                tmp_path):
    """Two real drivers on one directory: the second is refused naming the first. The first
    was started as a script's background job starts it (SIGINT ignored) in its own process
    group; SIGINT to that group cancels it with one line saying how to resume. A stale lock
    (a dead pid of this host) is taken over, saying so."""
    import socket

    store, scale = sweep_inputs
    out = tmp_path / "sweep"
    args = [sys.executable, "-m", "spiced_cli", "sweep", "human-data-scaling", str(store),
            "--scale", str(scale), "--out", str(out), "--num-cpus", "2"]
    first = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, start_new_session=True,
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    deadline = time.time() + 300
    while not list(out.glob("stages/*/progress.json")):
        assert first.poll() is None and time.time() < deadline, first.communicate()
        time.sleep(0.2)
    lock = json.loads((out / "driver.lock").read_text())
    assert lock["pid"] == first.pid and lock["host"] == socket.gethostname()
    assert_clean_error(spiced("sweep", "human-data-scaling", store, "--scale", scale, "--out",
                              out, "--num-cpus", "2"),
                       "being run by another driver", f"pid {first.pid}")
    os.killpg(first.pid, signal.SIGINT)
    _, stderr = first.communicate(timeout=120)
    assert first.returncode == 130, stderr
    resume = [line for line in stderr.splitlines() if "resume with" in line]
    assert len(resume) == 1 and f"--out {out}" in resume[0], stderr
    assert "Traceback" not in stderr
    assert not (out / "driver.lock").exists()
    assert not list(out.glob("stages/*/failed.json"))  # cancelled, not failed

    done = _copy_sweep(finished_sweep[0], tmp_path / "done")
    dead = _dead_pid()
    (done / "driver.lock").write_text(json.dumps({"pid": dead, "host": socket.gethostname()}))
    proc = spiced("sweep", "human-data-scaling", store, "--scale", scale, "--out", done,
                  "--json")
    assert proc.returncode == 0, proc.stderr
    assert f"taking over the lock of pid {dead}" in proc.stderr
    assert not (done / "driver.lock").exists()
    (done / "driver.lock").write_text(json.dumps({"pid": 1, "host": "elsewhere"}))
    with pytest.raises(SweepError, match="pid 1 on elsewhere"), Ledger(done).driver_lock("x"):
        pass


def test_damaged_ppo_stages_recover_and_mlflow_follows_the_ledger(finished_sweep,
                                                                   sweep_inputs, tmp_path):
    """Faults 2-4: a PPO stage whose latest.pt is cut restarts from scratch once (saying so in
    its log and summary); a stale finished PPO stage reruns keeping its final metrics; each
    rerun stage gets a new MLflow child and its old one is tagged superseded; run names are
    unique per stage."""
    store, scale = sweep_inputs
    sweep = _copy_sweep(finished_sweep[0], tmp_path / "sweep")
    db = tmp_path / "mlflow.db"
    first = _sweep(store, scale, sweep, "--tracking-uri", db)
    assert first.returncode == 0, first.stderr
    plan = Ledger(sweep).load_plan()
    cut, stale = sorted(k for k, n in plan.stages.items() if n.kind == "ppo")
    run_of = {k: sweep / "stages" / k / "out" / "run" for k in (cut, stale)}
    final = json.loads((run_of[stale] / "summary.json").read_text())["final"]
    before = {k: json.loads((sweep / "stages" / k / "done.json").read_text())["outputs"][
        "run/latest.pt"] for k in (cut, stale)}
    checkpoint = (run_of[cut] / "latest.pt").read_bytes()
    (run_of[cut] / "latest.pt").write_bytes(checkpoint[: len(checkpoint) // 3])
    (run_of[stale] / "summary.json").write_text(
        (run_of[stale] / "summary.json").read_text() + "\n")
    edited = (run_of[stale] / "summary.json").read_bytes()
    assert {Ledger(sweep).status(k) for k in (cut, stale)} == {"stale"}

    again = _sweep(store, scale, sweep, "--tracking-uri", db)
    assert again.returncode == 0, again.stderr
    summary = json.loads(again.stdout)
    # The cut stage trained again from scratch. Its evaluations read its checkpoint: they ran
    # again in the same run if the retrained checkpoint differs, and are kept if training
    # reproduced it bit for bit (deterministic on one CPU). The other's checkpoint is the one
    # its evaluations read: kept.
    fed = {k for k, n in plan.stages.items() if cut in n.inputs.values()}
    retrained = json.loads((sweep / "stages" / cut / "done.json").read_text())["outputs"][
        "run/latest.pt"] != before[cut]
    assert fed and summary["ran"] == 2 + len(fed) * retrained == summary["mlflow_runs_logged"]
    cut_done = json.loads((sweep / "stages" / cut / "done.json").read_text())["metrics"]
    assert "latest.pt" in cut_done["restarted_from_scratch"]
    assert "restarting from scratch" in (sweep / "stages" / cut / "log.txt").read_text()
    assert cut_done["final"] and cut_done["resumed_from_update"] is None
    stale_done = json.loads((sweep / "stages" / stale / "done.json").read_text())["metrics"]
    assert stale_done["final"] == final != {}
    assert (run_of[stale] / "summary.json").read_bytes() == edited

    children = [r for r in _mlflow_runs(db) if "spiced.stage_key" in r.data.tags]
    current = [r for r in children if r.data.tags.get("spiced.superseded") != "true"]
    assert sorted(r.data.tags["spiced.stage_key"] for r in current) == sorted(plan.stages)
    superseded = [r for r in children if r.data.tags.get("spiced.superseded") == "true"]
    assert sorted(r.data.tags["spiced.stage_key"] for r in superseded) == sorted(
        [cut, stale, *(fed if retrained else ())])
    names = [r.info.run_name for r in current]
    assert len(set(names)) == len(names)
    assert any(n.startswith("eval/human-replay:human-data/") for n in names)
    assert all(r.info.status == "FINISHED" for r in children)

    # A policy trained again elsewhere with other bytes (here: the other PPO stage's weights
    # put in its place, its done record written to match, as another machine's run would):
    # every stage that read it is stale, and the next run reruns exactly those.
    shutil.copy(run_of[stale] / "latest.pt", run_of[cut] / "latest.pt")
    record = json.loads((sweep / "stages" / cut / "done.json").read_text())
    record["outputs"]["run/latest.pt"] = file_digest(run_of[cut] / "latest.pt")
    record["sizes"]["run/latest.pt"] = (run_of[cut] / "latest.pt").stat().st_size
    (sweep / "stages" / cut / "done.json").write_text(json.dumps(record))
    assert {Ledger(sweep).state(k)[1] for k in fed} == {f"input {cut} (policy) changed"}
    third = _sweep(store, scale, sweep)
    assert third.returncode == 0, third.stderr
    assert json.loads(third.stdout)["ran"] == len(fed)
    assert all(Ledger(sweep).status(k) == "done" for k in plan.stages)


@pytest.mark.slow
def test_a_stage_whose_worker_is_killed_is_retried(finished_sweep, sweep_inputs, tmp_path):
    """A worker that dies for a system reason (here SIGKILL, as the OOM killer sends) is
    retried up to --max-retries (default 1): the stage runs a second time and finishes; with
    --max-retries 0 it fails, naming the worker's death."""
    store, scale = sweep_inputs
    sweep = _copy_sweep(finished_sweep[0], tmp_path / "sweep")
    plan = Ledger(sweep).load_plan()
    ppo = sorted(k for k, n in plan.stages.items() if n.kind == "ppo")[0]
    log = sweep / "stages" / ppo / "log.txt"
    proc = _kill_first_worker(store, scale, sweep, ppo)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["ran"] == 1 and summary["failed"] == 0
    assert log.read_text().count("== stage") == 2
    assert Ledger(sweep).status(ppo) == "done"
    proc = _kill_first_worker(store, scale, sweep, ppo, "--max-retries", "0")
    assert proc.returncode == 1 and json.loads(proc.stdout)["failed"] == 1
    assert log.read_text().count("== stage") == 1
    assert "died" in Ledger(sweep).failure(ppo)["error"]


def _kill_first_worker(store, scale, sweep: Path, ppo: str, *args: str):
    """Run the sweep with the PPO stage trained afresh; SIGKILL its first worker."""
    import re
    import shutil

    shutil.rmtree(sweep / "stages" / ppo, ignore_errors=True)  # trains afresh: time to kill it
    log = sweep / "stages" / ppo / "log.txt"
    driver = subprocess.Popen([sys.executable, "-m", "spiced_cli", "sweep",
                               "human-data-scaling", str(store), "--scale", str(scale),
                               "--out", str(sweep), "--num-cpus", "2", "--json", *args],
                              cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True)
    deadline = time.time() + 300
    while not (log.exists() and re.search(r"pid (\d+)", log.read_text())):
        assert driver.poll() is None and time.time() < deadline, driver.communicate()
        time.sleep(0.1)
    os.kill(int(re.search(r"pid (\d+)", log.read_text()).group(1)), signal.SIGKILL)
    stdout, stderr = driver.communicate(timeout=400)
    return subprocess.CompletedProcess(driver.args, driver.returncode, stdout, stderr)
