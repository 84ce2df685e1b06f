"""`spiced sweep GRID STORE ...`, `spiced sweep status DIR` and `spiced sweep gc DIR`: the
paper's grids on Ray.

`spiced sweep GRID STORE ...` is short for `spiced sweep run GRID STORE ...`.
"""

from __future__ import annotations

import contextlib
import sys
from enum import StrEnum
from pathlib import Path
from typing import Annotated, get_args

import typer

from experiments.pipeline import directories as dirs
from experiments.pipeline import limits, vocabulary
from experiments.pipeline.tracking import check_reachable, resolve_tracking_uri
from spiced_cli.options import (
    JsonFlag,
    check_output_dir,
    count_option,
    group_with_default,
    print_json,
)

# The stage kinds, for the repeatable --rerun (Typer takes an Enum, not a Literal, in a list).
StageKind = StrEnum("StageKind", {kind: kind for kind in get_args(vocabulary.StageKind)})


StorageUri = Annotated[str | None, typer.Option(
    "--storage", metavar="URI",
    help="Where the sweep's record of truth lives: a folder, file://, s3://bucket/prefix "
         "(AWS_* variables, AWS_ENDPOINT_URL for MinIO/R2/Ceph), gs://, hdfs://; the sweep "
         "directory is then a working copy that may be deleted at any time.")]
SweepDirArg = Annotated[Path | None, typer.Argument(
    help="A sweep directory (with --storage: the working copy; optional).")]

sweep_app = typer.Typer(cls=group_with_default("run", named_by_argument=True),
                        no_args_is_help=True,
                        help="Sweeps: the paper's grids as stages on Ray (resumable, tracked).")


@sweep_app.command("run")
def sweep_run(
    grid: Annotated[vocabulary.GridName, typer.Argument(help="The paper's grid to run.")],
    store: Annotated[Path, typer.Argument(help="Scenario store the grid trains and tests on.")],
    scale: Annotated[str, typer.Option(
        "--scale", metavar="smoke|small|paper|FILE",
        help="smoke (minutes), small (hours on a CPU), paper (a GPU cluster), or a scale file "
             "(.toml/.yaml/.json of sweeps.paper.ScaleSpec fields).")] = "smoke",
    seeds: Annotated[int, count_option(
        "--seeds", "Seeds per cell (0..N-1).", high=limits.SWEEP_SEEDS_MAX)] = 1,
    out: Annotated[Path | None, typer.Option(
        "--out", help="Sweep directory (default runs/sweeps/GRID-SCALE); an existing one is "
                      "resumed (finished stages are skipped).")] = None,
    address: Annotated[str | None, typer.Option(
        "--address", help="Ray cluster to join (host:port); default: a local Ray.")] = None,
    num_cpus: Annotated[int | None, count_option(
        "--num-cpus", "CPUs of the local Ray (default: all).", high=limits.THREADS_MAX)] = None,
    plan_only: Annotated[bool, typer.Option(
        "--plan", metavar="",
        help="Print cells, stages, status and cost; run nothing.")] = False,
    allow_short: Annotated[bool, typer.Option(
        "--allow-short", metavar="",
        help="Take what the store holds where a budget exceeds it.")] = False,
    add: Annotated[bool, typer.Option(
        "--add", metavar="",
        help="Add this grid to a sweep directory that holds another grid.")] = False,
    rerun: Annotated[list[StageKind] | None, typer.Option(
        "--rerun",
        help="Run every stage of this kind again, once, and the stages downstream of them "
             "(repeatable; an interrupted rerun asked for again continues, never restarts).")]
    = None,
    tracking_uri: Annotated[str | None, typer.Option(
        "--tracking-uri", help="MLflow tracking URI or SQLite file; default: no tracking.")]
    = None,
    max_retries: Annotated[int, typer.Option(
        "--max-retries", min=0, max=limits.RETRIES_MAX,
        help="Retries of a stage whose worker died for a system reason (killed, out of "
             "memory, node lost); a stage that raised is not retried.")] = 1,
    storage: StorageUri = None,
    budget: Annotated[str | None, typer.Option(
        "--budget", metavar="DURATION",
        help="Launch no stage that cannot finish within this (e.g. 2h30m, 45m); at its end "
             "running PPO stages publish their state and stop; exit 0 with the resume line.")]
    = None,
    json_output: JsonFlag = False,
) -> None:
    """Run a grid's missing stages (skipping finished ones) and track them in MLflow."""
    from sweeps.driver import SweepCallbacks, SweepRequest, plan_sweep, run_sweep
    from sweeps.ledger import SweepError
    from sweeps.storage import StorageError

    budget_s = parse_duration(budget, "--budget") if budget is not None else None
    request = SweepRequest(grid, store, scale, seeds, out, allow_short, add,
                           tuple(k.value for k in rerun or ()), storage, budget_s)
    if plan_only:
        plan, ledger, notes = plan_sweep(request)
        _show_plan(plan, ledger, request, notes, json_output)
        return
    check_output_dir(request.root if out is None else out, "--out")
    live = None if json_output or not sys.stderr.isatty() else _LiveStages()
    callbacks = SweepCallbacks(on_poll=live.update if live else None,
                               on_line=None if json_output else _print_line,
                               on_note=_print_line)
    command = _command_line()
    try:
        # Ray's driver prints cluster notices (a worker that died) to stdout: they go to
        # stderr, so stdout holds the summary alone (`--json` stays parseable).
        with contextlib.redirect_stdout(sys.stderr):
            summary = run_sweep(request, address, num_cpus, tracking_uri, callbacks,
                                max_retries, command)
    except KeyboardInterrupt as exc:
        if live:
            live.stop()
            live = None
        finished = getattr(exc, "finished", 0)
        print(f"interrupted: {finished} stage(s) of this run finished and are kept, the "
              f"running ones were stopped; resume with: {command}", file=sys.stderr,
              flush=True)
        raise typer.Exit(130) from None
    except StorageError as exc:
        if live:
            live.stop()
            live = None
        raise StorageError(f"{exc}; the finished stages are kept in storage; once it is back, "
                           f"resume with: {command}") from None
    finally:
        if live:
            live.stop()
    if json_output:
        print_json(summary)
    else:
        _print_summary(summary)
    if "budget" in summary and not json_output:
        print(summary["budget"]["line"])
    if summary["failed"]:
        raise SweepError(f"{summary['failed']} stage(s) failed; their logs are listed above")


