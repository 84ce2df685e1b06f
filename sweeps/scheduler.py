"""Runs a plan's missing stages as Ray tasks, locally or on a cluster (the only user of ray).

Each stage is one Ray task with declared resources (CPUs; GPUs when the cluster has them), its
inputs' tasks passed as object refs so Ray orders them, and `max_retries` (`--max-retries`,
default 1) for system failures (a worker or node that dies, a worker killed for memory). The
task does the stage's work in the worker and writes the ledger itself (outputs, then
`done.json`), so the sweep directory must be on storage every node sees.
Application errors are not retried: the task writes `failed.json` and returns, its dependents
return "skipped" without running, and the rest of the grid goes on.

Only the driver writes to MLflow (see `run_sweep`): workers return their results.
"""

from __future__ import annotations

import contextlib
import os
import re
import socket
import sys
import time
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from experiments.pipeline.checkpoints import git_revision, package_versions
from experiments.stages import (
    StageContext,
    compact_outputs,
    parse_stage,
    run_stage,
    set_thread_counts,
)
from sim.data.store import ScenarioStore
from sweeps.grids import Plan, StageNode
from sweeps.ledger import Ledger, SweepError
from sweeps.storage import Storage, fetch_tree

WORK_DIR_ENV = "SPICED_WORK_DIR"  # a node's own working copy (node-local disk), if it sets one
STORE_CACHE = ".stores"  # a store given as a URI is copied into the working copy here

POLL_S = 0.5
# GPU share per kind on a cluster with GPUs: PPO and BC train on CUDA; demonstrations, the
# interactive filter, evaluation and realism rollouts run on the CPU, so they ask for none.
GPU_SHARE = {"ppo": 1.0, "bc": 0.5, "eval": 0.0, "demos": 0.0, "interactive": 0.0,
             "realism": 0.0}


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM stopped the driver; `finished`: stages marked done before it."""

    def __init__(self, finished: int = 0):
        super().__init__(finished)
        self.finished = finished


@dataclass
class StageResult:
    """What one stage's task returns to the driver."""

    key: str
    status: str  # done | kept | failed | skipped | cancelled | deferred | paused (sweeps.driver)
    error: str | None = None
    record: dict | None = None


@dataclass
class SweepOutcome:
    """The statuses of every stage of a plan after a run."""

    results: dict[str, StageResult] = field(default_factory=dict)
    skipped_done: list[str] = field(default_factory=list)
    seconds: float = 0.0

    def count(self, status: str) -> int:
        return sum(r.status == status for r in self.results.values())


def stage_resources(node: StageNode, ppo_cpus: int, cluster_cpus: float,
                    cluster_gpus: float) -> tuple[int, float]:
    """(CPUs, GPUs) a stage asks Ray for: PPO `ppo_cpus` (at most the cluster's), others 1;
    a share of a GPU when the cluster has any."""
    cpus = max(1, min(ppo_cpus, int(cluster_cpus))) if node.kind == "ppo" else 1
    gpus = GPU_SHARE[node.kind] if cluster_gpus >= 1 else 0.0
    return cpus, gpus


