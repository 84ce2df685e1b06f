"""The curriculum grid's table and figure (sweeps.beyond_curriculum): the failure sampler
against the uniform draw, per lambda.

  target        per seed and lambda, the uniform run's final training score
                (`experiments.reports.training`: the episode-weighted score of the last 10 % of
                its steps)
  steps to it   a run's first update at which its trailing training score, over a window as
                wide as that final window (10 % of the uniform run's steps), reaches the
                target; "not reached" when no update does. A uniform run reaches its own
                target by its end at the latest, so its row is the baseline.
  at-fault      the held-out human-replay at-fault collision rate (eval/human-replay).

The failure sampler's training score is measured on its own draw, which leans toward the
scenes the policy fails on, so reaching the uniform score on that harder mix is a conservative
test; the held-out at-fault rate compares both on the same test scenes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from experiments.reports.layouts import HR, anchor_label, mean_of
from experiments.reports.records import CellRecord, Study
from experiments.reports.runs import across_runs, across_values
from experiments.reports.stats import Estimate
from experiments.reports.tables import (
    Column,
    ColumnSpec,
    Row,
    Table,
    Value,
    run_estimates,
    seed_groups,
    stage_missing,
)
from experiments.reports.training import FINAL_SHARE, plateau, window_score

GRID = "curriculum"
UNIFORM = "uniform"
COLUMNS = (
    Column("steps_to_target", "steps to the uniform final score", "count", "low"),
    Column("not_reached", "seeds not reaching it", "count"),
    Column("final", "final training score (%)", "percent", "high"),
    Column("hr_score", "HR score (%)", "percent", "high"),
    Column("hr_at_fault", "HR at-fault (%)", "percent", "low"),
)
HR_SPECS = (ColumnSpec(COLUMNS[3], (HR,), mean_of("score")),
            ColumnSpec(COLUMNS[4], (HR,), mean_of("at_fault_collision")))


def steps_to_reach(rows: Sequence[dict], target: float, window_steps: float) -> int | None:
    """The first `global_step` at which the training score over (step - window, step] is at
    least `target`; None when no update's window reaches it."""
    steps = sorted({int(r["global_step"]) for r in rows if r.get("global_step") is not None})
    for step in steps:
        score = window_score(rows, step - window_steps, step)
        if score is not None and score >= target:
            return step
    return None


def sampler_of(cell: CellRecord) -> str:
    return str(cell.params.get("scene_sampler") or UNIFORM)


def _label(cell: CellRecord) -> str:
    return f"{sampler_of(cell)} sampler · {anchor_label(cell.params)}"


def _order(cell: CellRecord) -> tuple:
    p = cell.params
    return (p.get("kl_coef") or 0.0, sampler_of(cell) != UNIFORM, p.get("seed") or 0)


def _pair_key(cell: CellRecord) -> tuple:
    p = cell.params
    return (p.get("kl_coef") or 0.0, p.get("anchor_minutes"), p.get("seed"))


def _history(study: Study, cell: CellRecord) -> list[dict] | None:
    stage = cell.stage("ppo")
    return study.reader.history(stage) if stage is not None and stage.done else None


def seed_steps(study: Study, cells: Sequence[CellRecord], uniform: dict[tuple, CellRecord]
               ) -> dict[object, int | None]:
    """Per seed of `cells` whose run and uniform partner are both done: its steps to the
    partner's final training score (None: not reached)."""
    out: dict[object, int | None] = {}
    for cell in cells:
        partner = uniform.get(_pair_key(cell))
        rows = _history(study, cell)
        base = _history(study, partner) if partner is not None else None
        summary = plateau(base) if base else None
        if not rows or summary is None or summary.final_score is None:
            continue
        out[cell.params.get("seed")] = steps_to_reach(rows, summary.final_score,
                                                      FINAL_SHARE * summary.steps)
    return out


def _row(study: Study, label: str, cells: list[CellRecord],
         uniform: dict[tuple, CellRecord]) -> tuple[Row, str]:
    steps = seed_steps(study, cells, uniform)
    reached = [float(s) for s in steps.values() if s is not None]
    finals = [p.final_score for c in cells if (h := _history(study, c)) and (p := plateau(h))]
    missing = tuple(dict.fromkeys(m for c in cells for role in ("ppo", HR)
                                  if (m := stage_missing(c, role))))
    partners = [uniform.get(_pair_key(c)) for c in cells]
    incomplete = bool(missing) or len(steps) < len(cells) or None in partners
    values = {"steps_to_target": Value(across_values(reached), incomplete),
              "not_reached": Value(_count(len(steps) - len(reached), len(steps)), incomplete),
              "final": Value(across_values(finals), incomplete)}
    for spec in HR_SPECS:
        per_run, lacking = run_estimates(study, cells, spec)
        values[spec.column.key] = Value(across_runs(list(per_run.values())), lacking)
    seeds = len({c.params.get("seed") for c in cells})
    return Row(label, seeds, values, missing=missing), _seed_text(label, steps)


