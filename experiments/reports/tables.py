"""The table model (columns, rows, values with clustered errors) and its generic builder.

A row pools the cells that differ only by seed; each column reads one or more evaluation roles
of those cells (e.g. `eval/self-play`). A value is incomplete when any of the row's cells lacks
a finished stage for a role the column reads; incomplete values are marked, never bolded.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import pandas as pd

from experiments.reports.records import CellRecord, StageRecord, Study
from experiments.reports.stats import Estimate

Unit = Literal["percent", "m", "mps", "count", "number"]
Better = Literal["high", "low"] | None
DECIMALS = {"percent": 1, "m": 3, "mps": 2, "count": 0, "number": 3}


@dataclass(frozen=True)
class Column:
    """A column: its key, header (unit included), unit and which direction is better."""

    key: str
    header: str
    unit: Unit
    better: Better = None


@dataclass(frozen=True)
class Value:
    """One table entry: our estimate (None: nothing finished) and whether cells are missing."""

    estimate: Estimate | None
    incomplete: bool = False


@dataclass(frozen=True)
class Row:
    """A row: label, how many seeds it pools, values by column key, the paper's numbers by
    column key, and a line per missing or failed stage behind it."""

    label: str
    seeds: int
    values: dict[str, Value]
    paper: dict[str, float] = field(default_factory=dict)
    missing: tuple[str, ...] = ()


@dataclass(frozen=True)
class Table:
    """A titled table; `paper_label` names the source and scale of the rows' paper numbers."""

    key: str
    title: str
    columns: tuple[Column, ...]
    rows: tuple[Row, ...]
    notes: tuple[str, ...] = ()
    paper_label: str | None = None
    count_header: str = "seeds"

    def paper_columns(self) -> set[str]:
        return {k for row in self.rows for k in row.paper}


@dataclass(frozen=True)
class ColumnSpec:
    """How to compute a column: the roles it reads and a function of their pooled records
    (called with the study's `weighting` as a keyword)."""

    column: Column
    roles: tuple[str, ...]
    compute: Callable[..., Estimate | None]


def format_number(x: float, unit: Unit) -> str:
    scale = 100.0 if unit == "percent" else 1.0
    return f"{x * scale:.{DECIMALS[unit]}f}"


def format_estimate(est: Estimate | None, unit: Unit) -> str | None:
    """`12.3 ± 1.4` (percent units are scaled by 100); None when there is no estimate."""
    if est is None:
        return None
    text = format_number(est.mean, unit)
    if est.se is not None:
        text += f" ± {format_number(est.se, unit)}"
    return text


def best_rows(table: Table) -> dict[str, set[int]]:
    """Per column with a direction, the rows holding its best complete value (ties at display
    precision all count); only where at least two rows compete."""
    best: dict[str, set[int]] = {}
    for col in table.columns:
        if col.better is None:
            continue
        shown = {i: float(format_number(v.estimate.mean, col.unit))
                 for i, row in enumerate(table.rows)
                 if (v := row.values.get(col.key)) and v.estimate and not v.incomplete}
        if len(shown) < 2:
            continue
        target = (max if col.better == "high" else min)(shown.values())
        best[col.key] = {i for i, x in shown.items() if x == target}
    return best


def seed_groups(cells: Sequence[CellRecord], label: Callable[[CellRecord], str],
                order: Callable[[CellRecord], tuple]) -> list[tuple[str, list[CellRecord]]]:
    """Cells grouped by label (cells differing only by seed share one), in `order`."""
    groups: dict[str, list[CellRecord]] = {}
    for cell in sorted(cells, key=order):
        groups.setdefault(label(cell), []).append(cell)
    return list(groups.items())


def role_records(study: Study, cells: list[CellRecord], role: str
                  ) -> tuple[pd.DataFrame | None, list[str]]:
    """The pooled episodes of one role over the cells (each stage key once), and a line per
    cell whose stage is not done."""
    frames, seen, missing = [], set(), []
    for cell in cells:
        stage = cell.stage(role)
        if stage is None:
            missing.append(f"{cell.name}: no {role} stage in the plan")
        elif not stage.done:
            missing.append(f"{cell.name}: {stage.describe()}")
        elif stage.key not in seen:
            seen.add(stage.key)
            frames.append(study.reader.episodes(stage))
    return (pd.concat(frames, ignore_index=True) if frames else None), missing


