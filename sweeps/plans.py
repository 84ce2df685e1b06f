"""A sweep's plan from a grid name: the paper's grids (sweeps.paper) and those beyond it
(sweeps.beyond) at one scale over seeds, pure (no file is read)."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from pydantic import ValidationError

from experiments.pipeline.specs import SpecError
from sweeps import beyond, paper
from sweeps.grids import Plan, PlanBuilder
from sweeps.paper import Cells, ScaleSpec

GRIDS: dict[str, Callable[[Cells, Sequence[int]], None]] = {**paper.GRIDS, **beyond.GRIDS}


def build_plan(grid: str, scale: ScaleSpec, seeds: Sequence[int], store: str,
               store_digest: str, train_count: int | None = None) -> Plan:
    """The plan of one grid at one scale over seeds (pure: no file is read). `train_count`:
    the store's training scenes, so that a cell asking for all of them shares the stages of
    one asking for no limit."""
    if grid not in GRIDS:
        raise SpecError(f"unknown grid {grid!r}; choose one of {', '.join(GRIDS)}")
    if not seeds:
        raise SpecError("a sweep needs at least one seed")
    builder = PlanBuilder(grid, scale.name, store, store_digest,
                          scale.model_dump(mode="json"))
    try:
        GRIDS[grid](Cells(builder, scale, train_count), list(seeds))
    except ValidationError as exc:  # a stage spec the scale's values make invalid
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise SpecError(f"scale {scale.name!r} gives grid {grid} an invalid "
                        f"{exc.title} ({where}: {first['msg']})") from exc
    return builder.plan