@sweep_app.command("status")
def sweep_status(
    sweep_dir: SweepDirArg = None,
    storage: StorageUri = None,
    json_output: JsonFlag = False,
) -> None:
    """Cells and stages of a sweep with their status (done, missing, stale ...), from its
    storage alone with --storage (on any machine); --json adds the bytes storage holds per
    stage and the trained policies."""
    from sweeps.costs import stage_statuses
    from sweeps.driver import open_ledger, progress_of

    ledger = open_ledger(_work_dir(sweep_dir, storage), storage)
    plan = ledger.require_plan()
    statuses = stage_statuses(plan, ledger)
    progress = progress_of(plan, ledger)
    if json_output:
        stored = {key: ledger.stored_bytes(key) for key in plan.order()}
        print_json({"sweep_dir": ledger.where, "grids": plan.grids,
                    "scale": plan.scale, "stages": statuses,
                    "cells": _cell_states(plan, statuses),
                    "stored_bytes": stored, "stored_bytes_total": sum(stored.values()),
                    "policies": _policies(plan, ledger, statuses), "progress": progress})
        return
    title = f"{ledger.where}: {', '.join(plan.grids)}, scale {plan.scale}"
    _print_cell_table(plan, statuses, title)
    _print_stage_table(plan, ledger, statuses, "stages")
    counts: dict[str, int] = {}
    for state in statuses.values():
        counts[state] = counts.get(state, 0) + 1
    print(", ".join(f"{n} {state}" for state, n in sorted(counts.items())))
    if progress["left"]:
        resume = f"; resume with: {progress['resume']}" if progress["resume"] else ""
        print(f"{progress['done']} of {progress['done'] + progress['left']} stages done, "
              f"{progress['left']} left (~{progress['hours_left_serial']:.1f} h on one "
              f"worker){resume}")


