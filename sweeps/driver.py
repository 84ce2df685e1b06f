"""A sweep from request to finished ledger: plan it against the store, check budgets, run the
missing stages on Ray, and track the sweep in MLflow from the driver (the only writer).
"""

from __future__ import annotations

import contextlib
import hashlib
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

from experiments.pipeline import directories as dirs
from experiments.pipeline.checkpoints import git_revision
from experiments.pipeline.specs import FrozenSpec, SpecError
from experiments.pipeline.tracking import (
    ATTEMPT,
    SUPERSEDED,
    SweepTracker,
    resolve_tracking_uri,
)
from experiments.pipeline.tracking import check_reachable as check_tracking
from sim.data.store import ScenarioStore
from sim.demos.store import scenarios_for_minutes
from sim.files import JsonLines, nearest_existing, probe_writable
from sweeps.costs import (
    SECONDS_PER_SCENARIO,
    stage_seconds,
    stage_statuses,
)
from sweeps.grids import Plan, StageNode
from sweeps.ledger import Ledger, SweepError
from sweeps.paper import SCALES, ScaleSpec, resolve_scale
from sweeps.plans import build_plan
from sweeps.rerun import finish_reruns, open_requests, planned_reruns, start_reruns
from sweeps.scheduler import (
    STORE_CACHE,
    Budget,
    RayRunner,
    check_reachable,
    run_plan,
)
from sweeps.storage import TMP_MARK, Storage, StorageError, fetch_tree, open_storage

DEFAULT_ROOT = Path("runs") / "sweeps"
LAST_RUN = "last_run.json"  # in storage: the command that ran the sweep last (it resumes it)


@dataclass(frozen=True)
class SweepRequest:
    """What `spiced sweep GRID STORE ...` asks for."""

    grid: str
    store: Path
    scale: str = "smoke"
    seeds: int = 1
    out: Path | None = None
    allow_short: bool = False
    add: bool = False
    rerun: tuple[str, ...] = ()  # stage kinds to run again (sweeps.rerun)
    storage: str | None = None  # the record of truth (sweeps.storage); None: the directory
    budget_s: float | None = None  # stop launching what cannot finish within this (--budget)

    @property
    def root(self) -> Path:
        scale = Path(self.scale).stem if "." in self.scale else self.scale
        return (self.out or DEFAULT_ROOT / f"{self.grid}-{scale}").resolve()


@dataclass(frozen=True)
class StoreFacts:
    """What planning needs to know of the store: its digest and what its splits can give
    (`path`: a local folder holding it; `source`: what the plan records, the folder or a URI)."""

    path: Path
    digest: str
    train: int
    train_with_sdc: int
    test: int
    agents_per_scenario: float
    test_fraction: float = 1.0
    source: str = ""


_DIGESTS: dict[tuple, str] = {}


def store_facts(path: Path | str, work: Path | None = None) -> StoreFacts:
    """The facts of a store folder, or of a store at a URI (copied into `work` first)."""
    source = str(path)
    if "://" in source:
        cache = (work or DEFAULT_ROOT) / STORE_CACHE / f"uri-{_short_hash(source)}"
        path = fetch_tree(source, cache.resolve())
    elif not Path(path).exists():
        raise SpecError(f"store {path} does not exist")
    else:
        source = str(Path(path).resolve())
    store = ScenarioStore(path)
    sdc = store.scalar_column("train", "sdc_index")
    counts = store.counts
    return StoreFacts(Path(path).resolve(), _content_digest(store), len(store.ids("train")),
                      int((sdc >= 0).sum()), len(store.ids("test")),
                      counts.get("agents", 0) / max(1, counts.get("scenarios", 1)),
                      float(store.manifest.get("split_fractions", {}).get("test", 1.0)),
                      source)


