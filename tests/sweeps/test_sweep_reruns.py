"""`spiced sweep --rerun KIND` and a bumped `code_version` on a real local Ray, from copies of
the session's finished tiny sweep (the pure checks are in tests/sweeps/test_sweep_keys.py)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sweeps.ledger import Ledger
from sweeps.rerun import RERUN_FILE, covered
from tests.cli_helpers import ROOT, spiced
from tests.sweeps.test_sweeps import _mlflow_runs, _sweep


def _records(sweep_dir: Path) -> dict[str, str]:
    return {p.parent.name: p.read_text() for p in sweep_dir.glob("stages/*/done.json")}


def _copy_of_finished(finished_sweep, tmp_path) -> tuple[Path, Path]:
    """A copy of the finished sweep and of its MLflow database, its parent run moved with it
    (the parent is found by the sweep directory's path)."""
    import shutil

    import mlflow

    out, db, _ = finished_sweep
    shutil.copytree(out, tmp_path / "sweep")
    shutil.copy(db, tmp_path / "mlflow.db")
    client = mlflow.MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    for run in _mlflow_runs(tmp_path / "mlflow.db"):
        if run.data.tags.get("spiced.role") == "sweep":
            client.set_tag(run.info.run_id, "spiced.sweep_dir", str(tmp_path / "sweep"))
    return tmp_path / "sweep", tmp_path / "mlflow.db"


def _sweep_with_code(prelude: str, store, scale, out, *args, timeout_s=400):
    """`spiced sweep` in a driver where `prelude` ran first (a commit that bumps a code
    version, simulated in the driver only: workers run the specs the driver planned, and the
    version is in the spec)."""
    code = f"{prelude}; from spiced_cli.app import main; main()"
    argv = [sys.executable, "-c", code, "sweep", "human-data-scaling", str(store), "--scale",
            str(scale), "--out", str(out), "--num-cpus", "2", "--json", *map(str, args)]
    return subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s)


def test_rerun_kind_and_bumped_code_version_rerun_once_and_the_rest_stays_done(
        finished_sweep, sweep_inputs, tmp_path):
    """One run with `--rerun interactive` (the subset and its evaluations) and the realism
    code version bumped: those stages run, the other 13 stay done; a second run reruns
    nothing; each rerun stage gets a second MLflow child run."""
    store, scale = sweep_inputs
    out, db = _copy_of_finished(finished_sweep, tmp_path)
    old = Ledger(out).load_plan()
    rerun = covered(old, "interactive")
    assert [old.stages[k].kind for k in rerun] == ["interactive"] + ["eval"] * 4
    realism = [k for k, n in old.stages.items() if n.kind == "realism"]
    before = _records(out)

    preview = spiced("sweep", "human-data-scaling", store, "--scale", scale, "--out", out,
                     "--plan", "--json", "--rerun", "interactive")
    assert preview.returncode == 0, preview.stderr[-2000:]
    assert {k for k, s in json.loads(preview.stdout)["status"].items() if s == "rerun"} == set(
        rerun)
    assert _records(out) == before  # --plan writes nothing

    bump = "import experiments.stages as s; s.CODE_VERSIONS['realism'] += 1"
    proc = _sweep_with_code(bump, store, scale, out, "--rerun", "interactive",
                            "--tracking-uri", db)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout)
    assert len(realism) == 2
    assert summary["ran"] == len(rerun) + len(realism) and summary["already_done"] == 13
    new = Ledger(out).load_plan()
    for old_cell, new_cell in zip(old.cells, new.cells, strict=True):
        for role, key in old_cell.stages.items():
            rekeyed = new_cell.stages[role] != key
            assert rekeyed == (old.stages[key].kind == "realism"), (old_cell.name, role)
    assert {n.spec.code_version for n in new.stages.values() if n.kind == "realism"} == {2}
    after = _records(out)
    assert all(after[k] != before[k] for k in rerun)
    assert all(after[k] == v for k, v in before.items() if k not in rerun)
    assert not (out / RERUN_FILE).exists()  # the rerun is complete
    runs = _mlflow_runs(db)
    assert [r.data.tags.get("spiced.role") for r in runs].count("sweep") == 1
    children: dict[str, int] = {}
    for run in runs:
        key = run.data.tags.get("spiced.stage_key")
        children[key] = children.get(key, 0) + 1
    assert all(children[k] == 2 for k in rerun)
    assert all(children[k] == 1 for k in new.stages if k not in rerun)

    again = spiced("sweep", "human-data-scaling", store, "--scale", scale, "--out", out,
                   "--num-cpus", "2", "--json", timeout_s=400)  # realism at version 1 again
    assert again.returncode == 0, again.stderr[-2000:]
    assert json.loads(again.stdout)["ran"] == 0 and _records(out) == after


@pytest.mark.slow
def test_an_interrupted_rerun_asked_again_continues_and_never_restarts(finished_sweep,
                                                                      sweep_inputs, tmp_path):
    store, scale = sweep_inputs
    out, _ = _copy_of_finished(finished_sweep, tmp_path)
    hit = covered(Ledger(out).load_plan(), "bc")
    before = _records(out)
    args = [sys.executable, "-m", "spiced_cli", "sweep", "human-data-scaling", str(store),
            "--scale", str(scale), "--out", str(out), "--num-cpus", "1", "--json",
            "--rerun", "bc"]
    driver = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    deadline = time.time() + 300

    def redone_one() -> bool:  # forgotten (the request is open), then one done again
        request = (out / RERUN_FILE).read_text() if (out / RERUN_FILE).exists() else ""
        return ('"open"' in request
                and any((out / "stages" / k / "done.json").exists() for k in hit))

    while not redone_one():
        assert driver.poll() is None and time.time() < deadline
        time.sleep(0.1)
    driver.send_signal(signal.SIGTERM)
    assert driver.wait(timeout=120) == 130
    redone = {k: v for k, v in _records(out).items() if k in hit}
    assert redone and len(redone) < len(hit) and all(v != before[k] for k, v in redone.items())

    proc = _sweep(store, scale, out, "--rerun", "bc")  # asked again: continued
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout)
    assert summary["ran"] == len(hit) - len(redone)
    assert any("continuing the bc rerun" in n for n in summary["notes"])
    assert all(_records(out)[k] == v for k, v in redone.items())
    assert not (out / RERUN_FILE).exists()
    again = _sweep(store, scale, out)
    assert again.returncode == 0 and json.loads(again.stdout)["ran"] == 0