@sweep_app.command("log")
def sweep_log(
    sweep_dir: SweepDirArg = None,
    storage: StorageUri = None,
    tracking_uri: Annotated[str, typer.Option(
        "--tracking-uri", help="MLflow tracking URI or SQLite file to log into.")] = ...,
    json_output: JsonFlag = False,
) -> None:
    """Log every stage finished in storage that the tracking server does not hold yet (one
    parent for the sweep, one child per stage); run twice, it logs nothing new."""
    from sweeps.driver import log_sweep

    check_reachable(resolve_tracking_uri(tracking_uri))
    result = log_sweep(storage, _work_dir(sweep_dir, storage), tracking_uri)
    if json_output:
        print_json(result)
        return
    print(f"{result['storage']}: {result['done']} of {result['stages']} stages done; "
          f"{result['logged']} logged to {result['tracking_uri']} now")


@sweep_app.command("gc")
def sweep_gc(
    sweep_dir: SweepDirArg = None,
    storage: StorageUri = None,
    dry_run: Annotated[bool, typer.Option(
        "--dry-run", metavar="", help="List what would go; remove nothing.")] = False,
    json_output: JsonFlag = False,
) -> None:
    """Remove the stage folders no plan in the directory refers to; say how much it frees."""
    from sweeps.driver import collect_garbage

    result = collect_garbage(_work_dir(sweep_dir, storage), dry_run, _command_line(),
                             _print_line, storage)
    if json_output:
        print_json(result)
        return
    verb = "would free" if dry_run else "freed"
    print(f"{result['sweep_dir']}: {len(result['stages'])} stage folder(s) no plan refers to, "
          f"{verb} {result['bytes'] / 1e6:.1f} MB; {result['kept']} planned stage(s) kept")
    for key in result["stages"]:
        print(f"  {'would remove' if dry_run else 'removed'} stages/{key}")


def _work_dir(sweep_dir: Path | None, storage: str | None) -> Path:
    """The working copy: the directory given, or (a sweep read from storage) a cache folder
    of its own, so that reading a sweep's storage never writes into a directory by chance."""
    if sweep_dir is not None:
        return sweep_dir
    if storage is None:
        raise typer.BadParameter("give a sweep directory or --storage URI")
    from sweeps.storage import storage_cache

    return storage_cache(storage)


def _policies(plan, ledger, statuses) -> list[dict]:
    """The trained policies a sweep holds (done PPO and BC stages): cell, kind, where."""
    policies = []
    for key, state in statuses.items():
        node = plan.stages[key]
        if state != "done" or node.kind not in ("ppo", "bc"):
            continue
        rel = f"{dirs.RUN_DIR}/{dirs.RUN_CHECKPOINT}" if node.kind == "ppo" else dirs.ANCHOR
        policies.append({"key": key, "kind": node.kind, "cells": plan.cells_of(key),
                         "checkpoint": f"{ledger.where.rstrip('/')}/{dirs.STAGES}/{key}/"
                                       f"{dirs.STAGE_OUT}/{rel}"})
    return policies


def parse_duration(text: str, flag: str) -> float:
    """'2h30m', '45m', '90s', '1.5h' -> seconds; anything else -> one-line error."""
    import re

    parts = re.fullmatch(r"\s*(?:(\d+(?:\.\d+)?)h)?\s*(?:(\d+(?:\.\d+)?)m)?\s*"
                         r"(?:(\d+(?:\.\d+)?)s)?\s*", text.lower())
    if not text.strip() or parts is None or not any(parts.groups()):
        raise typer.BadParameter(f"{text!r} is not a duration like 2h30m, 45m or 90s",
                                 param_hint=flag)
    hours, minutes, seconds = (float(g) if g else 0.0 for g in parts.groups())
    total = hours * 3600 + minutes * 60 + seconds
    if not 0 < total <= 365 * 86400:
        raise typer.BadParameter(f"{text!r} must be more than 0 s and at most a year",
                                 param_hint=flag)
    return total


def _cell_states(plan, statuses) -> dict[str, str]:
    out = {}
    for cell in plan.cells:
        states = {statuses[k] for k in cell.stages.values()}
        out[cell.name] = "done" if states == {"done"} else (
            "failed" if "failed" in states else "incomplete")
    return out


