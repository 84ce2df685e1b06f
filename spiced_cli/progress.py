"""Terminal progress of long commands on stderr (lines per epoch or update, a bar over files),
and the tracking context shared by trainers."""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

from experiments.pipeline.tracking import (
    MLflowLogger,
    NoOpLogger,
    TrackingError,
    resolve_tracking_uri,
    run_tags,
)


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
    with stage(message, quiet):
        yield


class Stage:
    """A spinner with elapsed time whose text names the current step of a start-up (reading a
    store, building environments, compiling kernels); `done()` removes it before the first
    progress line is printed. Silent when quiet or stderr is no terminal."""

    def __init__(self, message: str, quiet: bool = False):
        self._spinner = self._task = None
        self.quiet = quiet
        self.started = time.monotonic()
        if quiet or not sys.stderr.isatty():
            return
        from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

        self._spinner = Progress(SpinnerColumn(), TextColumn("{task.description}"),
                                 TimeElapsedColumn(), console=_stderr_console(), transient=True)
        self._spinner.start()
        self._task = self._spinner.add_task(message, total=None)

    def set(self, message: str) -> None:
        if self._spinner is not None:
            self._spinner.update(self._task, description=message)

    def note(self, text: str) -> None:
        """A line on stderr above the spinner (printed even when quiet, like a warning)."""
        if self._spinner is not None:
            self._spinner.console.print(text, highlight=False, soft_wrap=True)
        else:
            print(text, file=sys.stderr)

    def done(self) -> None:
        if self._spinner is not None:
            self._spinner.stop()
            self._spinner = None


@contextlib.contextmanager
def stage(message: str, quiet: bool = False) -> Iterator[Stage]:
    """A `Stage` spinner, removed at the end of the block at the latest."""
    current = Stage(message, quiet)
    try:
        yield current
    finally:
        current.done()


def clock(seconds: float | None) -> str:
    """'0:05:01', '2d 03:45' past a day; '-' when unknown."""
    if seconds is None or seconds != seconds or seconds < 0 or seconds == float("inf"):
        return "-"
    whole = int(seconds)
    days, rest = divmod(whole, 86400)
    hours, rest = divmod(rest, 3600)
    minutes, secs = divmod(rest, 60)
    if days:
        return f"{days}d {hours:02d}:{minutes:02d}"
    return f"{hours}:{minutes:02d}:{secs:02d}"


def epoch_printer(max_epochs: int | None = None,
                  started: float | None = None) -> Callable[[dict], None]:
    """A compact per-epoch line with the elapsed time since `started` (a `time.monotonic()`;
    default: now): the BC trainer's progress."""
    start = time.monotonic() if started is None else started
    of = f"/{max_epochs}" if max_epochs else ""
    return line_printer(lambda row: (
        f"epoch {row['epoch']:4d}{of}  train NLL {row['train_nll']:.4f}  "
        f"val NLL {row['val_nll']:.4f}  top-1 {row['val_top1']:.3f}  "
        f"within-5 {row['val_within5']:.3f}  elapsed {clock(time.monotonic() - start)}"))


@contextlib.contextmanager
def open_logger(tracking_uri: str | None, experiment: str, run_name: str | None = None,
                run_id: str | None = None) -> Iterator:
    """An MLflow logger when a tracking URI is given, else a no-op. The run carries the tags of
    `experiments.pipeline.tracking.run_tags` (git revision, dirty tree, command line). It is closed
    FAILED on an error, KILLED on Ctrl-C, FINISHED otherwise (unless the body closed it
    already); `run_id` continues an existing run (a resumed training)."""
    if tracking_uri is None:
        yield NoOpLogger()
        return
    database = _database_file(tracking_uri)
    existed = database is not None and database.exists()
    try:
        logger = MLflowLogger(tracking_uri, experiment=experiment, run_name=run_name,
                              tags=run_tags(), run_id=run_id)
    except Exception as exc:
        if database is not None and not existed and database.is_file():
            database.unlink()  # a half-made database: a retry starts clean
        _raise_tracking_failure(exc, tracking_uri)
        raise
    try:
        yield logger
    except KeyboardInterrupt:
        _close(logger, "KILLED", tracking_uri)
        raise
    except Exception as exc:
        _close(logger, "FAILED", tracking_uri)
        _raise_tracking_failure(exc, tracking_uri)
        raise
    except BaseException:
        _close(logger, "FAILED", tracking_uri)
        raise
    _close(logger, "FINISHED", tracking_uri)


