"""Plans: cells with stable names, each a small graph of content-keyed stages (pure, no I/O).

A `Plan` is what a sweep directory's `sweep.json` holds: the cells (name, grid, parameters, and
the key of each of its stages by role) and the stages themselves (spec and input keys), each
stage once however many cells share it. `PlanBuilder` adds stages deduplicated by key, so the
30-minute anchor of every cell that uses it is one stage.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from experiments.pipeline.specs import FrozenSpec, SpecError
from experiments.stages import CODE_VERSIONS, parse_stage, stage_key

PLAN_FORMAT = 1


@dataclass(frozen=True)
class StageNode:
    """One unit of work: its content key, spec and input keys by role."""

    key: str
    spec: FrozenSpec
    inputs: Mapping[str, str]

    @property
    def kind(self) -> str:
        return self.spec.kind  # type: ignore[attr-defined]

    def to_json(self) -> dict:
        return {"kind": self.kind, "spec": self.spec.model_dump(mode="json"),
                "inputs": dict(self.inputs)}


@dataclass(frozen=True)
class Cell:
    """One point of a grid: a readable name and the keys of its stages by role (every stage
    the cell needs, its inputs' inputs included)."""

    name: str
    grid: str
    params: Mapping[str, object]
    stages: Mapping[str, str]

    def to_json(self) -> dict:
        return {"name": self.name, "grid": self.grid, "params": dict(self.params),
                "stages": dict(self.stages)}


@dataclass
class Plan:
    """Cells and the deduplicated stages they need, over one scenario store at one scale."""

    grids: list[str]
    scale: str
    store: str
    store_digest: str
    scale_spec: dict = field(default_factory=dict)
    cells: list[Cell] = field(default_factory=list)
    stages: dict[str, StageNode] = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"format": PLAN_FORMAT, "grids": list(self.grids), "scale": self.scale,
                "scale_spec": self.scale_spec, "store": self.store,
                "store_digest": self.store_digest,
                "cells": [c.to_json() for c in self.cells],
                "stages": {k: n.to_json() for k, n in self.stages.items()}}

    @classmethod
    def from_json(cls, payload: Mapping) -> Plan:
        if payload.get("format") != PLAN_FORMAT:
            raise SpecError(f"unknown sweep plan format {payload.get('format')!r}")
        stages = {}
        for key, node in payload["stages"].items():
            stages[key] = StageNode(key, parse_stage(node["spec"]), dict(node["inputs"]))
        cells = [Cell(c["name"], c["grid"], dict(c["params"]), dict(c["stages"]))
                 for c in payload["cells"]]
        return cls(list(payload["grids"]), payload["scale"], payload["store"],
                   payload["store_digest"], dict(payload["scale_spec"]), cells, stages)

    def merged(self, other: Plan) -> Plan:
        """This plan extended by another over the same store and scale: the other's cells are
        added, and a cell of the same name takes the other's stages (the current grid code
        decides what a cell is); stages no cell uses leave the plan (their folders stay)."""
        if other.store_digest != self.store_digest:
            raise SpecError(f"the sweep directory was planned on a different scenario store "
                            f"(content digest {self.store_digest[:12]}, this store's "
                            f"{other.store_digest[:12]}; a plan holding a digest of the store's "
                            f"bytes, not of its content, never matches: give a new --out)")
        if other.scale != self.scale:
            raise SpecError(f"the sweep directory holds scale {self.scale!r}, not {other.scale!r}")
        replaced = {c.name: c for c in other.cells}
        cells = [replaced.pop(c.name, c) for c in self.cells] + list(replaced.values())
        stages = {**self.stages, **other.stages}
        used = {key for c in cells for key in c.stages.values()}
        grids = self.grids + [g for g in other.grids if g not in self.grids]
        # The store as given now: the same content (digest) may have moved or been rebuilt.
        return Plan(grids, self.scale, other.store, self.store_digest, other.scale_spec, cells,
                    {k: n for k, n in stages.items() if k in used})

    def with_current_code(self) -> Plan:
        """This plan with every stage at the current code version of its kind
        (`experiments.stages.CODE_VERSIONS`), its key and its dependents' keys computed
        anew; cells keep their names. A stored plan's cells that the request at hand does not
        rebuild (other seeds, other grids) so follow a bumped kind too."""
        renamed: dict[str, str] = {}
        stages: dict[str, StageNode] = {}
        for key in self.order():
            node = self.stages[key]
            spec = node.spec.model_copy(update={"code_version": CODE_VERSIONS[node.kind]})
            inputs = {role: renamed[k] for role, k in node.inputs.items()}
            renamed[key] = stage_key(spec, inputs, self.store_digest)
            stages[renamed[key]] = StageNode(renamed[key], spec, inputs)
        cells = [Cell(c.name, c.grid, c.params, {r: renamed[k] for r, k in c.stages.items()})
                 for c in self.cells]
        return Plan(self.grids, self.scale, self.store, self.store_digest, self.scale_spec,
                    cells, stages)

    def order(self) -> list[str]:
        """Stage keys with every stage after its inputs (deterministic)."""
        done: list[str] = []
        seen: set[str] = set()

        def visit(key: str) -> None:
            if key in seen:
                return
            seen.add(key)
            for dep in sorted(self.stages[key].inputs.values()):
                visit(dep)
            done.append(key)

        for cell in self.cells:
            for role in sorted(cell.stages):
                visit(cell.stages[role])
        return done

    def cells_of(self, key: str) -> list[str]:
        """Names of the cells that use a stage."""
        return [c.name for c in self.cells if key in c.stages.values()]


class PlanBuilder:
    """Collects cells; a stage added twice (same key) is stored once."""

    def __init__(self, grid: str, scale: str, store: str, store_digest: str,
                 scale_spec: dict | None = None):
        self.plan = Plan([grid], scale, store, store_digest, dict(scale_spec or {}))
        self.grid = grid

    def stage(self, spec: FrozenSpec, **inputs: str | None) -> str:
        """Add a stage (inputs by role; None roles dropped); -> its key."""
        given = {role: key for role, key in inputs.items() if key is not None}
        key = stage_key(spec, given, self.plan.store_digest)
        self.plan.stages.setdefault(key, StageNode(key, spec, given))
        return key

    def cell(self, name: str, params: Mapping[str, object], stages: Mapping[str, str]) -> None:
        if any(c.name == name for c in self.plan.cells):
            raise SpecError(f"grid {self.grid!r} names two cells {name!r}")
        self.plan.cells.append(Cell(name, self.grid, dict(params), dict(stages)))


def format_number(value: float) -> str:
    """A grid value as it appears in a cell name: 30.0 -> '30', 0.075 -> '0.075'."""
    return f"{value:g}"
