"""Faults of the sweep ledger that need no finished sweep: plans validated before
they exist, the interactive subset's test split checked at planning, a worker of another
checkout refusing its stage, and `sweep gc`. The faults that need a finished sweep (a bad scale
file, two drivers, interrupts, damaged stages, MLflow) are in tests/sweeps/test_sweeps.py."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from experiments.pipeline.checkpoints import git_revision
from experiments.pipeline.specs import SpecError
from sim.data.store import write_store
from sweeps.driver import StoreFacts, SweepRequest, check_budgets, collect_garbage, plan_sweep
from sweeps.ledger import Ledger
from sweeps.paper import SCALES, ScaleSpec, resolve_scale
from sweeps.plans import build_plan
from sweeps.scheduler import execute_stage, ray_error_text
from tests.cli_helpers import spiced
from tests.sweeps.test_sweeps import TINY_SCALE, _plan, _scenes_with_crossings


@pytest.fixture(scope="module")
def tiny_inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep_faults")
    fractions = (0.67, 0.0, 0.33)
    write_store(_scenes_with_crossings(fractions), root / "store", fractions=fractions)
    (root / "tiny.toml").write_text(TINY_SCALE)
    return root / "store", root / "tiny.toml"


def test_plan_changes_are_validated_and_scale_values_have_ranges(tmp_path):
    """Grid changes go through validation (model_copy(update=...) skipped it) and every
    ScaleSpec field that counts or weighs something has a range."""
    bad = SCALES["smoke"].model_construct(**{**dict(SCALES["smoke"]), "kl_coef": -0.5})
    with pytest.raises(SpecError, match="kl_coef"):
        build_plan("human-data-scaling", bad, [0], "/data/store", "digest-0")
    base = SCALES["smoke"].model_dump(mode="json")
    for field, value in (("anchor_minutes", [-1.0]), ("reference_minutes", 0),
                         ("kl_coefs", [0.0, -0.5]), ("map_train_scenarios", [0]),
                         ("anchor_minutes", []), ("eval_limit", 0)):
        path = tmp_path / f"{field}.json"
        path.write_text(json.dumps({**base, field: value}))
        with pytest.raises(SpecError, match=f"{path}.*{field}|{field}.*{path}"):
            resolve_scale(str(path))
    assert ScaleSpec.model_validate(base) == SCALES["smoke"]


def test_an_interactive_subset_without_test_scenes_is_refused_at_planning():
    plan = _plan("human-data-scaling", seeds=1)  # interactive_top 40
    facts = StoreFacts(Path("/s"), "d", train=500, train_with_sdc=500, test=50,
                       agents_per_scenario=5.0, test_fraction=0.02)
    with pytest.raises(SpecError, match="interactive_top 40 keeps about 0.8 test scenes"):
        check_budgets(plan, facts, allow_short=False)
    check_budgets(plan, StoreFacts(**{**vars(facts), "test_fraction": 0.1}), False)


def test_a_worker_of_another_checkout_refuses_its_stage(tiny_inputs, tmp_path):
    store, scale = tiny_inputs
    if git_revision() == "unknown":
        pytest.skip("no git checkout: revisions cannot be compared")
    plan, ledger, _ = plan_sweep(SweepRequest("human-data-scaling", store, str(scale), 1,
                                              tmp_path / "sweep"))
    ledger.save_plan(plan)
    node = next(n for n in plan.stages.values() if n.kind == "demos")
    result = execute_stage(str(ledger.root), ledger.storage.uri, node.to_json(), node.key, 1,
                           "cpu",
                           driver_revision="0" * 40)
    assert result.status == "failed" and "0" * 40 in result.error
    assert git_revision() in result.error
    assert ledger.status(node.key) == "failed" and not ledger.out_dir(node.key).exists()


def test_gc_removes_only_stage_folders_no_plan_refers_to(tmp_path):
    plan = _plan("human-data-scaling", seeds=1)
    ledger = Ledger(tmp_path / "sweep")
    ledger.save_plan(plan)
    kept = ledger.prepare(next(iter(plan.stages.values())))
    (kept / "x.bin").write_bytes(b"k" * 10)
    orphan = ledger.root / "stages" / "0123456789abcdef" / "out"
    orphan.mkdir(parents=True)
    (orphan / "y.bin").write_bytes(b"o" * 1000)
    dry = collect_garbage(ledger.root, dry_run=True)
    assert dry["stages"] == ["0123456789abcdef"] and dry["bytes"] == 1000 and orphan.exists()
    proc = spiced("sweep", "gc", ledger.root, "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["bytes"] == 1000
    assert not orphan.parent.exists() and (kept / "x.bin").exists()
    assert not (ledger.root / "driver.lock").exists()


def test_a_stage_error_from_ray_is_one_plain_line():
    """Ray's raw text of a failed task (colour codes, traceback) becomes one plain line."""
    class TaskError(Exception):
        cause = SpecError("invalid stage spec: kl_coef\nInput should be >= 0")

    worker_died = RuntimeError("\x1b[33m(raylet)\x1b[0m A worker died\n  while executing")
    assert ray_error_text(worker_died) == "(raylet) A worker died while executing"
    assert ray_error_text(TaskError("Traceback ...")) == (
        "SpecError: invalid stage spec: kl_coef Input should be >= 0")


def test_an_address_that_accepts_but_is_not_ray_fails_in_seconds(tiny_inputs, tmp_path):
    """A port that accepts TCP but does not speak gRPC (Ray's protocol) is refused in one line
    (within the check's 3 s timeout; before the check a sweep waited on it for minutes without
    a word, which the test's own timeout would catch)."""
    import socket
    import threading

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(4)
    accepted = []
    threading.Thread(target=lambda: accepted.append(server.accept()), daemon=True).start()
    store, scale = tiny_inputs
    port = server.getsockname()[1]
    proc = spiced("sweep", "human-data-scaling", store, "--scale", scale, "--out",
                  tmp_path / "sweep", "--address", f"127.0.0.1:{port}", timeout_s=120)
    server.close()
    assert proc.returncode == 1 and proc.stderr.count("\n") == 1, proc.stderr
    assert "does not answer as a Ray cluster does" in proc.stderr
    assert not (tmp_path / "sweep").exists()


def test_gc_removes_links_not_their_targets_and_a_dry_run_writes_nothing(tmp_path):
    """A link inside stages/ (to a folder or a file elsewhere) is removed, never followed:
    its target's bytes are not counted and its target stays; --dry-run takes no lock, so it
    works on a read-only sweep directory."""
    plan = _plan("human-data-scaling", seeds=1)
    ledger = Ledger(tmp_path / "sweep")
    ledger.save_plan(plan)
    precious = tmp_path / "precious"
    precious.mkdir()
    (precious / "data.bin").write_bytes(b"p" * 5000)
    orphan = ledger.root / "stages" / "0123456789abcdef"
    (orphan / "out").mkdir(parents=True)
    (orphan / "out" / "y.bin").write_bytes(b"o" * 100)
    (orphan / "out" / "to-folder").symlink_to(precious)
    (ledger.root / "stages" / "fedcba9876543210").symlink_to(precious)
    ledger.root.chmod(0o500)
    try:
        dry = collect_garbage(ledger.root, dry_run=True)
    finally:
        ledger.root.chmod(0o700)
    assert dry["bytes"] == 100 and len(dry["stages"]) == 2
    assert not (ledger.root / "driver.lock").exists()
    collect_garbage(ledger.root)
    assert not orphan.exists() and not (ledger.root / "stages" / "fedcba9876543210").exists()
    assert (precious / "data.bin").stat().st_size == 5000
