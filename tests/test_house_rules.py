"""House rules that a review checks: module length, parameter counts, the floors of sim/ and
experiments/, no timing assertion in tests and no history talk in code.

No module over 600 lines; no Python function over 12 parameters (Typer commands aside, whose
parameters are the command's options) and no numba kernel over 20. The parts of `sim/` stand on
floors (`SIM_FLOORS`, as drawn in the README's layout): an import from one part to another goes
to a strictly lower floor, so the data formats never depend on the simulator built on them;
so do the packages of `experiments/` (`EXPERIMENTS_FLOORS`): the plumbing, then training, then
what evaluates or wraps a policy, then what runs, benchmarks or reports them.
A test asserts what code does, never how fast (that is `spiced bench ...`'s job: wall time
fails under load); a hang guard that compares the clock with a deadline set before a polling
loop is not a timing claim and stays. Comments and docstrings say why, not which issue or
older run something came from (the git log keeps that; docs/results are records, not code).
A module imports the project modules it uses at its top, where a reader sees its dependencies;
only the modules in `LAZY_PROJECT_IMPORTS` may import one inside a function, and only one that
pulls a slow third-party library (`HEAVY`) in when imported, for the reason listed.
Infrastructure stays at the edges: one module imports mlflow, one imports ray (`EDGE_OWNERS`).
"""

from __future__ import annotations

import ast
import functools
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("sim", "experiments", "sweeps", "spiced_cli", "tests")
MAX_LINES, MAX_PARAMS, MAX_KERNEL_PARAMS = 600, 12, 20
CLOCKS = {"time", "time_ns", "perf_counter", "perf_counter_ns", "monotonic", "monotonic_ns",
          "process_time"}
# Names and keys that hold a duration when a test compares them with a bound.
DURATION = re.compile(r"(^|_)(elapsed|duration|seconds|took|wall)(_|$)|(^|_)wall_s$")
HISTORY = re.compile(r"\bissues?\s?#?\d+|\b(as|like) older\s+runs\b", re.IGNORECASE)
# Third-party libraries slow enough to import that `spiced --help` must not wait for them.
HEAVY = ("numpy", "numba", "pydantic", "pyarrow", "pandas", "shapely", "scipy", "torch",
         "matplotlib", "ray", "mlflow", "gymnasium", "pettingzoo", "google.protobuf")
# The modules (or packages) that may import a project module inside a function, and why; the
# module imported there must pull one of HEAVY in (the rule checks it), any other goes on top.
LAZY_PROJECT_IMPORTS = {
    "spiced_cli": "`spiced --help` and the parsing of every command load none of HEAVY: a "
                  "command imports what it runs (simulator, trainer, reports) when it runs",
    "experiments.pipeline.directories": "the CLI reads the run and sweep file names at "
                                        "start-up; the sim's store manifests come with pyarrow",
    "experiments.stages": "a sweep's plans and keys are read without running "
                                   "anything, so each stage runner imports what pulls torch, "
                                   "numba or pyarrow itself",
    "experiments.reports.report": "tables and their numbers need no matplotlib; only the "
                                  "figures import it",
    "tests.conftest": "it sets the thread counts of numpy and torch before anything imports "
                      "them; its session fixtures import what they build with",
}
# The one module of the packages (tests aside) that may import each infrastructure library.
EDGE_OWNERS = {"mlflow": "experiments/pipeline/tracking.py", "ray": "sweeps/scheduler.py"}
# Floor of each part of sim/ (a subpackage or a module directly in sim/), lowest first.
SIM_FLOORS = (
    ("errors", "portable_math"),
    ("files", "geometry"),
    ("data",),
    ("core", "generator", "realism", "render"),
    ("demos", "bench", "render_rollout"),
)
EXPERIMENTS_FLOORS = (
    ("pipeline",),
    ("training",),
    ("evaluation", "interop"),
    ("bench", "reports", "stages"),
)
FLOORS = {"sim": SIM_FLOORS, "experiments": EXPERIMENTS_FLOORS}


def _sources():
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            if not path.name.endswith("_pb2.py"):
                yield path


