"""Options shared by several commands, so the same flag means the same thing everywhere, and the
CLI's one rule for outputs.

Output rule (every store, checkpoint, picture, video, report and run directory): an existing
output is refused unless `--overwrite` is given; an output is never one of the command's inputs
(nor a folder holding one); and an output whose folder cannot be written is refused before any
long work starts.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer
from typer.core import TyperGroup

from experiments.pipeline import limits
from experiments.pipeline.vocabulary import Device, NetworkPreset, Split
from sim.errors import SpicedError
from sim.files import nearest_existing, probe_writable

T = TypeVar("T")

StorePath = Annotated[Path, typer.Argument(help="Scenario store directory.")]
JsonFlag = Annotated[bool, typer.Option("--json", metavar="", help="Print machine-readable JSON.")]


def seed_option(help: str = "Random seed.") -> Any:
    """`--seed`, from 0 to 2**32 - 1 (the bounds of every number option: limits)."""
    return typer.Option("--seed", min=0, max=limits.SEED_MAX, help=help)


def count_option(flag: str, help: str | None, *, high: int = limits.COUNT_MAX, low: int = 1,
                 hidden: bool = False) -> Any:
    """An option counting something, from `low` to `high` (experiments.pipeline.limits)."""
    return typer.Option(flag, min=low, max=high, help=help, hidden=hidden)


Seed = Annotated[int, seed_option()]
InferenceThreads = Annotated[int, typer.Option(
    "--threads", min=1, max=limits.THREADS_MAX,
    help="Torch CPU threads for the policy (1: best on a shared CPU; at most 4 per core).")]
Overwrite = Annotated[bool, typer.Option(
    "--overwrite", metavar="", help="Replace an existing output (never an input).")]

# The CLI's names for the shared choices (experiments.pipeline.vocabulary).
SplitName, DeviceName, PresetName = Split, Device, NetworkPreset

LIMIT_HELP = "Use only the first N scenarios (of the split, in store order)."
WEIGHTING_HELP = ("agents: pool every metric over agent episodes (the paper's estimand); "
                  "scenes: mean of scene means (every scene counts once). Standard errors are "
                  "clustered by scenario either way.")
EVENT_HELP = ("What happens to a policy agent at its first {event}: remove it from the scene "
              "(done), stop it in place (done, an obstacle) or continue driving.")


class OutputError(SpicedError):
    """An output path the command must not or cannot write."""


def require_exists(path: Path, what: str = "path") -> Path:
    if not path.exists():
        raise SpicedError(f"{what} {path} does not exist")
    return path


def check_output(path: Path, *, overwrite: bool, flag: str,
                 inputs: Iterable[Path | str] = ()) -> Path:
    """Apply the output rule to `path` (given as `flag`, e.g. "--out" or "OUT"); -> `path`.

    Checks, in order: not an input and not a folder holding one; absent unless `overwrite`;
    its nearest existing folder is a folder and takes a new file (a real probe, so a read-only
    mount fails here even for root)."""
    target = path.resolve()
    for source in inputs:
        source = Path(source).resolve()
        if target == source or source.is_relative_to(target):
            raise OutputError(f"{flag} {path} is an input of this command; choose another "
                              f"output")
    if path.exists() and not overwrite:
        raise OutputError(f"{flag} {path} exists (pass --overwrite to replace it)")
    _check_writable(path, flag)
    return path


def _check_writable(path: Path, flag: str) -> None:
    folder = nearest_existing(path.resolve().parent)
    if not folder.is_dir():
        raise OutputError(f"cannot write {flag} {path}: {folder} is not a directory")
    try:
        probe_writable(folder)
    except OSError as exc:
        raise OutputError(f"cannot write {flag} {path}: {folder}: "
                          f"{exc.strerror or exc}") from exc


def renamed_flag(new_value: T | None, old_value: T | None, new: str, old: str) -> T | None:
    """The value of a flag that was renamed (`old` stays as a hidden alias for one release);
    a note on stderr when the old spelling is used."""
    if old_value is None:
        return new_value
    if new_value is not None:
        raise SpicedError(f"give {new} only ({old} is its old name)")
    print(f"note: {old} is now {new}", file=sys.stderr)
    return old_value


def print_json(payload: object) -> None:
    import json

    print(json.dumps(payload, indent=2, sort_keys=False))


def plural(count: int, noun: str, plural_noun: str | None = None) -> str:
    """'1 scenario', '3 scenarios'."""
    return f"{count:,} {noun if count == 1 else plural_noun or noun + 's'}"


# Context meta key: the command as the user typed it, when a group's default command was
# implied (`spiced sweep kl-coef ...` runs `spiced sweep run kl-coef ...`), so an error names
# what the user typed rather than the command it stands for.
TYPED_COMMAND = "spiced.typed_command"


def group_with_default(command: str, *, named_by_argument: bool = False) -> type[TyperGroup]:
    """A Typer group class whose first argument, when it is not one of its command names,
    starts `command` (so `spiced eval CKPT STORE` is `spiced eval policy CKPT STORE`). Errors
    then name the group (`spiced eval`), or with `named_by_argument` the group and that first
    argument (`spiced sweep kl-coef`, where the grid reads as the command)."""

    class DefaultCommandGroup(TyperGroup):
        def parse_args(self, ctx, args):
            if args and args[0] not in self.commands and not args[0].startswith("-"):
                ctx.meta[TYPED_COMMAND] = (f"{ctx.command_path} {args[0]}" if named_by_argument
                                           else ctx.command_path)
                args = [command, *args]
            return super().parse_args(ctx, args)

    return DefaultCommandGroup


def check_store_output(path: Path, *, overwrite: bool, flag: str,
                       inputs: Iterable[Path | str] = ()) -> Path:
    """The output rule for a scenario store: `check_output`, and with `--overwrite` an existing
    `path` must be a store (or an empty folder), never a file or another folder (a forgotten
    OUT makes the last source the output)."""
    from sim.data.store import refuse_replacing_non_store

    refuse_replacing_non_store(path, flag)
    check_output(path, overwrite=overwrite, flag=flag, inputs=inputs)
    if not path.resolve().parent.is_dir():
        raise OutputError(f"{flag} {path}: folder {path.parent} does not exist")
    return path


def check_output_dir(path: Path, flag: str) -> Path:
    """A directory the command creates or resumes (a sweep ledger): it may exist, but then as a
    folder that takes new files; else its nearest existing folder must take one."""
    if path.exists() and not path.is_dir():
        raise OutputError(f"{flag} {path} is a file, not a directory")
    if not path.exists():
        _check_writable(path, flag)
        return path
    try:
        probe_writable(path)
    except OSError as exc:
        raise OutputError(f"cannot write {flag} {path}: {exc.strerror or exc}") from exc
    return path


def one_scenario(scenario: str | None, index: int | None) -> None:
    """Commands that show one scenario need it named: by id or by position, not both."""
    if (scenario is None) == (index is None):
        raise SpicedError("give --scenario ID or --index N" if scenario is None
                          else "give --scenario ID or --index N, not both")


def pick_scenario(store: Path, scenario: str | None, index: int | None):
    """The scenario named by --scenario or --index (see `one_scenario`) from a store."""
    from sim.data.store import ScenarioStore

    handle = ScenarioStore(require_exists(store, "store"))
    ids = handle.ids()
    if index is not None and index >= len(ids):
        raise SpicedError(f"--index {index} is outside the {plural(len(ids), 'scenario')} of "
                          f"{store} (0 to {len(ids) - 1})")
    if scenario is not None and scenario not in ids:
        raise SpicedError(f"--scenario {scenario} is not in store {store}")
    return handle.read([scenario if scenario is not None else ids[index]])[0]


SceneIdOpt = Annotated[str | None, typer.Option(
    "--scenario", help="Scenario id (or give --index).")]
SceneIndexOpt = Annotated[int | None, typer.Option(
    "--index", min=0, max=limits.COUNT_MAX,
    help="Scenario position in the store: train, val, then test order (or give --scenario).")]
LimitOpt = Annotated[int | None, count_option("--limit", LIMIT_HELP)]
OldLimitOpt = Annotated[int | None, count_option("--n", None, hidden=True)]
