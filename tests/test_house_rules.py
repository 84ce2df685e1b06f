"""House rules that a review checks: module length, parameter counts and the floors of sim/.

No module over 600 lines; no Python function over 12 parameters (Typer commands aside, whose
parameters are the command's options) and no numba kernel over 20. The parts of `sim/` stand on
floors (`SIM_FLOORS`, as drawn in the README's layout): an import from one part to another goes
to a strictly lower floor, so the data formats never depend on the simulator built on them.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("sim", "experiments", "sweeps", "spiced_cli", "tests")
MAX_LINES, MAX_PARAMS, MAX_KERNEL_PARAMS = 600, 12, 20
# Floor of each part of sim/ (a subpackage or a module directly in sim/), lowest first.
SIM_FLOORS = (
    ("errors", "files", "portable_math"),
    ("geometry",),
    ("data",),
    ("core", "generator", "realism", "render"),
    ("demos", "bench", "render_rollout"),
)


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


def _sim_part(module: str) -> str | None:
    """The part of sim/ a dotted module name lies in (`sim.core.env` -> `core`), or None."""
    parts = module.split(".")
    return parts[1] if parts[0] == "sim" and len(parts) > 1 else None


def _imported_modules(tree: ast.Module):
    """(line, dotted module) of every absolute import; `from sim import x` names `sim.x`."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module == "sim":
                for alias in node.names:
                    yield node.lineno, f"sim.{alias.name}"
            else:
                yield node.lineno, node.module


def test_sim_floors_list_every_part_once():
    listed = [part for floor in SIM_FLOORS for part in floor]
    present = {p.stem for p in (ROOT / "sim").iterdir()
               if (p.suffix == ".py" and p.stem != "__init__") or (p / "__init__.py").exists()}
    assert len(listed) == len(set(listed)), listed
    assert set(listed) == present, f"parts without a floor: {present - set(listed)}; " \
                                   f"floors naming no part: {set(listed) - present}"


def test_no_import_in_sim_goes_up_or_sideways_a_floor():
    floor_of = {part: n for n, floor in enumerate(SIM_FLOORS) for part in floor}
    wrong = []
    for path in sorted((ROOT / "sim").rglob("*.py")):
        module = ".".join(path.relative_to(ROOT).with_suffix("").parts)
        here = _sim_part(module)
        for line, target in _imported_modules(ast.parse(path.read_text())):
            there = _sim_part(target)
            if here in floor_of and there is not None and there != here and (
                    there not in floor_of or floor_of[there] >= floor_of[here]):
                wrong.append(f"{path.relative_to(ROOT)}:{line} {here} (floor {floor_of[here]}) "
                             f"imports {target} (floor {floor_of.get(there, '?')})")
    assert not wrong, wrong