def _count(value: int, runs: int) -> Estimate | None:
    return Estimate(float(value), None, max(runs, 1), 0, runs=max(runs, 1)) if runs else None


def _seed_text(label: str, steps: dict[object, int | None]) -> str:
    parts = [f"seed {seed}: " + ("not reached" if s is None else f"{s:,}")
             for seed, s in sorted(steps.items(), key=lambda kv: str(kv[0]))]
    return f"{label}: " + ("; ".join(parts) if parts else "no finished pair of runs")


def curriculum_table(study: Study) -> Table:
    """One row per (sampler, lambda): steps to the uniform run's final training score, the
    final score, and the held-out human-replay score and at-fault rate (module docstring)."""
    cells = study.grid(GRID)
    uniform = {_pair_key(c): c for c in cells if sampler_of(c) == UNIFORM}
    rows, seed_lines = [], []
    for label, group in seed_groups(cells, _label, _order):
        row, line = _row(study, label, group, uniform)
        rows.append(row)
        seed_lines.append(line)
    notes = (f"Steps to the uniform final score: per seed, the first update at which a run's "
             f"training score over a trailing window of {FINAL_SHARE:.0%} of the uniform "
             "run's steps reaches the final training score of the uniform run of the same "
             "seed and lambda; the mean over the seeds that reach it, with the t-interval "
             "across them. A failure-sampler run's training score is measured on its own, "
             "harder draw of scenes.",
             "Steps per seed: " + " | ".join(seed_lines) if seed_lines else "")
    return Table(GRID, "Scenario curriculum: failure sampler vs uniform draw", COLUMNS,
                 tuple(rows), tuple(n for n in notes if n), None)


def curriculum_figure(study: Study):
    """Per lambda, training score against agent steps (one line per run, coloured by sampler;
    dotted: each seed's uniform final score) above the failure sampler's draw (entropy in
    bits, log2 N when uniform)."""
    cells = [c for c in study.grid(GRID) if _history(study, c)]
    if not cells:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lambdas = sorted({c.params.get("kl_coef") or 0.0 for c in cells})
    fig, axes = plt.subplots(2, len(lambdas), figsize=(5.0 * len(lambdas), 6.0), squeeze=False,
                             constrained_layout=True, sharex="col")
    colors = {UNIFORM: "tab:blue", "failure": "tab:orange"}
    for column, lam in enumerate(lambdas):
        score_ax, draw_ax = axes[0, column], axes[1, column]
        for cell in (c for c in cells if (c.params.get("kl_coef") or 0.0) == lam):
            _draw_run(score_ax, draw_ax, _history(study, cell), colors[sampler_of(cell)],
                      sampler_of(cell) == UNIFORM)
        score_ax.set_title(f"λ={lam:g}", fontsize=9)
        score_ax.set_ylabel("training score", fontsize=8)
        draw_ax.set_ylabel("failure sampler entropy (bits)", fontsize=8)
        draw_ax.set_xlabel("agent steps", fontsize=8)
    handles = [plt.Line2D([], [], color=c) for c in colors.values()]
    fig.legend(handles, [f"{s} sampler" for s in colors], loc="outside lower center", ncol=2,
               fontsize=8)
    fig.suptitle("Scenario curriculum: training score (dotted: uniform final score per seed) "
                 "and the failure sampler's draw")
    return fig


def _draw_run(score_ax, draw_ax, rows: list[dict], color: str, uniform: bool) -> None:
    steps = [float(r.get("global_step", math.nan)) for r in rows]
    scored = [(x, float(r["score"])) for x, r in zip(steps, rows, strict=True)
              if r.get("score") is not None]
    if scored:
        score_ax.plot(*zip(*scored, strict=True), color=color, linewidth=0.9, alpha=0.8)
    drawn = [(x, float(r["sampler_entropy_bits"])) for x, r in zip(steps, rows, strict=True)
             if r.get("sampler_entropy_bits") is not None]
    if drawn:
        draw_ax.plot(*zip(*drawn, strict=True), color=color, linewidth=0.9)
    summary = plateau(rows)
    if uniform and summary is not None and summary.final_score is not None:
        score_ax.axhline(summary.final_score, color=color, linestyle=":", linewidth=0.8)
