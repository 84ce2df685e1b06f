"""The `spiced` Typer application: its command groups and the CLI's one error path.

Each command module defines its own Typer group; this module only adds them, so no module
imports this one back. Heavy imports (numba kernels, torch, pyarrow, matplotlib) happen inside
the commands, so `spiced --help` stays fast.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import typer

# Typer 0.29 ships its own copy of click; its exceptions are the ones commands raise.
from typer._click import core as click_core
from typer._click import exceptions as click_errors

from sim.errors import SpicedError
from spiced_cli.bench import bench_app
from spiced_cli.data import data_app
from spiced_cli.demos_cmd import demos_app
from spiced_cli.eval_cmd import eval_app
from spiced_cli.options import TYPED_COMMAND
from spiced_cli.render_cmd import render_app
from spiced_cli.report_cmd import report_app
from spiced_cli.sim_cmd import sim_app
from spiced_cli.sweep import sweep_app
from spiced_cli.train import train_app

app = typer.Typer(
    name="spiced",
    help="Spiced self-play: scenario data, simulator, BC anchors, self-play PPO, evaluation.",
    rich_markup_mode="rich",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
for group, name in ((data_app, "data"), (demos_app, "demos"), (train_app, "train"),
                    (bench_app, "bench"), (eval_app, "eval"), (report_app, "report"),
                    (sim_app, "sim"), (sweep_app, "sweep"), (render_app, "render")):
    app.add_typer(group, name=name)

EXIT_ERROR = 1
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 128 + signal.SIGTERM


class Terminated(KeyboardInterrupt):
    """SIGTERM (`kill`, a scheduler's preemption), raised where Ctrl-C would be, so every
    clean-up that Ctrl-C runs (temporary outputs removed, checkpoints written) runs too."""


@contextmanager
def _sigterm_as_interrupt() -> Iterator[list[int]]:
    """Within: SIGTERM raises `Terminated`; yields the list of signals received (Typer turns
    the interrupt into a silent exit 130, so the caller reads the list to report it).
    Commands that stop gracefully (training, sweeps) install their own handlers inside and
    restore this one. No-op outside the main thread, where signals cannot be caught."""
    received: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield received
        return

    def terminate(signum, frame) -> None:
        received.append(signum)
        raise Terminated

    previous = signal.signal(signal.SIGTERM, terminate)
    try:
        yield received
    finally:
        signal.signal(signal.SIGTERM, previous)


def error_line(exc: BaseException) -> str:
    """The one line an expected failure prints: what failed and the flag or path it concerns."""
    if isinstance(exc, click_errors.UsageError):
        where = ("" if exc.ctx is None else
                 f"{exc.ctx.meta.get(TYPED_COMMAND, exc.ctx.command_path)}: ")
        return f"error: {where}{_one_line(exc.format_message())}"
    if isinstance(exc, OSError):
        path = f"{exc.filename}: " if exc.filename is not None else ""
        return f"error: {path}{exc.strerror or exc}"
    return f"error: {_one_line(str(exc))}"


def _one_line(text: str) -> str:
    return " ".join(text.split())


def run(argv: Sequence[str] | None = None) -> int:
    """Run the CLI on `argv` (default: sys.argv) and return its exit code. Usage errors, domain
    errors (SpicedError) and file-system errors print one `error:` line and give 1; Ctrl-C
    gives 130, SIGTERM 143 (after the same clean-up). Anything else is a bug and keeps its
    traceback."""
    command = typer.main.get_command(app)
    _blank_help_metavars(command)
    try:
        with _sigterm_as_interrupt() as terminated:
            result = command.main(args=list(argv) if argv is not None else None,
                                  prog_name="spiced", standalone_mode=False)
    except click_errors.NoArgsIsHelpError as exc:
        exc.show()
        return 0
    except (click_errors.UsageError, SpicedError, OSError) as exc:
        print(error_line(exc), file=sys.stderr)
        return EXIT_ERROR
    except click_errors.ClickException as exc:
        print(f"error: {_one_line(exc.format_message())}", file=sys.stderr)
        return EXIT_ERROR
    except Terminated:  # raised outside Typer's own handling (it is a KeyboardInterrupt)
        result = EXIT_INTERRUPTED
    except (typer.Abort, KeyboardInterrupt):
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    if terminated and result == EXIT_INTERRUPTED:
        print("terminated", file=sys.stderr)
        return EXIT_TERMINATED
    return result if isinstance(result, int) else 0


def _blank_help_metavars(command) -> None:
    """Typer 0.29 prints its own `--help` flag with a `<bool>` type, as if it took a value;
    blank it (as the commands' own flags do) in every command of the tree."""
    option = command.get_help_option(click_core.Context(command))
    if option is not None:
        option.metavar = ""
    for sub in getattr(command, "commands", {}).values():
        _blank_help_metavars(sub)


def main() -> None:
    """Console entry point."""
    sys.exit(run())