def _param_count(node: ast.FunctionDef) -> int:
    a = node.args
    names = [p.arg for p in a.posonlyargs + a.args]
    count = len(names) + len(a.kwonlyargs) + (a.vararg is not None) + (a.kwarg is not None)
    return count - (names[:1] in (["self"], ["cls"]))


def _kind(node: ast.FunctionDef) -> str:
    decorators = [ast.unparse(d) for d in node.decorator_list]
    if any("command" in d for d in decorators):
        return "command"
    return "kernel" if any("jit" in d for d in decorators) else "function"


def test_no_module_over_600_lines():
    long = [f"{p.relative_to(ROOT)}: {n}" for p in _sources()
            if (n := len(p.read_text().splitlines())) > MAX_LINES]
    assert not long, long


def test_no_function_over_12_parameters_and_no_kernel_over_20():
    over = []
    for path in _sources():
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            kind, count = _kind(node), _param_count(node)
            limit = {"kernel": MAX_KERNEL_PARAMS, "function": MAX_PARAMS}.get(kind)
            if limit is not None and count > limit:
                over.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({kind}, {count})")
    assert not over, over


def _part(module: str, package: str) -> str | None:
    """The part of a floored package a dotted module name lies in (`sim.core.env` -> `core`),
    or None."""
    parts = module.split(".")
    return parts[1] if parts[0] == package and len(parts) > 1 else None


