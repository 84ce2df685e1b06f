"""The table model (columns, rows, values with intervals) and its generic builder.

A row gathers the cells that differ only by seed (its runs); each column reads one or more
evaluation roles of those cells (e.g. `eval/self-play`), is computed per run and summarised
across runs (`experiments.reports.runs`). A value is incomplete when any of the row's cells
lacks a finished stage for a role the column reads; incomplete values are marked, never bolded.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import pandas as pd

from experiments.reports.paper_numbers import PaperValue
from experiments.reports.records import CellRecord, StageRecord, Study
from experiments.reports.runs import across_runs, bounded
from experiments.reports.stats import Estimate

Unit = Literal["percent", "m", "mps", "count", "number", "steps"]
Better = Literal["high", "low"] | None
DECIMALS = {"percent": 1, "m": 3, "mps": 2, "count": 0, "number": 3, "steps": 1}
# What a value of each unit can be unless its column says otherwise (rates, distances, speeds,
# counts and lengths are never negative); "number" (e.g. safe task completion) is not bounded.
NATURAL_BOUNDS = {"percent": (0.0, 1.0), "m": (0.0, math.inf), "mps": (0.0, math.inf),
                  "count": (0.0, math.inf), "steps": (0.0, math.inf)}


@dataclass(frozen=True)
class Column:
    """A column: its key, header (unit included), unit, which direction is better and the
    range its values can take (rates: 0-1 unless given, e.g. -1-1 for a difference)."""

    key: str
    header: str
    unit: Unit
    better: Better = None
    bounds: tuple[float, float] | None = None

    def limits(self) -> tuple[float, float] | None:
        if self.bounds is not None:
            return self.bounds
        return NATURAL_BOUNDS.get(self.unit)


@dataclass(frozen=True)
class Value:
    """One table entry: our estimate (None: nothing finished) and whether cells are missing."""

    estimate: Estimate | None
    incomplete: bool = False


@dataclass(frozen=True)
class Row:
    """A row: label, how many seeds (runs) it holds, values by column key, the paper's numbers
    by column key, and a line per missing or failed stage behind it."""

    label: str
    seeds: int
    values: dict[str, Value]
    paper: dict[str, PaperValue] = field(default_factory=dict)
    missing: tuple[str, ...] = ()


@dataclass(frozen=True)
class Table:
    """A titled table; `paper_label` heads its paper columns (their sources and scales are in
    the notes, `experiments.reports.paper_rows`)."""

    key: str
    title: str
    columns: tuple[Column, ...]
    rows: tuple[Row, ...]
    notes: tuple[str, ...] = ()
    paper_label: str | None = "paper"
    count_header: str = "runs"

    def paper_columns(self) -> set[str]:
        return {k for row in self.rows for k in row.paper}


@dataclass(frozen=True)
class ColumnSpec:
    """How to compute a column: the roles it reads and a function of one run's records of
    those roles (called with the study's `weighting` as a keyword)."""

    column: Column
    roles: tuple[str, ...]
    compute: Callable[..., Estimate | None]


def format_number(x: float, unit: Unit) -> str:
    scale = 100.0 if unit == "percent" else 1.0
    return f"{x * scale:.{DECIMALS[unit]}f}"


def format_estimate(est: Estimate | None, unit: Unit) -> str | None:
    """`12.3 [9.1, 15.5]` (the 95 % interval; percent units are scaled by 100), `12.3 [n/a: 1
    scene]` where the interval is degenerate, `12.3` for a plain number; None when there is no
    estimate."""
    if est is None:
        return None
    text = format_number(est.mean, unit)
    if est.degenerate is not None:
        text += f" [n/a: {est.degenerate}]"
    elif est.ci95 is not None:
        text += f" [{format_number(est.ci95[0], unit)}, {format_number(est.ci95[1], unit)}]"
    if est.iqm is not None:
        text += f" (IQM {format_number(est.iqm, unit)})"
    return text


def format_paper(value: PaperValue | None, unit: Unit) -> str:
    """The paper's number as printed there (`0.967 ± 0.006`, `0.5–1`), `—` where it has none."""
    if value is None:
        return "—"
    if value.text is not None:
        return value.text
    text = format_number(value.value, unit)
    if value.se is not None:
        text += f" ± {format_number(value.se, unit)}"
    return text


def clipped(table: Table) -> Table:
    """The table with every interval within its column's range: a column bounded on both sides
    (rates, differences of rates) gets its interval on the logit scale (`runs.bounded`); one
    bounded below only (distances, counts) has its t-interval cut there (the true value lies
    within the range, so the cut interval covers it as often)."""
    rows = []
    for row in table.rows:
        values = dict(row.values)
        for col in table.columns:
            value, limits = values.get(col.key), col.limits()
            est = value.estimate if value else None
            if est is not None and est.ci95 is not None and limits is not None:
                values[col.key] = replace(value, estimate=within_limits(est, limits))
        rows.append(replace(row, values=values))
    return replace(table, rows=tuple(rows))


def within_limits(est: Estimate, limits: tuple[float, float]) -> Estimate:
    """An estimate's interval within (low, high): on the logit scale where both are finite,
    cut where one is not."""
    low, high = limits
    if math.isfinite(low) and math.isfinite(high):
        return bounded(est, low, high)
    return replace(est, ci95=(max(est.ci95[0], low), min(est.ci95[1], high)))


ONE_RUN = "‡"


def single_run(row: Row) -> bool:
    """Whether the row's values rest on one run each (their intervals are within that run)."""
    runs = [v.estimate.runs for v in row.values.values() if v.estimate is not None]
    return bool(runs) and max(runs) == 1


def count_text(row: Row) -> str:
    """The runs column: `3`, `1 ‡` for a row of one run, `—` when the row has no seed."""
    if not row.seeds:
        return "—"
    return f"{row.seeds} {ONE_RUN}" if single_run(row) else str(row.seeds)


DEGENERATE_TEXT = {
    "scene": "fewer than 3 scenes behind a one-run interval (for event quantities: scenes "
             "with events)",
    "all equal": "every run (one run: every scene) gave the same value, so there is no "
                 "spread to measure",
    "1 run pair": "a probability of improvement over one pair of runs is 0, 0.5 or 1 and "
                  "measures nothing",
}


def interval_notes(table: Table, values_line: bool = True) -> list[str]:
    """What the table's intervals are (`values_line`), and what its markers mean (only those
    it uses)."""
    estimates = [v.estimate for row in table.rows for v in row.values.values() if v.estimate]
    if not estimates:
        return []
    lines = ["Values: the mean over runs (seeds) of each run's estimate, with its 95 % "
             "interval [low, high]: a t-interval across the runs' values (it includes the "
             "variance between training runs; conditional on the test scenes). Rates and "
             "their differences get it on the logit scale of their range (each run's rate as "
             "an empirical logit, (rate n + 1/2) / (n + 1)), mapped back, so it stays within "
             "0-100 % (+-100 pp); distances and counts have it cut at 0."
             ] if values_line else []
    if any(single_run(row) for row in table.rows):
        lines.append(f"{ONE_RUN} 1 run: the interval is that run's own t-interval over its "
                     "scenes (clustered by scene; for rates by the delta method on the logit "
                     "scale), without the variance between runs.")
    reasons = sorted({e.degenerate for e in estimates if e.degenerate})
    if reasons:
        kinds = dict.fromkeys("scene" if "scene" in r else r for r in reasons)
        lines.append("n/a: no interval (" + ", ".join(reasons) + "): " + "; ".join(
            DEGENERATE_TEXT[k] for k in kinds) + ".")
    if any(e.iqm is not None for e in estimates):
        lines.append("IQM: the interquartile mean over runs (rows of at least 5 runs).")
    return lines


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


def stage_missing(cell: CellRecord, role: str) -> str | None:
    """Why a cell has no finished stage for `role` (None when it has one)."""
    stage = cell.stage(role)
    if stage is None:
        return f"{cell.name}: no {role} stage in the plan"
    return None if stage.done else f"{cell.name}: {stage.describe()}"


def run_frames(study: Study, cells: Sequence[CellRecord], roles: Sequence[str]
               ) -> tuple[dict[object, list[pd.DataFrame]], bool]:
    """Per run (the cell's seed) the records of each role, for the cells that have all of
    them finished (a run whose stages another cell already gave counts once), and whether any
    cell lacked one."""
    runs: dict[object, list[pd.DataFrame]] = {}
    seen, incomplete = set(), False
    for cell in cells:
        if any(stage_missing(cell, role) for role in roles):
            incomplete = True
            continue
        keys = tuple(cell.stage(role).key for role in roles)
        if keys in seen:
            continue
        seen.add(keys)
        seed = cell.params.get("seed")
        runs[seed if seed not in runs else (seed, len(runs))] = [
            study.reader.episodes(cell.stage(role)) for role in roles]
    return runs, incomplete


def run_estimates(study: Study, cells: Sequence[CellRecord], spec: ColumnSpec
                  ) -> tuple[dict[object, Estimate | None], bool]:
    """Per run the column's estimate, and whether any cell lacked a stage it reads."""
    runs, incomplete = run_frames(study, cells, spec.roles)
    return ({seed: spec.compute(*frames, weighting=study.weighting)
             for seed, frames in runs.items()}, incomplete)


def metric_rows(study: Study, groups: list[tuple[str, list[CellRecord]]],
                specs: Sequence[ColumnSpec]) -> tuple[Row, ...]:
    """One row per group: each column computed per run and summarised across the runs."""
    rows = []
    roles = sorted({r for spec in specs for r in spec.roles})
    for label, cells in groups:
        values = {}
        for spec in specs:
            per_run, incomplete = run_estimates(study, cells, spec)
            values[spec.column.key] = Value(across_runs(list(per_run.values())), incomplete)
        missing = tuple(dict.fromkeys(m for r in roles for c in cells
                                      if (m := stage_missing(c, r))))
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