def execute_stage(work: str, storage_uri: str, node_json: dict, key: str, num_cpus: int,
                  device: str, *upstream: StageResult, driver_revision: str = "unknown",
                  deadline_unix_s: float | None = None, estimate_s: float = 0.0) -> StageResult:
    """The body of a stage's Ray task: fetch what it reads from storage into this node's
    working copy (`work`, or `$SPICED_WORK_DIR` where a node sets it), run it there, publish
    its outputs, then its done record; never raise for the stage's own errors (they become
    `failed.json`). A stage that the budget cannot fit (`estimate_s` past `deadline_unix_s`)
    does not start ("deferred"); a PPO stage still running at the deadline publishes its
    resumable state and stops ("paused"). Each task runs in a fresh worker process
    (`max_calls=1`), so the code it imports is the checkout's at its start, and that is the
    revision recorded beside its outputs; a worker whose revision is not the driver's refuses
    the stage (a retry after a checkout changed would run new code on old arguments)."""
    import ray

    blocked = [u for u in upstream if u.status not in ("done", "kept")]
    if blocked:
        return StageResult(key, "skipped", f"input stage {blocked[0].key} {blocked[0].status}")
    ledger = Ledger(os.environ.get(WORK_DIR_ENV) or work, Storage(storage_uri))
    if ledger.status(key) == "done":  # submitted after an input that reran: still what it read
        return StageResult(key, "kept", "its inputs hold what it read", ledger.done_record(key))
    if deadline_unix_s is not None and time.time() + estimate_s > deadline_unix_s:
        return StageResult(key, "deferred", f"needs ~{estimate_s / 60:.0f} min, past the budget")
    node = StageNode(key, parse_stage(node_json["spec"]), dict(node_json["inputs"]))
    recorded = provenance()
    if "unknown" not in (driver_revision, recorded["git_revision"]) \
            and driver_revision != recorded["git_revision"]:
        message = (f"RevisionMismatch: the worker's checkout is at {recorded['git_revision']}, "
                   f"the driver's at {driver_revision}: rerun the sweep once every node has "
                   f"the driver's checkout")
        ledger.mark_failed(node, message)
        return StageResult(key, "failed", message)
    out = ledger.prepare(node)
    ledger.report_progress(key, {"phase": "starting"})
    plan = ledger.load_plan()
    started = time.time()
    set_thread_counts(num_cpus)
    ledger.log_path(key).parent.mkdir(parents=True, exist_ok=True)
    with open(ledger.log_path(key), "a") as log, contextlib.redirect_stdout(log), \
            contextlib.redirect_stderr(log):
        node_id = ray.get_runtime_context().get_node_id()
        print(f"== stage {key} ({node.kind}) on {os.uname().nodename}, Ray node {node_id}, "
              f"pid {os.getpid()}, {num_cpus} CPU(s), {device}, working copy {ledger.root}",
              flush=True)
        try:
            store = working_store(plan, ledger)
            inputs = {role: fetch_input(ledger, plan, k, store, num_cpus, device)
                      for role, k in node.inputs.items()}
            ctx = StageContext(store, inputs, out, num_cpus, device,
                               lambda row: ledger.report_progress(key, row),
                               should_stop=lambda: deadline_unix_s is not None
                               and time.time() >= deadline_unix_s,
                               on_checkpoint=lambda: ledger.publish_resumable(key, node.kind))
            metrics = run_stage(node.spec, ctx)
            if metrics.get("interrupted"):
                print("stopped at the budget: resumable state published", flush=True)
            elif ledger.remote:
                compact_outputs(node.kind, out)
        except Exception as exc:  # the stage's own failure: recorded, the grid goes on
            traceback.print_exc(file=log)
            message = f"{type(exc).__name__}: {exc}".splitlines()[0][:500]
            log.flush()
            ledger.mark_failed(node, message)
            return StageResult(key, "failed", message)
    if metrics.get("interrupted"):
        ledger.mark_paused(node)
        return StageResult(key, "paused", "stopped at the budget")
    record = ledger.mark_done(node, metrics, time.time() - started,
                              {**recorded, "ray_node": node_id})
    return StageResult(key, "done", record=record)


def working_store(plan, ledger: Ledger) -> Path:
    """The plan's scenario store as a local folder: the path itself, or (a URI) a copy in the
    working copy, checked against the plan's content digest."""
    if "://" not in plan.store:
        return Path(plan.store)

    def check(folder: Path) -> None:
        digest = ScenarioStore(folder).content_digest()
        if digest != plan.store_digest:
            raise SweepError(f"the store at {plan.store} has content digest {digest[:12]}, "
                             f"the sweep was planned on {plan.store_digest[:12]}")

    return fetch_tree(plan.store, ledger.root / STORE_CACHE / plan.store_digest[:16], check)


def fetch_input(ledger: Ledger, plan, key: str, store: Path, num_cpus: int,
                device: str) -> Path:
    """An input stage's outputs in the working copy (fetched from storage; what storage keeps
    as digests only is recomputed from the store and checked)."""
    node = plan.stages[key]

    def recompute(scratch: Path) -> None:
        inputs = {role: fetch_input(ledger, plan, k, store, num_cpus, device)
                  for role, k in node.inputs.items()}
        print(f"recomputing the {node.kind} outputs of input {key} from the store", flush=True)
        run_stage(node.spec, StageContext(store, inputs, scratch, num_cpus, device))

    return ledger.fetch_outputs(key, recompute)


