"""How stage keys are formed (spec with its kind's code_version, inputs' keys, the store's content
digest) and `--rerun KIND`: pure checks of the keys and the rerun requests, and `--plan --json`
on a store and its rewritten copy. The runs on a real local Ray (a rerun kind and a bumped
code_version rerun, the rest stays done) are in tests/sweeps/test_sweeps.py, beside its finished
tiny sweep."""

from __future__ import annotations

import json
from pathlib import Path
from typing import get_args

import pytest
from pydantic import Field

import experiments.stages as stages_mod
from experiments.pipeline.specs import KEY_NEUTRAL, FrozenSpec, SpecError, key_values, spec_hash
from experiments.pipeline.vocabulary import StageKind
from experiments.stages import parse_stage, stage_key
from sim.data.store import write_store
from spiced_cli.sweep import StageKind as CliStageKind
from sweeps.driver import SweepRequest, plan_sweep
from sweeps.grids import Plan, PlanBuilder
from sweeps.ledger import Ledger
from sweeps.paper import SCALES, Cells
from sweeps.plans import build_plan
from sweeps.rerun import RERUN_FILE, covered, finish_reruns, open_requests, start_reruns
from tests.cli_helpers import spiced
from tests.sim.data.test_store_digest import rewrite
from tests.sweeps.test_sweeps import _scenes_with_crossings


def _plan(grid: str = "human-data-scaling", seeds: int = 1) -> Plan:
    return build_plan(grid, SCALES["smoke"], range(seeds), "/data/store", "digest-0")


# ------------------------------------------------------------------------------- pure


def test_every_stage_kind_has_a_code_version_in_its_spec_and_its_key():
    union = get_args(get_args(stages_mod.StageSpec)[0])  # Annotated[A | B | ..., Field]
    kinds = [get_args(model.model_fields["kind"].annotation)[0] for model in union]
    assert sorted(kinds) == sorted(get_args(StageKind)) == sorted(stages_mod.CODE_VERSIONS)
    assert sorted(k.value for k in CliStageKind) == sorted(kinds)
    for node in _plan().stages.values():
        spec = node.spec
        assert spec.code_version == stages_mod.CODE_VERSIONS[node.kind]
        bumped = spec.model_copy(update={"code_version": spec.code_version + 1})
        assert stage_key(bumped, node.inputs, "digest-0") != node.key
        assert stage_key(spec, node.inputs, "digest-0") == node.key


def test_a_stored_spec_keeps_the_code_version_it_was_planned_at(monkeypatch):
    node = next(n for n in _plan().stages.values() if n.kind == "eval")
    monkeypatch.setitem(stages_mod.CODE_VERSIONS, "eval", 5)
    assert parse_stage(node.spec.model_dump(mode="json")).code_version == 1
    assert parse_stage({"kind": "eval", "mode": "idm"}).code_version == 5


def test_a_bumped_kind_rekeys_its_stages_and_their_dependents_only(monkeypatch):
    plan = _plan(seeds=2)
    downstream = set(covered(plan, "bc"))
    assert {plan.stages[k].kind for k in downstream} == {"bc", "ppo", "eval", "realism"}
    assert any(plan.stages[k].kind == "ppo" and k not in downstream for k in plan.stages)
    monkeypatch.setitem(stages_mod.CODE_VERSIONS, "bc", 2)
    rekeyed = plan.with_current_code()
    assert [c.name for c in rekeyed.cells] == [c.name for c in plan.cells]
    for old, new in zip(plan.cells, rekeyed.cells, strict=True):
        for role, key in old.stages.items():
            assert (new.stages[role] != key) == (key in downstream), (old.name, role)
    assert all(n.spec.code_version == 2 for n in rekeyed.stages.values() if n.kind == "bc")
    # The same as planning afresh with the new code.
    fresh = build_plan("human-data-scaling", SCALES["smoke"], range(2), "/data/store",
                       "digest-0")
    assert rekeyed.to_json()["cells"] == fresh.to_json()["cells"]
    monkeypatch.setitem(stages_mod.CODE_VERSIONS, "bc", 1)
    assert plan.with_current_code().to_json() == plan.to_json()


def _done(ledger: Ledger, plan: Plan, key: str, payload: bytes = b"x") -> None:
    node = plan.stages[key]
    out = ledger.prepare(node)
    (out / "result.bin").write_bytes(payload)
    ledger.mark_done(node, {}, 1.0, {"git_revision": "test"})


def test_a_rerun_forgets_its_kind_and_downstream_once(tmp_path):
    plan = _plan()
    ledger = Ledger(tmp_path / "sweep")
    ledger.save_plan(plan)
    for key in plan.order():
        _done(ledger, plan, key)
    ppo = next(k for k in covered(plan, "bc") if plan.stages[k].kind == "ppo")
    (ledger.out_dir(ppo) / "run").mkdir()
    (ledger.out_dir(ppo) / "run" / "latest.pt").write_bytes(b"final checkpoint")
    hit = covered(plan, "bc")
    notes = start_reruns(plan, ledger, ["bc"])
    bc_count = sum(plan.stages[k].kind == "bc" for k in hit)
    assert notes == [f"rerun: {bc_count} bc stage(s) and {len(hit) - bc_count} downstream of "
                     f"them"]
    assert {ledger.status(k) for k in hit} == {"missing"}
    assert not (ledger.out_dir(ppo) / "run").exists()  # trains from the start, not the end
    assert all(ledger.status(k) == "done" for k in plan.stages if k not in hit)
    assert open_requests(ledger)["bc"]["keys"] == hit

    # Interrupted after redoing one stage, asked again: continued, the redone one stays done.
    _done(ledger, plan, hit[0], b"redone")
    notes = start_reruns(plan, ledger, ["bc"])
    assert notes[0].startswith("rerun: continuing the bc rerun asked at")
    assert ledger.status(hit[0]) == "done" and ledger.status(hit[1]) == "missing"
    finish_reruns(plan, ledger)
    assert "bc" in open_requests(ledger)  # not all redone yet
    for key in hit[1:]:
        _done(ledger, plan, key, b"redone")
    finish_reruns(plan, ledger)
    assert not (ledger.root / RERUN_FILE).exists()
    # Without --rerun nothing is forgotten; asked again after completion, a new rerun starts.
    assert start_reruns(plan, ledger, []) == []
    assert all(ledger.status(k) == "done" for k in plan.stages)
    start_reruns(plan, ledger, ["bc"])
    assert {ledger.status(k) for k in hit} == {"missing"}


