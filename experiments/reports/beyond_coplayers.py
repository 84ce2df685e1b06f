"""The anchor-coplayers grid's table and figure: per co-player share p and lambda, the score
and at-fault rates in self-play and human-replay, their gap, and the realism meta-metric.

A row pools the cells that differ only by seed (sweeps.beyond_coplayers); the question it
answers: does giving a share of the co-players to the anchor narrow the human-replay minus
self-play at-fault gap, and keep the policy as human-like, as the KL term does, and at what
cost in score?
"""

from __future__ import annotations

from dataclasses import replace

from experiments.reports.figures import _as_point, _draw_series, _gap_point, _point, _pyplot
from experiments.reports.layouts import (
    HR,
    REALISM,
    REALISM_FIELDS,
    SP,
    _at_fault_gap,
    _realism_row,
    _with_sample,
    rate,
)
from experiments.reports.records import CellRecord, Study
from experiments.reports.runs import bounded
from experiments.reports.tables import Column, ColumnSpec, Table, metric_rows, seed_groups

GRID = "anchor-coplayers"
META = Column(REALISM_FIELDS[0][0], "realism meta-metric", "number", "high")
SHARE = "anchor_co_player_share"
PAPER_ABSENT = {GRID: "the paper trains no anchor-driven co-players"}
ABSENT_BECAUSE = {GRID: "no anchor-coplayers cells"}


def share_of(cell: CellRecord) -> float:
    return float(cell.params.get(SHARE) or 0.0)


def kl_of(cell: CellRecord) -> float:
    return float(cell.params.get("kl_coef") or 0.0)


def row_label(cell: CellRecord) -> str:
    minutes = cell.params.get("anchor_minutes")
    anchor = "no anchor" if minutes is None else f"{float(minutes):g} min anchor"
    return f"p={share_of(cell):g} · λ={kl_of(cell):g} ({anchor})"


def _groups(study: Study) -> list[tuple[str, list[CellRecord]]]:
    return seed_groups(study.grid(GRID), row_label,
                       lambda c: (kl_of(c), share_of(c), c.params.get("seed") or 0))


def _specs() -> list[ColumnSpec]:
    return [rate("sp_score", "SP score (%)", SP, "score", "high"),
            rate("hr_score", "HR score (%)", HR, "score", "high"),
            rate("sp_at_fault", "SP at-fault (%)", SP, "at_fault_collision"),
            rate("hr_at_fault", "HR at-fault (%)", HR, "at_fault_collision"),
            ColumnSpec(Column("gap", "HR − SP at-fault (pp)", "percent", "low", (-1.0, 1.0)),
                       (SP, HR), _at_fault_gap)]


def coplayers_table(study: Study) -> Table:
    """One row per (p, lambda): the episode columns of `_specs` and the realism meta-metric."""
    groups = _groups(study)
    specs = _specs()
    rows = []
    for row, (label, cells) in zip(metric_rows(study, groups, specs), groups, strict=True):
        realism = _realism_row(study, label, cells, (META,))
        rows.append(replace(row, values={**row.values, META.key: realism.values[META.key]},
                            missing=tuple(dict.fromkeys((*row.missing, *realism.missing)))))
    cells = [c for _, group in groups for c in group]
    notes = ["p: the share of each training world's other agents (all but the SDC or its first "
             "agent) driven by the frozen anchor, sampling its actions; the learner trains on "
             "the rest. Evaluations drive every agent (self-play) or the SDC (human-replay) with "
             "the learned policy, as in the paper's cells; the p = 0 rows are the human-data "
             "grid's λ = 0 and reference-anchor cells.",
             "Gap: human-replay minus self-play at-fault rate over the scenarios both hold "
             "(paired per run), in percentage points.",
             f"Realism: the WOSAC meta-metric of the policy's own rollouts (`{REALISM}`), the "
             "mean over scenes per run."]
    return Table(GRID, "The anchor as a co-player: share p of anchor-driven co-players × λ",
                 (*(s.column for s in specs), META), tuple(rows),
                 _with_sample(study, cells, specs, notes))


PANELS = ((SP, "score", "self-play score (%)"), (HR, "score", "human-replay score (%)"),
          (SP, "at_fault_collision", "self-play at-fault (%)"),
          (HR, "at_fault_collision", "human-replay at-fault (%)"))


def _realism_point(study: Study, label: str, cells: list[CellRecord]):
    value = _realism_row(study, label, cells, (META,)).values[META.key]
    if value.estimate is None:
        return None
    # The meta-metric is a number in [0, 1], not a rate: its bar on the logit scale of [0, 1].
    mean, below, above, hollow = _as_point(bounded(value.estimate, 0.0, 1.0), value.incomplete)
    return mean / 100, below / 100, above / 100, hollow


def coplayers_figure(study: Study):
    """Six panels over p, one series per lambda: score and at-fault in self-play and
    human-replay, the human-replay minus self-play at-fault gap, and realism."""
    groups = _groups(study)
    if not any(_point(study, cells, SP, "score") for _, cells in groups):
        return None  # no finished self-play evaluation: an empty figure says nothing
    plt = _pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(13, 7), constrained_layout=True)
    by_kl: dict[float, list] = {}
    for label, cells in groups:
        by_kl.setdefault(kl_of(cells[0]), []).append((label, cells))
    titles = [t for _, _, t in PANELS] + ["human-replay − self-play at-fault (pp)",
                                          "realism meta-metric"]
    for kl, series in sorted(by_kl.items()):
        xs = [share_of(cells[0]) for _, cells in series]
        name = f"λ={kl:g}"
        for ax, (role, metric, _) in zip(axes.flat, PANELS, strict=False):
            _draw_series(ax, xs, [_point(study, c, role, metric) for _, c in series], name)
        _draw_series(axes.flat[4], xs, [_gap_point(study, c) for _, c in series], name)
        _draw_series(axes.flat[5], xs, [_realism_point(study, lb, c) for lb, c in series], name)
    for ax, title in zip(axes.flat, titles, strict=True):
        ax.set_xlabel("share p of anchor-driven co-players")
        ax.set_ylabel(title)
        ax.legend(fontsize=8)
    fig.suptitle(f"The anchor as a co-player ({', '.join(study.scales)} scale)")
    return fig


TABLES = (coplayers_table,)
FIGURES = {"anchor_coplayers": coplayers_figure}