@contextlib.contextmanager
def _stderr_silenced():
    """File descriptor 2 goes to /dev/null (C++ code writes there, not to sys.stderr)."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def check_reachable(address: str, timeout_s: float = 3.0) -> None:
    """Fail fast on a cluster address nothing listens at (Ray itself retries for minutes)."""
    if address == "auto":
        return
    hostport = address.removeprefix("ray://").rsplit("/", 1)[0]
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise SweepError(f"--address {address!r} is not HOST:PORT (e.g. 10.0.0.5:6379)")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s) as conn:
            speaks = _speaks_grpc(conn, timeout_s)
    except OSError as exc:
        raise SweepError(f"cannot reach a Ray cluster at {address}: "
                        f"{exc.strerror or exc}") from exc
    if not speaks:
        raise SweepError(f"{address} accepts connections but does not answer as a Ray cluster "
                         f"does (gRPC) within {timeout_s:g} s: is it the head node's port "
                         f"(`ray start --head --port`)?")


# HTTP/2's client preface and an empty SETTINGS frame: Ray's GCS and its client server speak
# gRPC, which answers with a SETTINGS frame of its own (frame type 4 in byte 3 of the header).
HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"
HTTP2_SETTINGS = 4


def _speaks_grpc(conn: socket.socket, timeout_s: float) -> bool:
    """Whether the peer answers an HTTP/2 preface with a SETTINGS frame within `timeout_s`."""
    conn.settimeout(timeout_s)
    try:
        conn.sendall(HTTP2_PREFACE)
        header = b""
        while len(header) < 9:
            chunk = conn.recv(9 - len(header))
            if not chunk:
                return False
            header += chunk
    except (TimeoutError, ConnectionError):
        return False
    return header[3] == HTTP2_SETTINGS


class RayRunner:
    """Starts (or joins) Ray and submits stages; `shutdown` on exit."""

    def __init__(self, address: str | None, num_cpus: int | None, max_retries: int = 1):
        import ray

        self.ray = ray
        self.max_retries = max_retries
        self.revision = git_revision()
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        kwargs = {"include_dashboard": False, "log_to_driver": False,
                  "configure_logging": True, "logging_level": "ERROR"}
        if address:
            check_reachable(address)
        try:
            with _stderr_silenced():  # Ray's C++ core warns on stderr while it connects
                if address:
                    ray.init(address=address, **kwargs)
                else:  # "local": a private instance even where `ray start` runs a cluster
                    ray.init(address="local", num_cpus=num_cpus, **kwargs)
        except Exception as exc:  # ray raises ConnectionError, RuntimeError, ValueError ...
            where = f"Ray cluster at {address}" if address else "a local Ray instance"
            raise SweepError(f"cannot start or join {where}: "
                            f"{' '.join(str(exc).split())[:300]}") from exc
        resources = ray.cluster_resources()
        self.cpus = float(resources.get("CPU", 1))
        self.gpus = float(resources.get("GPU", 0))
        self._remote = ray.remote(max_calls=1)(execute_stage)

    def submit(self, ledger: Ledger, node: StageNode, resources: tuple[int, float],
               upstream: list, budget: Budget | None = None):
        cpus, gpus = resources
        device = "cuda" if gpus > 0 else "cpu"
        # max_retries counts system failures only (a worker killed, out of memory, a node
        # lost); a stage that raised wrote failed.json and returned, so it is not retried.
        task = self._remote.options(num_cpus=cpus, num_gpus=gpus, max_retries=self.max_retries,
                                    retry_exceptions=False, name=f"stage-{node.kind}-{node.key}")
        return task.remote(str(ledger.root), ledger.storage.uri, node.to_json(), node.key,
                           cpus, device, *upstream, driver_revision=self.revision,
                           deadline_unix_s=budget.deadline_unix_s if budget else None,
                           estimate_s=budget.estimates_s.get(node.key, 0.0) if budget else 0.0)

    def wait(self, refs: list, timeout_s: float) -> list:
        ready, _ = self.ray.wait(refs, num_returns=len(refs), timeout=timeout_s,
                                 fetch_local=True)
        return ready

    def get(self, ref, key: str) -> StageResult:
        try:
            return self.ray.get(ref)
        except self.ray.exceptions.TaskCancelledError:
            return StageResult(key, "cancelled", "cancelled")
        except self.ray.exceptions.RayError as exc:  # worker or node died past its retries
            return StageResult(key, "failed", ray_error_text(exc))

    def cancel(self, refs: list) -> None:
        for ref in refs:
            with contextlib.suppress(Exception):
                self.ray.cancel(ref, force=True)

    def shutdown(self) -> None:
        with contextlib.suppress(Exception):
            self.ray.shutdown()


@dataclass(frozen=True)
class Budget:
    """A sweep's time budget: when it ends, and each stage's estimated seconds."""

    deadline_unix_s: float
    estimates_s: Mapping[str, float]


def run_plan(plan: Plan, ledger: Ledger, runner: RayRunner | None,
             ppo_cpus: int = 1,
             on_poll: Callable[[Mapping[str, str], Mapping[str, dict]], None] | None = None,
             on_result: Callable[[StageResult], None] | None = None,
             budget: Budget | None = None) -> SweepOutcome:
    """Submit every stage that is not done, in dependency order; wait for all. With a
    `budget`, a stage that cannot finish by its deadline does not start ("deferred"), a PPO
    stage running at the deadline stops ("paused"), and their dependents are skipped.

    `on_poll(states, progress)` is called about twice a second with each stage's state
    (queued, running, done, failed, skipped) and the running stages' last progress reports;
    `on_result` once per finished task, in the driver (it logs
    to MLflow). Ctrl-C cancels the running tasks: nothing half-written is marked done.
    `runner` may be None when every stage is done.
    """
    started = time.time()
    outcome = SweepOutcome()
    refs: dict[str, object] = {}
    states: dict[str, str] = {}
    for key in plan.order():
        # A done stage whose input runs again is submitted after it: once the input is done,
        # the stage's task reruns it if the input changed, and keeps it if not.
        if ledger.status(key) == "done" and not any(k in refs for k in
                                                    plan.stages[key].inputs.values()):
            outcome.skipped_done.append(key)
            states[key] = "done"
            continue
        node = plan.stages[key]
        upstream = [refs[k] for k in node.inputs.values() if k in refs]
        resources = stage_resources(node, ppo_cpus, runner.cpus, runner.gpus)
        refs[key] = runner.submit(ledger, node, resources, upstream, budget)
        states[key] = "queued"
    pending = dict(refs)
    try:
        while pending:
            # Only a stage whose inputs have finished can be running: the others are not read
            # (each read is a request on an object store).
            progress = {key: ledger.progress(key) for key in pending
                        if not any(k in pending for k in plan.stages[key].inputs.values())}
            for key, row in progress.items():
                states[key] = "running" if row else states[key]
            if on_poll:
                on_poll(states, {k: row for k, row in progress.items() if row})
            ready = set(runner.wait(list(pending.values()), POLL_S))
            for key, ref in list(pending.items()):
                if ref in ready:
                    result = runner.get(ref, key)
                    if result.status == "failed" and ledger.failure(key) is None:
                        ledger.mark_failed(plan.stages[key], result.error or "failed")
                    outcome.results[key] = result
                    states[key] = result.status
                    del pending[key]
                    if on_result:
                        on_result(result)
    except KeyboardInterrupt:
        if pending:
            runner.cancel(list(pending.values()))
        raise SweepInterrupted(outcome.count("done")) from None
    if on_poll:
        on_poll(states, {})
    outcome.seconds = time.time() - started
    return outcome


ANSI_ESCAPE = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


def ray_error_text(exc: BaseException) -> str:
    """One plain line for a stage's Ray error: a task that raised outside the stage's own
    error handling gives its cause (not Ray's traceback), and colour codes are dropped."""
    cause = getattr(exc, "cause", None)
    text = f"{type(cause).__name__}: {cause}" if isinstance(cause, Exception) else str(exc)
    return " ".join(ANSI_ESCAPE.sub("", text).split())[:500]


def provenance() -> dict:
    """Recorded beside every finished stage: the code and packages that produced it."""
    versions = package_versions()
    return {"git_revision": versions.pop("git_revision"), "versions": versions}