def _short_hash(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _content_digest(store) -> str:
    """The store's content digest, computed once per process for files that have not changed
    since (`--plan` asks twice; a digest reads every row group)."""
    folder = store.path.resolve()
    files = sorted(p for p in folder.iterdir() if p.is_file())
    stamp = (str(folder), *((p.name, p.stat().st_size, p.stat().st_mtime_ns) for p in files))
    if stamp not in _DIGESTS:
        _DIGESTS[stamp] = store.content_digest()
    return _DIGESTS[stamp]


def plan_sweep(request: SweepRequest) -> tuple[Plan, Ledger, list[str]]:
    """The plan (merged with what the sweep directory already holds), its ledger, and notes on
    budgets taken short. Writes nothing."""
    if request.seeds < 1:
        raise SpecError(f"--seeds must be at least 1, got {request.seeds}")
    scale = resolve_scale(request.scale)
    facts = store_facts(request.store, request.root)
    plan = build_plan(request.grid, scale, range(request.seeds), facts.source, facts.digest,
                      facts.train)
    notes = check_budgets(plan, facts, request.allow_short)
    ledger = open_ledger(request.root, request.storage)
    stored = ledger.load_plan()
    if stored is None:
        if ledger.remote and ledger.holds_other_things():
            raise SweepError(f"storage {ledger.storage.uri} holds other things and no sweep "
                             f"plan: give an empty or a sweep's storage")
        if not ledger.remote and ledger.root.exists() and _holds_more_than_litter(ledger.root):
            raise SweepError(f"{ledger.root} exists and is not a sweep directory")
        return plan, ledger, notes
    if request.grid not in stored.grids and not request.add:
        raise SpecError(f"{ledger.root} holds a sweep of {', '.join(stored.grids)}; pass --add "
                        f"to add {request.grid} to it, or choose another --out")
    if request.scale not in SCALES:  # a scale file must be the one the directory was planned at
        changed = scale_differences(stored.scale_spec, scale)
        if changed:
            raise SpecError(f"{ledger.root} was planned at scale {stored.scale!r} with other "
                            f"values than {request.scale}: {', '.join(changed[:6])}"
                            f"{' ...' if len(changed) > 6 else ''} (use that scale file, or "
                            f"choose another --out)")
    return stored.with_current_code().merged(plan), ledger, notes


def open_ledger(root: Path, storage: str | None) -> Ledger:
    """The ledger of a sweep: its storage (the directory itself without one)."""
    return Ledger(root, open_storage(storage, root))


def _holds_more_than_litter(folder: Path) -> bool:
    """A folder holds something besides the temporary files a killed driver may leave."""
    return any(TMP_MARK not in child.name for child in folder.iterdir())


def scale_differences(stored: Mapping, scale: ScaleSpec) -> list[str]:
    """Fields (dotted, e.g. `ppo.kl_coef`) in which a scale differs from a sweep directory's
    recorded one, its name aside; the recorded one is read with today's defaults first."""
    try:
        recorded = ScaleSpec.model_validate(dict(stored)).model_dump(mode="json")
    except ValueError:
        recorded = dict(stored)
    old, new = _flat(recorded), _flat(scale.model_dump(mode="json"))
    return [f"{name} ({old.get(name)!r} -> {new.get(name)!r})"
            for name in sorted(set(old) | set(new))
            if name != "name" and old.get(name) != new.get(name)]


def _flat(values: Mapping, prefix: str = "") -> dict:
    flat: dict = {}
    for key, value in values.items():
        if isinstance(value, Mapping):
            flat.update(_flat(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def check_budgets(plan: Plan, facts: StoreFacts, allow_short: bool) -> list[str]:
    """Every budget the store cannot give: an error naming what it holds, or (allow_short) a
    note that the stage takes what there is."""
    notes = []
    held_min = facts.train_with_sdc * SECONDS_PER_SCENARIO / 60.0
    for node in plan.stages.values():
        spec = node.spec
        # A vehicle budget in minutes counts driving time, which only reading the scenes
        # tells; its demos stage records whether the budget was met (budget_met).
        if node.kind == "demos" and (spec.agents == "sdc" or not spec.minutes):
            need = scenarios_for_minutes(spec.minutes) if spec.minutes else spec.scenarios
            have = facts.train_with_sdc if spec.agents == "sdc" else facts.train
            if need > have:
                held = f" ({held_min:.1f} min of SDC driving)" if spec.agents == "sdc" else ""
                notes.append(f"the {_budget(spec)} anchor needs {need} training scenarios with "
                             f"{'an SDC' if spec.agents == 'sdc' else 'vehicles'}; the store "
                             f"holds {have}{held}")
        if (node.kind == "ppo" and spec.ppo.training_scenes == "store"
                and (spec.ppo.train_scenarios or 0) > facts.train):
            notes.append(f"{spec.ppo.train_scenarios} training scenarios asked; the store's "
                         f"training split holds {facts.train}")
        if node.kind == "eval" and facts.test == 0:
            raise SpecError(f"the test split of {facts.path} is empty: nothing to evaluate on")
        if node.kind == "interactive" and spec.top * facts.test_fraction < 1:
            raise SpecError(f"interactive_top {spec.top} keeps about "
                            f"{spec.top * facts.test_fraction:.1f} test scenes of the "
                            f"interactive subset (the store's test fraction is "
                            f"{facts.test_fraction:g}); its evaluation needs one at least: "
                            f"raise interactive_top")
    if notes and not allow_short:
        raise SpecError(f"{notes[0]} (--allow-short takes what there is)")
    return [f"short: {n}" for n in notes]


def _budget(spec) -> str:
    return f"{spec.minutes:g}-minute" if spec.minutes else f"{spec.scenarios}-scenario"


# ---------------------------------------------------------------------------- tracking


def stage_name(plan: Plan, key: str) -> str:
    """A stage's name, unique within the plan: its role in the first cell that uses it and
    that cell (`eval/human-replay:human-data/anchor=8m/kl=0.075/seed=0`); a cell holds one
    stage per role."""
    for cell in plan.cells:
        for role, stage in cell.stages.items():
            if stage == key:
                return f"{role}:{cell.name}"
    return f"{plan.stages[key].kind}:{key}"


def stage_tags(plan: Plan, node: StageNode, record: Mapping) -> dict[str, str]:
    cells = plan.cells_of(node.key)
    return {"spiced.stage": stage_name(plan, node.key),
            "spiced.kind": node.kind, "spiced.cells": ", ".join(cells)[:4000],
            "spiced.grids": ", ".join(plan.grids), "spiced.scale": plan.scale,
            "spiced.git_revision": str(record.get("git_revision", "unknown"))}


def stage_curve(node: StageNode, out: Path) -> list[tuple[int, dict[str, float]]]:
    """The training curve a stage left in its own log: BC per epoch, PPO per update."""
    step = {"bc": "epoch", "ppo": "global_step"}.get(node.kind)
    if step is None:
        return []
    rows = JsonLines.read(out / dirs.STAGE_HISTORY[node.kind])
    return [(int(r.get(step, i)), numeric(r)) for i, r in enumerate(rows)]


def numeric(row: Mapping, prefix: str = "") -> dict[str, float]:
    """The numbers of a nested mapping, flattened to `a.b` names (what MLflow metrics take)."""
    flat: dict[str, float] = {}
    for key, value in row.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(numeric(value, f"{name}."))
        elif isinstance(value, bool):
            flat[name] = float(value)
        elif isinstance(value, int | float):
            flat[name] = float(value)
    return flat


class SweepTracking:
    """Logs each done stage of a plan as one child run of the sweep's parent run; a stage that
    ran again gets a new child for its new attempt (the old one is tagged superseded)."""

    def __init__(self, tracking_uri: str | None, plan: Plan, ledger: Ledger):
        self.plan, self.ledger = plan, ledger
        self.tracker = SweepTracker(tracking_uri, ledger.where, {
            "spiced.grids": ", ".join(plan.grids), "spiced.scale": plan.scale,
            "spiced.store": plan.store, "spiced.git_revision": git_revision(),
            "spiced.parent_name": parent_name(plan, ledger),
            **({"spiced.storage": ledger.storage.uri} if ledger.remote else {})})
        self.runs = self.tracker.stage_runs()
        self.logged_now: set[str] = set()

    @property
    def logged(self) -> int:
        return len(self.logged_now)

    def log(self, key: str) -> None:
        node, record = self.plan.stages[key], self.ledger.done_record(key)
        if record is None or key in self.logged_now:
            return
        if self.runs.get(key) and any(_of_record(run, record) for run in self.runs[key]):
            return  # logged before (by this or another machine's driver)
        out = self.ledger.fetch_outputs(key) if self.ledger.remote else self.ledger.out_dir(key)
        params = {"kind": node.kind, "spec": node.spec.model_dump(mode="json"),
                  "inputs": dict(node.inputs), "key": key}
        artifacts = [out / rel for rel in dirs.stage_artifacts(node.kind)]
        attempt = (str(record.get("finished_at", "")), float(record.get("duration_s", 0.0)))
        if self.tracker.log_stage(key, params, stage_tags(self.plan, node, record),
                                  stage_curve(node, out), numeric(record.get("metrics", {})),
                                  artifacts, existing=self.runs.get(key, []),
                                  attempt=attempt):
            self.logged_now.add(key)

    def close(self, status: str) -> None:
        self.tracker.close(status)


def parent_name(plan: Plan, ledger: Ledger) -> str:
    """The sweep's parent run name: its grids, scale and where it lives, e.g.
    `human-data-scaling + map-scaling @ small: docs/results/small/storage`."""
    where = ledger.where
    with contextlib.suppress(ValueError):
        where = str(Path(where).relative_to(Path.cwd()))
    return f"{' + '.join(plan.grids)} @ {plan.scale}: {where}"


def _of_record(run, record: Mapping) -> bool:
    """A finished child run that logged this done record's attempt."""
    return (run.info.status == "FINISHED" and run.data.tags.get(SUPERSEDED) != "true"
            and run.data.tags.get(ATTEMPT, "").startswith(str(record.get("finished_at", "?"))))


def log_sweep(storage: str | None, work: Path, tracking_uri: str) -> dict:
    """`spiced sweep log`: log every stage done in storage that the tracking server does not
    hold yet (one parent for the sweep, one child per stage); -> counts."""
    ledger = open_ledger(work, storage)
    plan = ledger.require_plan()
    tracking = SweepTracking(tracking_uri, plan, ledger)
    done = [key for key in plan.order() if ledger.status(key) == "done"]
    try:
        for key in done:
            tracking.log(key)
    finally:
        tracking.close("FINISHED" if len(done) == len(plan.stages) else "KILLED")
    return {"storage": ledger.where, "tracking_uri": tracking.tracker.uri,
            "stages": len(plan.stages), "done": len(done), "logged": tracking.logged}


# ---------------------------------------------------------------------------- running


@dataclass
class SweepCallbacks:
    """How the driver reports: live stage states, and a line per finished stage."""

    on_poll: Callable[[Mapping[str, str], Mapping[str, dict]], None] | None = None
    on_line: Callable[[str], None] | None = None
    on_note: Callable[[str], None] | None = None  # what the driver says once (a lock taken over)


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within: SIGTERM (`kill`, a cluster's preemption) and SIGINT stop the driver as Ctrl-C
    does: the running stages are cancelled, none is marked done, the parent MLflow run is
    closed KILLED, and a later run of the same command resumes. SIGINT is caught even when
    the process started with it ignored (a background job of a script). No-op outside the
    main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum, frame) -> None:
        raise KeyboardInterrupt

    previous = {sig: signal.signal(sig, interrupt) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def check_reachable_early(address: str | None, tracking_uri: str | None) -> None:
    """The cluster address and the tracking URI, checked before anything is written."""
    if address:
        check_reachable(address)
    if tracking_uri:
        check_tracking(resolve_tracking_uri(tracking_uri))


def run_sweep(request: SweepRequest, address: str | None = None, num_cpus: int | None = None,
              tracking_uri: str | None = None,
              callbacks: SweepCallbacks | None = None, max_retries: int = 1,
              command: str = "spiced sweep") -> dict:
    """Plan, then run what is missing; -> the summary (stage counts, failures with logs, and
    with a budget what is left and the command that resumes it).

    Nothing is written before the plan, the storage, the address and the tracking URI are
    checked and the sweep's lock is held; `sweep.json` (and a `--rerun` request) is written
    once Ray and MLflow are open."""
    callbacks = callbacks or SweepCallbacks()
    started = time.time()
    plan, ledger, notes = plan_sweep(request)
    check_storage(ledger)
    check_reachable_early(address, tracking_uri)
    with ledger.driver_lock(command, callbacks.on_note or (lambda line: None)):
        ledger.write_object(LAST_RUN, {"command": command, "host": socket.gethostname(),
                                       "started_at": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                                   time.gmtime(started))})
        statuses = {key: ledger.status(key) for key in plan.order()}
        reruns = any(planned_reruns(plan, ledger, request.rerun).values()) or \
            bool(open_requests(ledger))
        # Nothing to run: no Ray to start (a finished sweep reruns in seconds).
        runner = (RayRunner(address, num_cpus, max_retries)
                  if set(statuses.values()) != {"done"} or reruns else None)
        try:
            tracking = SweepTracking(tracking_uri, plan, ledger) if tracking_uri else None
        except BaseException:
            if runner:
                runner.shutdown()
            raise
        facts = store_facts(request.store, request.root) if request.budget_s else None
        budget = None
        if facts is not None:
            todo = {k: n for k, n in plan.stages.items() if statuses[k] != "done"}
            budget = Budget(started + request.budget_s, stage_seconds(
                plan, ledger, facts.test, facts.agents_per_scenario, todo))
        summary = _run_planned(plan, ledger, notes, runner, tracking, callbacks, request.rerun,
                               budget)
    if budget is not None:
        summary["budget"] = budget_report(plan, ledger, facts, command)
    return summary


def progress_of(plan: Plan, ledger: Ledger, facts: StoreFacts | None = None) -> dict:
    """What `sweep status` says of a sweep from its storage alone: stages done and left, the
    estimate of the rest on one worker (test scenes from `facts`, else from the store where it
    is here, else from the stages' own limits), and the command that ran it last (which
    resumes it)."""
    statuses = stage_statuses(plan, ledger)
    left = {k: plan.stages[k] for k, s in statuses.items() if s != "done"}
    if facts is None:
        try:
            facts = store_facts(plan.store, ledger.root) if "://" in plan.store or Path(
                plan.store).exists() else None
        except (SpecError, StorageError, OSError):
            facts = None
    test = facts.test if facts else max((n.spec.limit or 0 for n in plan.stages.values()
                                         if n.kind in ("eval", "realism")), default=0)
    agents = facts.agents_per_scenario if facts else 1.0
    hours = sum(stage_seconds(plan, ledger, test, agents, left).values()) / 3600.0
    last = ledger.read_object(LAST_RUN) or {}
    return {"done": len(statuses) - len(left), "left": len(left),
            "hours_left_serial": round(hours, 2), "resume": last.get("command")}


def check_storage(ledger: Ledger) -> None:
    """Storage reachable and writable, before anything is written: a local folder by a probe
    in its nearest existing ancestor, an object store by a probe object (removed again)."""
    try:
        if ledger.storage.is_local:
            probe_writable(nearest_existing(ledger.storage.base))
        else:
            ledger.storage.check_writable()
    except OSError as exc:
        raise StorageError(f"storage {ledger.storage.uri} is not writable: "
                           f"{exc.strerror or exc}") from None


def budget_report(plan: Plan, ledger: Ledger, facts: StoreFacts, command: str) -> dict:
    """What a budgeted run leaves (`progress_of`), the command that resumes it (the same
    one), and the line that says so."""
    progress = {**progress_of(plan, ledger, facts), "resume": command}
    total = progress["done"] + progress["left"]
    return {**progress, "line": f"budget: {progress['done']} of {total} stages done, "
                                f"{progress['left']} left (~{progress['hours_left_serial']:.1f} h "
                                f"on one worker); resume with: {command}"}


def _run_planned(plan: Plan, ledger: Ledger, notes: list[str], runner, tracking,
                 callbacks: SweepCallbacks, rerun_kinds, budget: Budget | None = None) -> dict:
    def on_result(result) -> None:
        if tracking and result.status == "done":
            tracking.log(result.key)
        if callbacks.on_line:
            callbacks.on_line(_result_line(plan, ledger, result))

    status = "FAILED"
    try:
        with sigterm_as_interrupt():
            ledger.save_plan(plan)
            notes += start_reruns(plan, ledger, rerun_kinds)
            for key in plan.order():  # progress of an attempt killed earlier is not "running"
                if ledger.status(key) != "done":
                    if not _resumable_progress(plan, ledger, key):
                        ledger.clear_progress(key)
                elif tracking:
                    tracking.log(key)  # finished elsewhere, or while a driver was killed
            outcome = run_plan(plan, ledger, runner,
                               ppo_cpus=plan.scale_spec.get("num_cpus_per_ppo", 1),
                               on_poll=callbacks.on_poll, on_result=on_result, budget=budget)
        finish_reruns(plan, ledger)
        status = "FINISHED" if not outcome.count("failed") else "FAILED"
        if outcome.count("deferred") or outcome.count("paused"):
            status = "KILLED"  # stopped at the budget: resumed later
    except KeyboardInterrupt:
        status = "KILLED"
        if tracking:  # what finished before the interrupt reaches MLflow now, not next time
            with contextlib.suppress(Exception):
                for key in plan.order():
                    if ledger.status(key) == "done":
                        tracking.log(key)
        raise
    finally:
        if runner:
            runner.shutdown()
        if tracking:
            tracking.close(status)
    return sweep_summary(plan, ledger, outcome, notes, tracking.logged if tracking else 0)


def _resumable_progress(plan: Plan, ledger: Ledger, key: str) -> bool:
    """A PPO stage's last progress is kept while storage holds its resumable state (the cost
    model counts the steps it has left)."""
    return plan.stages[key].kind == "ppo" and ledger.status(key) == "partial"


def collect_garbage(sweep_dir: Path, dry_run: bool = False, command: str = "spiced sweep gc",
                    on_note: Callable[[str], None] | None = None,
                    storage: str | None = None) -> dict:
    """Remove (or with `dry_run` only list) the stage folders the plan does not refer to
    (left by cells that changed), in storage and in the working copy, holding the sweep's
    lock; links are removed, never followed. A dry run takes no lock and writes nothing.
    -> what and how much."""
    ledger = open_ledger(sweep_dir, storage)
    plan = ledger.require_plan()
    lock = (contextlib.nullcontext() if dry_run
            else ledger.driver_lock(command, on_note or (lambda line: None)))
    with lock:
        unused = sorted(k for k in ledger.stage_keys() if k not in plan.stages)
        sizes = {key: ledger.stored_bytes(key) for key in unused}  # links count as nothing
        if not dry_run:
            for key in unused:
                ledger.storage.delete_tree(f"{dirs.STAGES}/{key}")
                if ledger.remote and ledger.stage_dir(key).exists():
                    Storage(ledger.root).delete_tree(f"{dirs.STAGES}/{key}")
    return {"sweep_dir": ledger.where, "dry_run": dry_run, "stages": sorted(sizes),
            "bytes": sum(sizes.values()), "kept": len(plan.stages)}


def _result_line(plan: Plan, ledger: Ledger, result) -> str:
    node = plan.stages[result.key]
    cells = plan.cells_of(result.key)
    where = cells[0] + (f" (+{len(cells) - 1})" if len(cells) > 1 else "") if cells else ""
    extra = f": {result.error}" if result.error else ""
    log = f" (log {ledger.log_path(result.key)})" if result.status == "failed" else ""
    return f"{result.status:8s} {node.kind:5s} {result.key} {where}{extra}{log}"


def sweep_summary(plan: Plan, ledger: Ledger, outcome, notes: list[str], logged: int) -> dict:
    failures = [{"key": k, "kind": plan.stages[k].kind, "cells": plan.cells_of(k),
                 "error": r.error, "log": str(ledger.log_path(k))}
                for k, r in outcome.results.items() if r.status == "failed"]
    return {"sweep_dir": str(ledger.root), "storage": ledger.where, "grids": plan.grids,
            "scale": plan.scale, "cells": len(plan.cells), "stages": len(plan.stages),
            "already_done": len(outcome.skipped_done) + outcome.count("kept"),
            "ran": outcome.count("done"),
            "failed": len(failures), "skipped": outcome.count("skipped"),
            "cancelled": outcome.count("cancelled"), "deferred": outcome.count("deferred"),
            "paused": outcome.count("paused"), "seconds": round(outcome.seconds, 1),
            "mlflow_runs_logged": logged, "notes": notes, "failures": failures}


def spec_summary(spec: FrozenSpec) -> str:
    """A short description of a stage spec for the plan table."""
    kind = spec.kind  # type: ignore[attr-defined]
    if kind == "demos":
        return f"{_budget(spec)} {spec.agents} demos"
    if kind == "bc":
        return f"BC {spec.bc.max_epochs} epochs"
    if kind == "ppo":
        p = spec.ppo
        maps = f", {p.train_scenarios} maps" if p.train_scenarios else ""
        if p.training_scenes != "store":
            maps = f", {p.train_scenarios} {p.training_scenes} scenes"
        return (f"PPO {p.network} {p.total_steps:,} steps, kl {p.kl_coef:g}, "
                f"{p.co_players}, seed {p.seed}{maps}")
    if kind == "interactive":
        return f"interactive subset, top {spec.top} scenes"
    if kind == "realism":
        return f"realism, {spec.limit or 'all'} scenes x {spec.rollouts}"
    made = "" if getattr(spec, "scenes", "store") == "store" else f" {spec.scenes}"
    split = "" if spec.split == "test" else f" {spec.split}"
    return f"eval {spec.mode}, {spec.limit or 'all'}{made}{split} scenes x {spec.rollouts}"