def _database_file(tracking_uri: str) -> Path | None:
    """The SQLite file a tracking URI names (None for a server)."""
    uri = resolve_tracking_uri(tracking_uri)
    return Path(uri.removeprefix("sqlite:///")) if uri.startswith("sqlite:///") else None


def _close(logger, status: str, tracking_uri: str) -> None:
    try:
        logger.close(status)
    except Exception as exc:
        _raise_tracking_failure(exc, tracking_uri)
        raise


def _raise_tracking_failure(exc: Exception, tracking_uri: str) -> None:
    """MLflow's database failing (a full disk, a read-only or locked file) raises SQLAlchemy's
    errors, whose text is many lines of SQL: raise one line naming the URI instead. Any other
    exception is left to the caller to re-raise."""
    if type(exc).__module__.startswith("sqlalchemy"):
        reason = " ".join(str(getattr(exc, "orig", None) or exc).split())
        raise TrackingError(f"--tracking-uri {tracking_uri}: cannot write MLflow's database "
                            f"({reason})") from exc


def compact(count: float) -> str:
    """999 -> '999', 12,345 -> '12.3k', 2,000,000 -> '2.00M', 2e10 -> '20.0B'."""
    for limit, suffix in ((1e9, "B"), (1e6, "M"), (1e3, "k")):
        if abs(count) >= limit:
            value = count / limit
            return f"{value:.3g}{suffix}" if value < 1000 else f"{value:.0f}{suffix}"
    return f"{count:.0f}"


UPDATE_SIGNALS = (("score_recent", "score"), ("goal_rate_recent", "goal"),
                  ("collision_rate_recent", "coll"), ("kl_to_anchor", "KL"), ("entropy", "H"))


def update_line(row: dict, total_steps: int, elapsed_s: float, eta_s: float | None) -> str:
    """One update in at most 100 columns: share done, steps, steps/s, elapsed time, ETA, and
    the recent updates' score, goal and collision rates, the KL to the anchor and the entropy
    (history.jsonl and MLflow hold the rest)."""
    step = row["global_step"]
    done = 100.0 * min(step, total_steps) / total_steps
    parts = [f"{done:5.1f}%", f"{compact(step)}/{compact(total_steps)}",
             f"{compact(row['steps_per_s'])}/s", clock(elapsed_s), f"ETA {clock(eta_s)}"]
    # Outcome rates over the recent updates' episodes (one update's swing with the phase of
    # the synchronous episodes); '-' before the first episodes end and without an anchor.
    for key, label in UPDATE_SIGNALS:
        parts.append(f"{label} {_signal(row.get(key))}")
    return " ".join(parts)


def _signal(value: float | None) -> str:
    """At most 5 characters for a non-negative signal below 100,000 (rates, KL, entropy)."""
    if value is None:
        return "-"
    size = abs(value)
    return f"{value:.0f}" if size >= 100 else f"{value:.1f}" if size >= 10 else f"{value:.3f}"


def update_printer(total_steps: int, on_first: Callable[[], None] | None = None,
                   started: float | None = None) -> Callable[[dict], None]:
    """A per-update line (PPO's progress) with the elapsed time since `started` (a
    `time.monotonic()`; default: now) and an ETA from the steps per second since the first
    update (which compiles kernels and would skew it); `on_first` runs before the first line
    (e.g. to remove a start-up spinner)."""
    console = _stderr_console()
    start = time.monotonic() if started is None else started
    first: list[tuple[float, int]] = []

    def show(row: dict) -> None:
        now, step = time.monotonic(), row["global_step"]
        if not first:
            if on_first:
                on_first()
            first.append((now, step))
            rate = row.get("steps_per_s") or 0.0
        else:
            t0, s0 = first[0]
            rate = (step - s0) / (now - t0) if now > t0 and step > s0 else 0.0
        eta = max(0, total_steps - step) / rate if rate > 0 else None
        console.print(update_line(row, total_steps, now - start, eta), highlight=False,
                      soft_wrap=True)

    return show
