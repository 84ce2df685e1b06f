"""The ledger's reading of a stage folder, which the driver, `spiced sweep status` and the
reports share (pure: no Ray), and the sweep errors of its plan readers."""

from __future__ import annotations

import json

import pytest

from experiments.pipeline.directories import REPORT_READS
from sweeps.ledger import Ledger, SweepError
from sweeps.paper import SCALES
from sweeps.plans import build_plan
from sweeps.results import read_plan, stage_record


def _plan(grid: str = "human-data-scaling"):
    return build_plan(grid, SCALES["smoke"], range(1), "/data/store", "digest-0")


def test_the_reports_take_each_stage_state_and_its_reason_from_the_ledger(tmp_path):
    plan = _plan()
    ledger = Ledger(tmp_path / "sweep")
    ledger.save_plan(plan)
    node = next(n for n in plan.stages.values() if n.kind == "bc")

    def both() -> tuple[str, str]:
        state = ledger.state(node.key, REPORT_READS["bc"])
        record = stage_record(ledger.root, "bc", node.key, "bc")
        assert (record.state, record.detail) == state
        return state

    assert both() == ("missing", "not finished")
    out = ledger.prepare(node)
    (out / "anchor.pt").write_bytes(b"weights")
    assert both()[0] == "partial"
    ledger.mark_done(node, {}, 1.0, {"git_revision": "abc"})
    # Done for the driver, but without the curve the reports read: stale for both.
    assert ledger.status(node.key) == "done"
    assert both() == ("stale", "out/history.jsonl is missing")
    (out / "history.jsonl").write_text('{"epoch": 1}\n')
    ledger.mark_done(node, {}, 1.0, {"git_revision": "abc"})
    assert both() == ("done", "")
    assert stage_record(ledger.root, "bc", node.key, "bc").revision == "abc"
    (ledger.stage_dir(node.key) / "done.json").write_text("{")
    assert both() == ("stale", "done.json unreadable")
    ledger.prepare(node)
    ledger.mark_failed(node, "Traceback ...\nRuntimeError: boom")
    assert both() == ("failed", "RuntimeError: boom")


def test_both_plan_readers_refuse_a_damaged_plan_with_a_sweep_error(tmp_path):
    ledger = Ledger(tmp_path / "sweep")
    with pytest.raises(SweepError, match="not a sweep directory"):
        ledger.require_plan()
    ledger.save_plan(_plan())
    payload = json.loads(ledger.plan_path.read_text())
    payload["stages"][next(iter(payload["stages"]))]["spec"]["kind"] = "nonsense"
    ledger.plan_path.write_text(json.dumps(payload))
    with pytest.raises(SweepError, match="not a readable sweep plan"):
        ledger.load_plan()
    ledger.plan_path.write_text("{")
    for read in (ledger.load_plan, lambda: read_plan(ledger.root)):
        with pytest.raises(SweepError, match="sweep.json"):
            read()
