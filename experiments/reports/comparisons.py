"""The paper's comparisons as paired differences across runs, with the probability of improvement.

Per grid: every anchored row against lambda 0 (at the same map count in map scaling), each
anchor budget against the next larger one, and each map count against the next larger one (at
the same anchor setting). A comparison "B − A" pairs the runs of A and B that share a seed; per
pair, B's estimate minus A's over the test scenes both evaluated (`stats.paired_gap`), then the
mean over pairs with its t-interval (`runs.paired_over_runs`). P(B better) is rliable's
probability of improvement over all pairs of runs (`runs.probability_of_improvement`), in the
direction that is better for the metric. The paper's difference (of its two rows' printed
numbers) stands beside ours where it has both rows.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from experiments.reports import paper_rows
from experiments.reports.layouts import cell_label, cell_order
from experiments.reports.paper_numbers import PaperValue
from experiments.reports.records import CellRecord, Study
from experiments.reports.runs import paired_over_runs, probability_of_improvement
from experiments.reports.stats import Estimate, clustered_mean, paired_gap
from experiments.reports.tables import (
    Column,
    Row,
    Table,
    Value,
    run_frames,
    seed_groups,
    stage_missing,
)

SP, HR = "eval/self-play", "eval/human-replay"


@dataclass(frozen=True)
class Metric:
    """A compared metric: key (as in the grid's table), header, role, record column, better."""

    key: str
    header: str
    role: str
    column: str
    better: str


HUMAN_DATA_METRICS = (Metric("hr_score", "HR score", HR, "score", "high"),
                      Metric("hr_at_fault", "HR at-fault", HR, "at_fault_collision", "low"),
                      Metric("hr_collision", "HR collision", HR, "collision", "low"),
                      Metric("sp_collision", "SP collision", SP, "collision", "low"))
MAP_METRICS = (Metric("sp_at_fault", "SP at-fault", SP, "at_fault_collision", "low"),
               Metric("hr_at_fault", "HR at-fault", HR, "at_fault_collision", "low"),
               Metric("hr_collision", "HR collision", HR, "collision", "low"),
               Metric("hr_score", "HR score", HR, "score", "high"))


def _setting(cell: CellRecord) -> tuple:
    """The anchor setting of a cell: (anchor minutes or None, lambda)."""
    p = cell.params
    return (p.get("anchor_minutes"), p.get("kl_coef") or 0.0)


def _anchored(cell: CellRecord) -> bool:
    minutes, kl = _setting(cell)
    return minutes is not None and kl > 0


Group = tuple[str, list[CellRecord]]


def comparison_pairs(groups: Sequence[Group], by_maps: bool) -> list[tuple[Group, Group]]:
    """(A, B) group pairs to compare as B − A (module docstring), in the groups' order."""
    def maps(group: Group):
        return group[1][0].params.get("train_scenarios") if by_maps else None

    def setting(group: Group) -> tuple:
        return _setting(group[1][0])

    anchored = [g for g in groups if _anchored(g[1][0])]
    pairs = [(base, g) for g in anchored for base in groups
             if setting(base) == (None, 0.0) and maps(base) == maps(g)]
    pairs += _consecutive(anchored, lambda g: (maps(g), setting(g)[1]),
                          lambda g: float(setting(g)[0]))
    if by_maps:
        pairs += _consecutive(list(groups), setting, lambda g: float(maps(g) or 0))
    return pairs


def _consecutive(groups: list[Group], same, order) -> list[tuple[Group, Group]]:
    """Each group against the next by `order` among the groups that agree on `same`."""
    buckets: dict = {}
    for group in groups:
        buckets.setdefault(same(group), []).append(group)
    out = []
    for members in buckets.values():
        ordered = sorted(members, key=order)
        out += [(a, b) for a, b in zip(ordered, ordered[1:], strict=False)
                if order(a) != order(b)]
    return out


def compare(study: Study, first: list[CellRecord], second: list[CellRecord], metric: Metric
            ) -> tuple[Value, Value, int]:
    """(B − A paired over seeds, P(B better), the number of seeds paired) for one metric."""
    a_runs, a_missing = run_frames(study, first, (metric.role,))
    b_runs, b_missing = run_frames(study, second, (metric.role,))
    shared = [seed for seed in a_runs if seed in b_runs]
    diff = paired_over_runs([paired_gap(a_runs[s][0], b_runs[s][0], metric.column,
                                        study.weighting) for s in shared])
    a_values, b_values = ([e.mean for frames in runs.values()
                           if (e := clustered_mean(frames[0], metric.column, study.weighting))]
                          for runs in (a_runs, b_runs))
    p = probability_of_improvement(a_values, b_values, metric.better == "high")
    pairs = len(a_values) * len(b_values)
    p_est = (None if p is None else
             Estimate(p, None, pairs, 0, degenerate="1 run pair" if pairs == 1 else None))
    incomplete = a_missing or b_missing
    return Value(diff, incomplete), Value(p_est, incomplete), len(shared)


def paper_difference(table_key: str, first: CellRecord, second: CellRecord, key: str
                     ) -> PaperValue | None:
    """The paper's B − A from its two rows' printed numbers, where it has both as numbers."""
    lookup = paper_rows.LOOKUPS.get(table_key)
    if lookup is None:
        return None
    a, b = lookup(first.params).get(key), lookup(second.params).get(key)
    if a is None or b is None or a.text is not None or b.text is not None:
        return None
    return PaperValue(b.value - a.value, None, f"{a.source} (difference of its rows)", a.scale)


def comparison_table(study: Study, grid: str, table_key: str, metrics: Sequence[Metric],
                     by_maps: bool) -> Table:
    """The grid's comparisons (module docstring) as a table: per metric Δ and P(better)."""
    groups = seed_groups(study.grid(grid), cell_label, cell_order)
    cols = []
    for m in metrics:
        cols += [Column(f"d_{m.key}", f"Δ {m.header} (pp)", "percent", None, (-1.0, 1.0)),
                 Column(f"p_{m.key}", f"P(better) {m.header}", "number", None, (0.0, 1.0))]
    rows = []
    for (a_label, a_cells), (b_label, b_cells) in comparison_pairs(groups, by_maps):
        values, paired, paper = {}, 0, {}
        for m in metrics:
            diff, p, n = compare(study, a_cells, b_cells, m)
            values[f"d_{m.key}"], values[f"p_{m.key}"] = diff, p
            paired = max(paired, n)
            theirs = paper_difference(table_key, a_cells[0], b_cells[0], m.key)
            if theirs is not None:
                paper[f"d_{m.key}"] = theirs
        missing = tuple(dict.fromkeys(line for c in [*a_cells, *b_cells]
                                      for line in (stage_missing(c, m.role) for m in metrics)
                                      if line))
        rows.append(Row(f"{b_label} − {a_label}", paired, values, paper, missing))
    notes = ["Paired differences, second row minus first (in percentage points for rates): "
             "per seed both rows ran, the difference of the two runs' estimates over the test "
             "scenes both evaluated (same scenes, same evaluation seed), then the mean over "
             "seeds with its t-interval; an interval that excludes 0 is an effect at the 95 % "
             "level (on the logit scale of -100-100 pp, so it stays within them). P(better): the "
             "probability that a run of "
             "the second row beats a run of the first on this metric (rliable's probability "
             "of improvement, over all pairs of runs, ties counting one half); the runs column "
             "counts the seeds paired."]
    return Table(f"{table_key}-comparisons", f"Comparisons ({grid}): paired differences across "
                 "runs and probability of improvement", tuple(cols), tuple(rows), tuple(notes),
                 "paper", "runs")


def comparison_tables(study: Study) -> dict[str, Table]:
    """By the key of the table they follow: the comparisons of each grid the paper compares."""
    return {"human-data": comparison_table(study, "human-data-scaling", "human-data",
                                           HUMAN_DATA_METRICS, by_maps=False),
            "map-scaling": comparison_table(study, "map-scaling", "map-scaling", MAP_METRICS,
                                            by_maps=True),
            "kl-coef": comparison_table(study, "kl-coef", "kl-coef", HUMAN_DATA_METRICS,
                                        by_maps=False)}