def _imported_modules(tree: ast.Module):
    """(line, dotted module) of every absolute import; `from sim import x` names `sim.x`."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module in FLOORS:
                for alias in node.names:
                    yield node.lineno, f"{node.module}.{alias.name}"
            else:
                yield node.lineno, node.module


@pytest.mark.parametrize("package", FLOORS)
def test_floors_list_every_part_once(package):
    listed = [part for floor in FLOORS[package] for part in floor]
    present = {p.stem for p in (ROOT / package).iterdir()
               if (p.suffix == ".py" and p.stem != "__init__") or (p / "__init__.py").exists()}
    assert len(listed) == len(set(listed)), listed
    assert set(listed) == present, f"parts without a floor: {present - set(listed)}; " \
                                   f"floors naming no part: {set(listed) - present}"


@pytest.mark.parametrize("package", FLOORS)
def test_no_import_goes_up_or_sideways_a_floor(package):
    floor_of = {part: n for n, floor in enumerate(FLOORS[package]) for part in floor}
    wrong = []
    for path in sorted((ROOT / package).rglob("*.py")):
        module = ".".join(path.relative_to(ROOT).with_suffix("").parts)
        here = _part(module, package)
        for line, target in _imported_modules(ast.parse(path.read_text())):
            there = _part(target, package)
            if here in floor_of and there is not None and there != here and (
                    there not in floor_of or floor_of[there] >= floor_of[here]):
                wrong.append(f"{path.relative_to(ROOT)}:{line} {here} (floor {floor_of[here]}) "
                             f"imports {target} (floor {floor_of.get(there, '?')})")
    assert not wrong, wrong


def _is_clock_call(node: ast.AST) -> bool:
    if not isinstance(node, ast.Call):
        return False
    f = node.func
    return (isinstance(f, ast.Attribute) and f.attr in CLOCKS) or (
        isinstance(f, ast.Name) and f.id in CLOCKS)


def _measures_duration(node: ast.AST, durations: set[str]) -> bool:
    """Whether an expression is a measured duration: a clock reading minus another, a name a
    test assigned one to, or a name or key that says it holds seconds."""
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Sub):
        return any(_is_clock_call(n) for n in ast.walk(node))
    if isinstance(node, ast.Name):
        return node.id in durations or bool(DURATION.search(node.id))
    if isinstance(node, ast.Attribute):
        return bool(DURATION.search(node.attr))
    if isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Constant):
        return isinstance(node.slice.value, str) and bool(DURATION.search(node.slice.value))
    return False


def _is_bound(node: ast.AST) -> bool:
    return isinstance(node, ast.Constant) and isinstance(node.value, int | float) and node.value > 0


def _timing_claims(tree: ast.Module) -> list[int]:
    """Lines of asserts that bound a measured duration from above (`elapsed < 10`)."""
    durations = {t.id for node in ast.walk(tree) if isinstance(node, ast.Assign)
                 and _measures_duration(node.value, set()) for t in node.targets
                 if isinstance(t, ast.Name)}
    lines = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Assert):
            continue
        for cmp in (n for n in ast.walk(node.test) if isinstance(n, ast.Compare)):
            sides = [cmp.left, *cmp.comparators]
            for op, left, right in zip(cmp.ops, sides, sides[1:], strict=False):
                upper = ((isinstance(op, ast.Lt | ast.LtE) and _measures_duration(left, durations)
                          and _is_bound(right))
                         or (isinstance(op, ast.Gt | ast.GtE) and _is_bound(left)
                             and _measures_duration(right, durations)))
                if upper:
                    lines.append(node.lineno)
    return lines


def test_timing_claims_are_recognised():
    claims = ("assert time.time() - started < 30", "assert 10 > perf_counter() - t0",
              "elapsed = time.monotonic() - t0\nassert elapsed <= 5",
              "assert result['seconds_median'] < 2.0", "assert watch.wall_s < 1")
    fine = ("assert time.time() < deadline", "assert result['seconds_median'] > 0",
            "assert payload['seconds'] > 0", "assert 0.5 < gap[-1] < 5.0")
    assert all(_timing_claims(ast.parse(code)) for code in claims)
    assert not any(_timing_claims(ast.parse(code)) for code in fine)


def test_no_test_asserts_a_wall_clock_time():
    claims = [f"{path.relative_to(ROOT)}:{line}" for path in sorted((ROOT / "tests").rglob("*.py"))
              for line in _timing_claims(ast.parse(path.read_text()))]
    assert not claims, claims


def test_no_history_talk_in_code():
    talk = []
    folders = [p for p in ROOT.iterdir() if p.is_dir() and not p.name.startswith(".")]
    for path in sorted(ROOT.glob("*.py")) + sorted(p for f in folders for p in f.rglob("*.py")):
        rel = path.relative_to(ROOT)
        if rel.parts[:2] == ("docs", "results"):
            continue
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if HISTORY.search(line):
                talk.append(f"{rel}:{n}: {line.strip()}")
    assert not talk, talk


def _module_of(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _file_of(module: str) -> Path | None:
    base = ROOT.joinpath(*module.split("."))
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _is_project(module: str) -> bool:
    return module.split(".")[0] in PACKAGES


def _import_targets(node: ast.AST) -> list[str]:
    """Dotted modules an absolute import statement loads (`from a import b`: a, and a.b when b
    is a module of the project)."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    if not (isinstance(node, ast.ImportFrom) and node.level == 0 and node.module):
        return []
    subs = [f"{node.module}.{a.name}" for a in node.names if _is_project(node.module)
            and _file_of(f"{node.module}.{a.name}") is not None]
    return [node.module, *subs]


def _is_type_checking(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)


def _top_level_imports(tree: ast.Module) -> list[str]:
    """The modules an import of this module loads itself: imports outside functions (and
    outside `if TYPE_CHECKING:`)."""
    found, todo = [], list(tree.body)
    while todo:
        node = todo.pop()
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda) or \
                _is_type_checking(node):
            continue
        found += _import_targets(node)
        todo += list(ast.iter_child_nodes(node))
    return found


@functools.cache
def _direct_imports(module: str) -> tuple[frozenset[str], frozenset[str]]:
    """(HEAVY libraries, project modules) a project module imports at its top, its packages'
    __init__ included."""
    parts = module.split(".")
    project = {".".join(parts[:n]) for n in range(1, len(parts))}
    heavy: set[str] = set()
    path = _file_of(module)
    for target in _top_level_imports(ast.parse(path.read_text())) if path else []:
        if _is_project(target):
            project.add(target)
        else:
            heavy |= {h for h in HEAVY if target == h or target.startswith(h + ".")}
    return frozenset(heavy), frozenset(project - {module})


