"""Terminal progress of long commands on stderr (lines per epoch or update, a bar over files),
and the tracking context shared by trainers."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator


def _stderr_console():
    from rich.console import Console

    return Console(stderr=True)


def line_printer(line: Callable[[dict], str]) -> Callable[[dict], None]:
    """A callback that prints `line(row)` on stderr for each row it is given."""
    console = _stderr_console()
    return lambda row: console.print(line(row))


def _bar_columns():
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        TaskProgressColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return (TextColumn("{task.description}"), BarColumn(bar_width=30), TaskProgressColumn(),
            MofNCompleteColumn(), TextColumn("elapsed"), TimeElapsedColumn(), TextColumn("ETA"),
            TimeRemainingColumn())


@contextlib.contextmanager
def progress_bar(description: str, quiet: bool = False,
                 total: int | None = None) -> Iterator[Callable[[int, int], None] | None]:
    """A transient bar on stderr with the count, elapsed time and ETA (fits 100 columns);
    yields `update(done, total)`, or None when quiet or stderr is no terminal."""
    if quiet or not sys.stderr.isatty():
        yield None
        return
    from rich.progress import Progress

    bar = Progress(*_bar_columns(), console=_stderr_console(), transient=True)
    bar.start()
    task = bar.add_task(description, total=total)
    try:
        yield lambda done, total: bar.update(task, completed=done, total=total)
    finally:
        bar.stop()


@contextlib.contextmanager
def status(message: str, quiet: bool = False) -> Iterator[None]:
    """A spinner with elapsed time on stderr while a step of unknown length runs (reading a
    store, compiling kernels); nothing when quiet or stderr is no terminal."""
    if quiet or not sys.stderr.isatty():
        yield
        return
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    spinner = Progress(SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(),
                       console=_stderr_console(), transient=True)
    with spinner:
        spinner.add_task(message, total=None)
        yield


def epoch_printer() -> Callable[[dict], None]:
    """A compact per-epoch line (the BC trainer's progress)."""
    return line_printer(lambda row: (
        f"epoch {row['epoch']:4d}  train NLL {row['train_nll']:.4f}  "
        f"val NLL {row['val_nll']:.4f}  top-1 {row['val_top1']:.3f}  "
        f"within-5 {row['val_within5']:.3f}"))


@contextlib.contextmanager
def open_logger(tracking_uri: str | None, experiment: str, run_name: str | None = None,
                run_id: str | None = None) -> Iterator:
    """An MLflow logger when a tracking URI is given, else a no-op. The run is closed FAILED
    on an error, KILLED on Ctrl-C, FINISHED otherwise (unless the body closed it already);
    `run_id` continues an existing run (a resumed training)."""
    from experiments.tracking import MLflowLogger, NoOpLogger

    if tracking_uri is None:
        yield NoOpLogger()
        return
    logger = MLflowLogger(tracking_uri, experiment=experiment, run_name=run_name, run_id=run_id)
    try:
        yield logger
    except KeyboardInterrupt:
        logger.close("KILLED")
        raise
    except BaseException:
        logger.close("FAILED")
        raise
    logger.close()


def update_printer(total_steps: int) -> Callable[[dict], None]:
    """A per-update line with the training signals (PPO's progress)."""

    def line(row: dict) -> str:
        done = 100.0 * min(row["global_step"], total_steps) / total_steps
        parts = [f"{done:5.1f}%", f"step {row['global_step']:>10,} of {total_steps:,}",
                 f"{row['steps_per_s']:7.0f} steps/s"]
        # Outcome rates over the recent updates' episodes (one update's swing with the phase
        # of the synchronous episodes).
        for key, label in (("score_recent", "score"), ("goal_rate_recent", "goal"),
                           ("collision_rate_recent", "coll"), ("offroad_rate_recent", "offroad"),
                           ("kl_to_anchor", "KL"), ("entropy", "H"),
                           ("value_loss", "vloss"), ("clip_fraction", "clip")):
            if key in row:
                parts.append(f"{label} {row[key]:.3f}")
        phases = {"env": row.get("env_s", 0.0), "fwd": row.get("rollout_forward_s", 0.0),
                  "upd": row.get("update_s", 0.0)}
        total = sum(phases.values()) + row.get("rollout_other_s", 0.0)
        if total > 0:
            parts.append("time " + " ".join(f"{k} {v / total:.0%}" for k, v in phases.items()))
        return "  ".join(parts)

    return line_printer(line)