def _show_plan(plan, ledger, request, notes, json_output: bool) -> None:
    from sweeps.costs import plan_cost, stage_statuses
    from sweeps.driver import store_facts
    from sweeps.rerun import planned_reruns

    facts = store_facts(request.store)
    reruns = planned_reruns(plan, ledger, request.rerun)
    forgotten = frozenset(k for keys in reruns.values() for k in keys)
    statuses = {k: "rerun" if k in forgotten else s
                for k, s in stage_statuses(plan, ledger).items()}
    cost = plan_cost(plan, ledger, facts.test, facts.agents_per_scenario, forgotten)
    if json_output:
        print_json({"sweep_dir": str(ledger.root), "plan": plan.to_json(), "status": statuses,
                    "cost": cost, "notes": notes, "rerun": reruns})
        return
    from rich.console import Console

    console = Console()
    _print_cell_table(plan, statuses, f"{', '.join(plan.grids)} at scale {plan.scale}: "
                                      f"{len(plan.cells)} cells, {len(plan.stages)} stages "
                                      f"(each shared stage once)")
    _print_stage_table(plan, ledger, statuses, "stages")
    for note in notes:
        console.print(note)
    console.print(f"to run: {cost['to_run']} of {cost['stages']} stages; "
                  f"{cost['train_agent_steps']:,} training + {cost['eval_agent_steps']:,} "
                  f"evaluation agent steps; ~{cost['hours_serial']:.2f} h on one worker "
                  f"(BC {cost['bc_hours']:.2f} h, realism {cost['realism_hours']:.2f} h) at "
                  + ", ".join(f"{rate:,} training steps/s {kind} ({cost['rate_source'][kind]})"
                              for kind, rate in cost["train_steps_per_s"].items()))
    console.print(f"sweep directory: {ledger.root}")


def _print_cell_table(plan, statuses, title: str) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    for column in ("cell", "stages", "status"):
        table.add_column(column, no_wrap=column == "cell")
    for cell, state in zip(plan.cells, _cell_states(plan, statuses).values(), strict=True):
        table.add_row(cell.name, str(len(cell.stages)), state)
    Console().print(table)


def _print_stage_table(plan, ledger, statuses, title: str) -> None:
    from rich.console import Console
    from rich.table import Table

    from sweeps.driver import spec_summary

    table = Table(title=title)
    for column in ("key", "kind", "what", "cells", "status"):
        table.add_column(column, no_wrap=column == "key")
    for key, status in statuses.items():
        node = plan.stages[key]
        table.add_row(key, node.kind, spec_summary(node.spec), str(len(plan.cells_of(key))),
                      status)
    Console().print(table)


def _command_line() -> str:
    """This command as a user would type it again (`spiced sweep ...`)."""
    import shlex

    return shlex.join(["spiced", *sys.argv[1:]])


def _print_line(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _print_summary(summary: dict) -> None:
    print(f"sweep {summary['sweep_dir']}: {summary['stages']} stages of {summary['cells']} "
          f"cells; {summary['already_done']} already done, {summary['ran']} ran, "
          f"{summary['failed']} failed, {summary['skipped']} skipped"
          + "".join(f", {summary[k]} {k}" for k in ("deferred", "paused") if summary.get(k))
          + " "
          f"({summary['seconds']:.0f} s; {summary['mlflow_runs_logged']} MLflow runs logged)")
    for note in summary["notes"]:
        print(note)
    for failure in summary["failures"]:
        print(f"failed {failure['kind']} {failure['key']}: {failure['error']} "
              f"(log {failure['log']})")


class _LiveStages:
    """A rich live table of the stages that are not done (queued, running with progress)."""

    def __init__(self):
        import time

        from rich.console import Console
        from rich.live import Live

        self.live = Live(console=Console(stderr=True), refresh_per_second=2, transient=True)
        self.started = time.time()
        self.live.start()

    def update(self, states, progress) -> None:
        import time

        from rich.table import Table

        counts: dict[str, int] = {}
        for state in states.values():
            counts[state] = counts.get(state, 0) + 1
        elapsed = time.time() - self.started
        table = Table(title=", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
                      + f"  ({elapsed:.0f} s)")
        for column in ("stage", "state", "progress"):
            table.add_column(column)
        for key, state in states.items():
            if state in ("running", "queued"):
                table.add_row(key, state, _progress_text(progress.get(key)))
        self.live.update(table)

    def stop(self) -> None:
        self.live.stop()


def _progress_text(row: dict | None) -> str:
    if not row or "total" not in row:
        return row.get("phase", "") if row else ""
    share = row["done"] / max(1, row["total"])
    extra = "".join(f", {k} {row[k]:.3g}" for k in ("score", "steps_per_s", "val_within5")
                    if isinstance(row.get(k), int | float))
    return f"{share:4.0%} of {row['total']:,} {row['unit']}{extra}"