def _heavy_pulled_by(module: str) -> set[str]:
    """The HEAVY libraries that importing a project module loads, through everything it and the
    project modules it imports import at their tops."""
    pulled, seen, todo = set(), {module}, [module]
    while todo:
        heavy, project = _direct_imports(todo.pop())
        pulled |= heavy
        todo += [m for m in project if m not in seen]
        seen |= project
    return pulled


def _lazy_reason(importer: str) -> str | None:
    for owner, reason in LAZY_PROJECT_IMPORTS.items():
        if importer == owner or importer.startswith(owner + "."):
            return reason
    return None


def _local_project_imports(tree: ast.Module):
    """(line, function, module) of every import of a project module inside a function."""
    for func in ast.walk(tree):
        if isinstance(func, ast.FunctionDef | ast.AsyncFunctionDef):
            for node in ast.walk(func):
                for target in _import_targets(node)[:1]:
                    if _is_project(target):
                        yield node.lineno, func.name, target


def _misplaced_imports(importer: str, tree: ast.Module) -> list[str]:
    """The function-local project imports of a module that the rule refuses."""
    wrong = []
    for line, func, target in _local_project_imports(tree):
        if _lazy_reason(importer) is None:
            wrong.append(f"{importer}:{line} {func}() imports {target} (not a listed module)")
        elif not _heavy_pulled_by(target):
            wrong.append(f"{importer}:{line} {func}() imports {target}, which pulls none of "
                         "HEAVY: import it at the top")
    return wrong


def test_project_imports_are_at_the_top_but_for_the_listed_heavy_ones():
    wrong = [w for path in _sources()
             for w in _misplaced_imports(_module_of(path), ast.parse(path.read_text()))]
    assert not wrong, wrong


def test_the_local_import_rule_refuses_what_it_should():
    inside = "def f():\n    from {} import x\n"
    assert _misplaced_imports("sim.core.env", ast.parse(inside.format("sim.errors")))
    ppo = "experiments.training.ppo"
    assert _misplaced_imports("tests.sim.core.test_env", ast.parse(inside.format(ppo)))
    # A listed module may delay a heavy import, never a light one.
    assert not _misplaced_imports("spiced_cli.train", ast.parse(inside.format(ppo)))
    assert _misplaced_imports("spiced_cli.train", ast.parse(inside.format("sim.errors")))
    assert not _misplaced_imports("sim.core.env", ast.parse("from sim.errors import x\n"))
    assert {"torch", "numpy"} <= _heavy_pulled_by(ppo)
    assert not _heavy_pulled_by("sim.errors")


def test_every_listed_lazy_importer_exists_and_delays_something():
    idle = [owner for owner in LAZY_PROJECT_IMPORTS
            if not any((m := _module_of(p)) == owner or m.startswith(owner + ".")
                       for p in _sources()
                       if any(True for _ in _local_project_imports(ast.parse(p.read_text()))))]
    assert not idle, f"listed but delaying no import: {idle}"


def test_the_cli_starts_without_the_heavy_libraries():
    code = ("import sys, spiced_cli.app; "
            f"print([h for h in {HEAVY!r} if h in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]", out


def _edge_importers(tree: ast.Module) -> set[str]:
    """The EDGE_OWNERS libraries a module imports anywhere (top or inside a function)."""
    found = set()
    for node in ast.walk(tree):
        for target in _import_targets(node):
            found |= {lib for lib in EDGE_OWNERS if target == lib or target.startswith(lib + ".")}
    return found


def test_only_the_edge_modules_import_mlflow_and_ray():
    wrong = [f"{path.relative_to(ROOT)} imports {lib} (only {EDGE_OWNERS[lib]} may)"
             for path in _sources() if path.relative_to(ROOT).parts[0] != "tests"
             for lib in _edge_importers(ast.parse(path.read_text()))
             if str(path.relative_to(ROOT)) != EDGE_OWNERS[lib]]
    assert not wrong, wrong
    assert all((ROOT / owner).is_file() for owner in EDGE_OWNERS.values())
    assert _edge_importers(ast.parse("def f():\n    from mlflow.entities import Metric\n"))
