"""Reads sweep directories (the layout of sweeps.ledger) into a `Study` for the reports; no ray.

A stage's state is the ledger's (`Ledger.state`: done, stale, failed, partial, missing), with
the outputs the reports read (experiments.pipeline.directories.REPORT_READS) required of a done
stage. Every state other than done is named in the reports.
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

import pandas as pd

from experiments.pipeline import directories as dirs
from experiments.reports.records import AnchorRecord, CellRecord, StageRecord, Study
from sim.data.store import ScenarioStore
from sim.errors import SpicedError
from sim.files import JsonLines
from sweeps.ledger import Ledger, SweepError
from sweeps.storage import Storage

PLAN = dirs.PLAN
REALISM_ROLE = "eval/realism"
FORMAT = 1
EPISODE_COLUMNS = ("scenario_id", "rollout", "agent", "is_sdc", "agent_type", "mode", "seed",
                   "score", "goal_reached", "collision", "at_fault_collision", "offroad",
                   "route_progress", "ade", "lateral_deviation", "longitudinal_deviation",
                   "episode_length", "kl_to_anchor", "at_fault_delta_v_mps")


def read_plan(sweep_dir: Path) -> dict:
    """sweep.json, checked for the fields the reports use."""
    path = Path(sweep_dir) / PLAN
    if not Path(sweep_dir).is_dir():
        raise SweepError(f"{sweep_dir} is not a directory")
    if not path.is_file():
        raise SweepError(f"{sweep_dir} is not a sweep directory (no {PLAN})")
    try:
        plan = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SweepError(f"{path} is not valid JSON ({exc})") from None
    if not isinstance(plan, dict):
        raise SweepError(f"{path}: not a sweep plan (a JSON object)")
    if plan.get("format") != FORMAT:
        raise SweepError(f"{path}: unknown sweep format {plan.get('format')!r} "
                         f"(this version reads format {FORMAT})")
    for name, kind in (("cells", list), ("stages", dict)):
        if not isinstance(plan.get(name), kind):
            raise SweepError(f"{path}: `{name}` is missing or not a {kind.__name__}")
    if not all(isinstance(v, dict) for v in [*plan["cells"], *plan["stages"].values()]):
        raise SweepError(f"{path}: every cell and stage must be a JSON object")
    return plan


def storage_view(uri: str, view: Path) -> Path:
    """A local sweep directory holding what a sweep's storage holds (its records and the
    outputs storage keeps), brought up to date, for the reports; -> `view`."""
    storage = Storage(uri)
    ledger = Ledger(view, storage)
    plan = ledger.require_plan()
    local = Storage(view)
    local.write_bytes(PLAN, storage.read_bytes(PLAN) or b"")
    for key in plan.stages:
        for name in (dirs.STAGE_RECORD, dirs.DONE, dirs.FAILED, dirs.STAGE_LOG):
            rel = f"{dirs.STAGES}/{key}/{name}"
            data = storage.read_bytes(rel)
            if data is None:
                local.delete(rel)
            else:
                local.write_bytes(rel, data)
        record = ledger.done_record(key)
        if record is not None:
            out = ledger.fetch_outputs(key)
            local.write_json(f"{dirs.STAGES}/{key}/{dirs.DONE}", as_fetched(record, out))
    return view


def as_fetched(record: dict, out: Path) -> dict:
    """A done record as the view holds the stage: its outputs plain (storage's compressed
    ones fetched and decompressed), their sizes as they are in the view."""
    plain = {k: v for k, v in record.items() if k != "compressed"}
    plain["sizes"] = {rel: (out / rel).stat().st_size for rel in record.get("outputs") or {}
                      if (out / rel).is_file()}
    return plain


def stage_record(sweep_dir: Path, name: str, key: str, kind: str) -> StageRecord:
    """The state of one stage, from its folder (the ledger's reading of it)."""
    ledger = Ledger(sweep_dir)
    log = ledger.log_path(key)
    log_text = str(log) if log.exists() else None
    reads = dirs.REPORT_READS.get("realism" if name == REALISM_ROLE else kind, ())
    state, detail = ledger.state(key, reads)
    if state == "failed":
        log_text = (ledger.failure(key) or {}).get("log") or log_text
    revision = (ledger.done_record(key) or {}).get("git_revision") if state == "done" else None
    return StageRecord(name, key, kind, state, detail, log_text, revision)


class SweepReader:
    """Reads finished stages' outputs from one or more sweep directories (cached per key)."""

    def __init__(self, stage_dirs: dict[str, Path]):
        self.stage_dirs = stage_dirs
        self.episodes = cache(self._episodes)
        self.metrics = cache(self._metrics)
        self.history = cache(self._history)
        self.realism = cache(self._realism)

    def _out(self, stage: StageRecord) -> Path:
        return self.stage_dirs[stage.key] / dirs.STAGE_OUT

    def _episodes(self, stage: StageRecord) -> pd.DataFrame:
        import pyarrow.parquet as pq

        path = self._out(stage) / dirs.EVAL_DIR / dirs.EPISODES
        try:
            table = pq.read_table(path)
        except (OSError, ValueError) as exc:
            raise SweepError(f"{path}: unreadable ({exc})") from None
        absent = [c for c in EPISODE_COLUMNS if c not in table.column_names]
        if absent:
            raise SweepError(f"{path}: columns {', '.join(absent)} are missing")
        return table.to_pandas()

    def _metrics(self, stage: StageRecord) -> dict:
        done = _read_json(self.stage_dirs[stage.key] / dirs.DONE)
        return done.get("metrics") or {}

    def _history(self, stage: StageRecord) -> list[dict]:
        return JsonLines.read(self._out(stage) / dirs.STAGE_HISTORY[stage.kind])

    def _realism(self, stage: StageRecord) -> dict | None:
        path = self._out(stage) / dirs.REALISM_RESULTS
        return _read_json(path) if path.is_file() else None


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SweepError(f"{path}: unreadable ({exc})") from None


def load_study(sweep_dirs: list[Path], names: list[str] | None = None) -> Study:
    """Cells, anchors and stage states of the given sweep directories."""
    cells: dict[str, CellRecord] = {}
    stage_dirs: dict[str, Path] = {}
    plans = []
    for sweep_dir in map(Path, sweep_dirs):
        plan = read_plan(sweep_dir)
        plans.append(plan)
        for cell in _cells(sweep_dir, plan, stage_dirs):
            if cell.name in cells and cells[cell.name].params != cell.params:
                raise SweepError(f"cell {cell.name} appears in two sweeps with different "
                                 "parameters")
            cells.setdefault(cell.name, cell)
    cell_list = tuple(cells.values())
    anchors = _anchors(cell_list, plans, sweep_dirs, stage_dirs)
    return Study(tuple(names or map(str, sweep_dirs)), cell_list, anchors,
                 SweepReader(stage_dirs))


def _cells(sweep_dir: Path, plan: dict, stage_dirs: dict[str, Path]) -> list[CellRecord]:
    out = []
    for raw in plan["cells"]:
        try:
            name, grid, params = raw["name"], raw["grid"], dict(raw.get("params") or {})
            roles = dict(raw["stages"])
        except (KeyError, TypeError):
            raise SweepError(f"{sweep_dir / PLAN}: a cell lacks name, grid or stages") from None
        stages = {}
        for role, key in roles.items():
            kind = (plan["stages"].get(key) or {}).get("kind", role.split("/")[0])
            record = stage_record(sweep_dir, role, key, kind)
            # Same key, same work: a key finished in another of the given sweeps is read there.
            earlier = stage_dirs.get(key)
            if earlier is not None and not record.done:
                record = stage_record(earlier.parents[1], role, key, kind)
            else:
                stage_dirs[key] = Ledger(sweep_dir).stage_dir(key)
            stages[role] = record
        out.append(CellRecord(name, grid, params, str(plan.get("scale", "?")), stages))
    return out


def _anchors(cells: tuple[CellRecord, ...], plans: list[dict], sweep_dirs: list[Path],
             stage_dirs: dict[str, Path]) -> tuple[AnchorRecord, ...]:
    """BC stages of the cells, with the eval stages whose inputs name them (closed-loop)."""
    users: dict[str, list[CellRecord]] = {}
    for cell in cells:
        bc = cell.stage("bc")
        if bc is not None:
            users.setdefault(bc.key, []).append(cell)
    anchors = []
    for key, group in users.items():
        evals = {}
        for sweep_dir, plan in zip(sweep_dirs, plans, strict=True):
            for eval_key, stage in plan["stages"].items():
                if stage.get("kind") == "eval" and _evaluates_anchor(plan, stage, key):
                    mode = str((stage.get("spec") or {}).get("mode", "human-replay"))
                    evals[mode] = stage_record(Path(sweep_dir), f"anchor eval/{mode}",
                                               eval_key, "eval")
                    stage_dirs.setdefault(eval_key, Ledger(sweep_dir).stage_dir(eval_key))
        minutes = group[0].params.get("anchor_minutes")
        anchors.append(AnchorRecord(group[0].stage("bc"), minutes,
                                    tuple(c.name for c in group), evals))
    return tuple(sorted(anchors, key=lambda a: (a.minutes is None, a.minutes or 0)))


def _evaluates_anchor(plan: dict, stage: dict, bc_key: str) -> bool:
    """An eval stage whose inputs name the BC stage and no PPO stage (a PPO evaluation may
    name the anchor too, to measure the KL to it)."""
    inputs = [k for k in (stage.get("inputs") or {}).values() if isinstance(k, str)]
    kinds = {(plan["stages"].get(k) or {}).get("kind") for k in inputs}
    return bc_key in inputs and "ppo" not in kinds


def finished_evaluations(study: Study) -> int:
    """How many eval stages of the study are done (a report needs at least one)."""
    return sum(s.done for c in study.cells for s in c.stages.values() if s.kind == "eval")


def store_label(sweep_dir: Path) -> str:
    """What a sweep ran on, for a page that sets sweeps side by side: `generator v3 (STORE)`
    where the plan's store is a folder here whose manifest records the generator's version,
    else the store's name (a URI, or a folder not here)."""
    store = str(read_plan(Path(sweep_dir)).get("store") or Path(sweep_dir).name)
    name = store.rstrip("/").rsplit("/", 1)[-1] or store
    try:
        metadata = ScenarioStore(store).manifest.get("metadata") or {}
    except (SpicedError, OSError):
        return name
    version = (metadata.get("generator") or {}).get("version")
    return name if version is None else f"generator v{version} ({name})"