def test_a_rerun_killed_while_forgetting_is_completed_by_the_next_run(tmp_path):
    plan = _plan()
    ledger = Ledger(tmp_path / "sweep")
    ledger.save_plan(plan)
    for key in plan.order():
        _done(ledger, plan, key)
    hit = covered(plan, "eval")
    (ledger.root / RERUN_FILE).write_text(json.dumps({"requests": {"eval": {
        "requested_at": "2026-01-01T00:00:00Z", "requested_unix_s": 0.0, "keys": hit,
        "state": "forgetting"}}}))
    start_reruns(plan, ledger, [])  # a run without --rerun
    assert {ledger.status(k) for k in hit} == {"missing"}
    assert open_requests(ledger)["eval"]["state"] == "open"


# ------------------------------------------------------------------------------- CLI, no Ray


def _plan_json(store: Path, scale: Path, out: Path, *args) -> dict:
    proc = spiced("sweep", "human-data-scaling", store, "--scale", scale, "--out", out,
                  "--plan", "--json", *args)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout)


def test_plan_has_the_same_stage_keys_on_a_rewritten_copy_of_the_store(sweep_inputs, tmp_path):
    store, scale = sweep_inputs
    copy = rewrite(store, tmp_path / "rewritten", compression="snappy", row_group_size=5,
                   write_page_checksum=False)
    a = _plan_json(store, scale, tmp_path / "a")["plan"]
    b = _plan_json(copy, scale, tmp_path / "b")["plan"]
    assert a["store"] != b["store"] and a["store_digest"] == b["store_digest"]
    assert sorted(a["stages"]) == sorted(b["stages"]) and a["cells"] == b["cells"]
    assert len(a["stages"]) == 20  # every stage of the tiny human-data cell pair


def test_a_sweep_directory_finds_its_stages_on_a_moved_rewritten_copy(sweep_inputs, tmp_path):
    store, scale = sweep_inputs
    out = tmp_path / "sweep"
    plan, ledger, _ = plan_sweep(SweepRequest("human-data-scaling", store, str(scale), 1, out))
    ledger.save_plan(plan)
    moved = rewrite(store, tmp_path / "moved", compression="gzip", row_group_size=3)
    again, _, _ = plan_sweep(SweepRequest("human-data-scaling", moved, str(scale), 1, out))
    assert sorted(again.stages) == sorted(plan.stages)
    assert again.store == str(moved.resolve())  # the path given now
    other = tmp_path / "other"
    write_store(_scenes_with_crossings((0.67, 0.0, 0.33))[1:], other,
                fractions=(0.67, 0.0, 0.33))
    with pytest.raises(SpecError, match="different scenario store"):
        plan_sweep(SweepRequest("human-data-scaling", other, str(scale), 1, out))


class _Inner(FrozenSpec):
    width: int = Field(8, description="A keyed field.")
    later: int = Field(0, description="A field added later.", json_schema_extra=KEY_NEUTRAL)


class _Outer(FrozenSpec):
    inner: _Inner = Field(_Inner(), description="A nested spec.")
    mode: str = Field("a", description="Added later too.", json_schema_extra=KEY_NEUTRAL)


def test_key_neutral_fields_leave_the_key_at_their_default_only():
    """A field added later keeps every recorded key while it holds its default, nested
    specs included, and is keyed as soon as it holds another value."""
    assert key_values(_Outer()) == {"inner": {"width": 8}}
    assert key_values(_Outer(mode="b")) == {"inner": {"width": 8}, "mode": "b"}
    assert key_values(_Outer(inner=_Inner(later=3))) == {"inner": {"width": 8, "later": 3}}
    assert spec_hash(_Outer()) != spec_hash(_Outer(mode="b"))


def test_a_cell_evaluated_in_some_roles_shares_those_stages_and_refuses_unknown_roles():
    """A grid whose report reads fewer evaluations gets only those stages, each the paper
    cell's own (same key); the interactive subset comes only with its evaluations."""
    def stages(evaluations):
        builder = PlanBuilder("kl-coef", "smoke", "/data/store", "digest-0")
        Cells(builder, SCALES["smoke"]).add("c", {}, {"kl_coef": 0.0}, None, evaluations)
        return builder.plan.cells[0].stages, builder.plan.stages

    full, _ = stages(None)
    some, planned = stages(("eval/human-replay",))
    assert set(some) == {"ppo", "eval/human-replay"}
    assert set(planned) == set(some.values())
    assert all(full[role] == key for role, key in some.items())
    with_subset, _ = stages(("eval/idm/interactive",))
    assert with_subset["interactive"] == full["interactive"]
    with pytest.raises(SpecError, match="unknown evaluation roles"):
        stages(("eval/everything",))