def metric_rows(study: Study, groups: list[tuple[str, list[CellRecord]]],
                specs: Sequence[ColumnSpec]) -> tuple[Row, ...]:
    """One row per group: each column computed over the group's pooled records."""
    rows = []
    roles = sorted({r for spec in specs for r in spec.roles})
    for label, cells in groups:
        pooled = {role: role_records(study, cells, role) for role in roles}
        values = {}
        for spec in specs:
            frames = [pooled[r][0] for r in spec.roles]
            incomplete = any(pooled[r][1] for r in spec.roles)
            est = (None if any(f is None for f in frames)
                   else spec.compute(*frames, weighting=study.weighting))
            values[spec.column.key] = Value(est, incomplete)
        missing = tuple(dict.fromkeys(m for r in roles for m in pooled[r][1]))
        seeds = len({c.params.get("seed") for c in cells})
        rows.append(Row(label, seeds, values, missing=missing))
    return tuple(rows)


def count_span(values: set[int], noun: str) -> str:
    """{3} -> `3 scenes`, {1} -> `1 scene`, {3, 10} -> `3–10 scenes`."""
    low, high = min(values), max(values)
    amount = f"{low}" if low == high else f"{low}–{high}"
    return f"{amount} {noun}" + ("" if high == 1 else "s")


def sample_text(scenes: set[int], rollouts: set[int], skipped: set[int], lacking: str) -> str:
    """`10 scenes × 4 rollouts`, with `(7 scenes without <lacking> skipped)` when any were."""
    text = f"{count_span(scenes, 'scene')} × {count_span(rollouts, 'rollout')}"
    if max(skipped) > 0:
        text += f" ({count_span(skipped, 'scene')} without {lacking} skipped)"
    return text


def sample_note(study: Study, cells: Sequence[CellRecord], roles: Sequence[str]) -> str | None:
    """What one cell's evaluation of each role rests on, e.g. `Sample per cell: eval/self-play
    10 scenes × 4 rollouts; eval/human-replay 3 scenes × 4 rollouts (7 scenes without an SDC
    skipped; 5 on a stand-in ego)`, and the event behaviour the stages ran with; ranges where
    the cells differ. None when no stage of these roles is done."""
    parts, behaviours = [], set()
    for role in roles:
        stages = {s.key: s for c in cells if (s := c.stage(role)) is not None and s.done}
        if not stages:
            continue
        scenes, rollouts, skipped, stand_ins = set(), set(), set(), set()
        for stage in stages.values():
            frame = study.reader.episodes(stage)
            metrics = study.reader.metrics(stage)
            scenes.add(int(frame["scenario_id"].nunique()))
            rollouts.add(int(frame["rollout"].nunique()))
            skipped.add(int(metrics.get("skipped_without_sdc") or 0))
            stand_ins.add(int(metrics.get("stand_in_sdc_scenes") or 0))
            behaviours.add(event_behaviour_text(metrics))
        text = sample_text(scenes, rollouts, skipped, "an SDC")
        if max(stand_ins) > 0:
            text += f" ({count_span(stand_ins, 'scene')} on a stand-in ego)"
        parts.append(f"{role} {text}")
    if not parts:
        return None
    return ("Sample per cell: " + "; ".join(parts) + ". Events at evaluation: "
            + "; ".join(sorted(behaviours)) + ".")


def event_behaviour_text(metrics: dict) -> str:
    """What an eval stage did at events, from its metrics: `remove at collision, remove at
    off-road`; stages from before the setting existed drove on (`continue`)."""
    collision = metrics.get("collision_behaviour") or "continue"
    offroad = metrics.get("offroad_behaviour") or "continue"
    return f"{collision} at collision, {offroad} at off-road"


def stage_lines(unfinished: list[tuple[StageRecord, list[str]]]) -> list[str]:
    """A line per unfinished stage: what, why, where the log is, which cells it holds up."""
    lines = []
    for stage, cells in unfinished:
        shown = ", ".join(cells[:4]) + (f" and {len(cells) - 4} more" if len(cells) > 4 else "")
        lines.append(f"{stage.describe()} — cells: {shown}")
    return lines
