"""The map-scaling pilot's table and verdicts (sweeps.beyond_map_pilot): per training-scene
count and lambda, the self-play score on the policy's own training scenes and on held-out test
scenes, their difference (the generalization gap), and the held-out human-replay at-fault and
collision rates; then whether the gap and the at-fault rate fall from the fewest training scenes
to the most.

  gap         per run, training-scene score minus held-out score; the two evaluations roll
              out different scenes, so its standard error is that of a difference of two
              independent clustered means, sqrt(se_train^2 + se_heldout^2); then across runs.
  verdicts    per lambda setting, the most scenes' row minus the fewest's, paired by seed: for
              the gap, the difference of the two runs' gaps (s.e. combined likewise); for the
              at-fault rate, the difference over the same test scenes
              (`comparisons.compare`). The mean over seeds with its 95 % t-interval on the
              logit scale of the difference's range (±200 pp for a change of a gap, ±100 pp
              for a rate): "effect visible" where it excludes 0 below, "reversed" where it
              excludes 0 above, otherwise "not visible" (also with fewer than 2 paired seeds:
              one run's interval leaves out the variance between training runs).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from experiments.pipeline.vocabulary import TRAIN_SCENES_ROLE
from experiments.reports.comparisons import HR, SP, compare
from experiments.reports.layouts import anchor_label, rate
from experiments.reports.paper_rows import with_paper
from experiments.reports.records import CellRecord, Study
from experiments.reports.runs import across_runs, bounded
from experiments.reports.stats import Estimate, clustered_mean
from experiments.reports.tables import (
    Column,
    ColumnSpec,
    Table,
    metric_rows,
    run_frames,
    sample_note,
    seed_groups,
)
from experiments.reports.verdicts import AT_FAULT, MIN_SEEDS, Verdict, judge, points

GRID = "map-pilot"
TRAIN = TRAIN_SCENES_ROLE
PAPER_ABSENT = {GRID: "the paper reports no score on its training scenes"}
ABSENT_BECAUSE = {GRID: "no map-pilot cells"}
VERDICT_WORDS = {"established": "effect visible", "contradicted": "reversed",
                 "not established": "not visible", "not measured yet": "not measured yet"}
# The paper's map-scaling numbers from its text (10 -> 50k training scenes), per anchor setting.
PAPER_AT_FAULT = {False: "HR at-fault 14 % at 10 scenes → 0.5–1 % at 50k (Δ −13 to −13.5 pp); "
                         "HR collision 25.2 % → 2 %",
                  True: "HR at-fault 14 % at 10 scenes → 0.7 % at 50k (Δ −13.3 pp, 30-min "
                        "anchor)"}
VERDICT_NOTE = ("Verdicts: the most training scenes minus the fewest, per λ, paired by seed, "
                "with the 95 % interval across seeds; effect visible only where it excludes 0 "
                "in the direction the paper reports (falling), reversed where it excludes 0 "
                "the other way, otherwise not visible.")
PAPER_GAP = ("no training-scene score; its held-out at-fault falls 14 % → 0.5–1 % from 10 to "
             "50k scenes")


def generalization_gap(train, heldout, weighting: str) -> Estimate | None:
    """One run's training-scene self-play score minus its held-out one (module docstring)."""
    a, b = (clustered_mean(f, "score", weighting) for f in (train, heldout))
    return None if a is None or b is None else difference(b, a)


def difference(first: Estimate, second: Estimate) -> Estimate:
    """`second - first` of two estimates from independent samples (different scenes)."""
    se = (None if first.se is None or second.se is None
          else math.sqrt(first.se**2 + second.se**2))
    return Estimate(second.mean - first.mean, se, min(first.n, second.n),
                    min(first.n_scenarios, second.n_scenarios))


SPECS = (rate("train_score", "training-scene SP score (%)", TRAIN, "score", "high"),
         rate("heldout_score", "held-out SP score (%)", SP, "score", "high"),
         ColumnSpec(Column("generalization_gap", "gap: training − held-out (pp)", "percent",
                           None, (-1.0, 1.0)), (TRAIN, SP), generalization_gap),
         rate("hr_at_fault", "held-out HR at-fault (%)", HR, "at_fault_collision"),
         rate("hr_collision", "held-out HR collision (%)", HR, "collision"))


def scenes_of(cell: CellRecord) -> int:
    return int(cell.params.get("train_scenarios") or 0)


def anchored(cell: CellRecord) -> bool:
    return cell.params.get("anchor_minutes") is not None and (cell.params.get("kl_coef") or 0) > 0


def row_label(cell: CellRecord) -> str:
    return f"{scenes_of(cell)} scenes · {anchor_label(cell.params)}"


def pilot_groups(study: Study) -> list[tuple[str, list[CellRecord]]]:
    """Rows: per lambda setting (lambda 0 first), the training-scene counts in order."""
    return seed_groups(study.grid(GRID), row_label,
                       lambda c: (anchored(c), c.params.get("kl_coef") or 0.0, scenes_of(c),
                                  c.params.get("seed") or 0))


def pilot_table(study: Study, with_verdicts: bool = True) -> Table:
    """One row per (training scenes, lambda): the columns of SPECS; the verdict lines follow
    in the notes (`with_verdicts`; a page that leads with them leaves them out)."""
    groups = pilot_groups(study)
    cells = [c for _, group in groups for c in group]
    table = Table(GRID, "Map-scaling pilot: generalization gap and held-out at-fault over "
                  "training scenes", tuple(s.column for s in SPECS),
                  metric_rows(study, groups, SPECS), _notes(study, cells, with_verdicts))
    return with_paper(table, groups)


def _notes(study: Study, cells: list[CellRecord], with_verdicts: bool) -> tuple[str, ...]:
    sample = sample_note(study, cells, (TRAIN, SP, HR))
    notes = [f"Training-scene score: self-play on the first scenes of the cell's own training "
             f"set (`{TRAIN}`: the first min(n, eval_limit) of the n scenes its PPO trained on); "
             "held-out: self-play and human-replay on the store's test split. Gap: per run the "
             "training-scene score minus the held-out one (different scenes, so the two "
             "standard errors combine in quadrature), then across runs."]
    if with_verdicts:
        notes += [VERDICT_NOTE, *(v.line() for v in pilot_verdicts(study))]
    return (sample, *notes) if sample else tuple(notes)


def _gap_change(study: Study, first: list[CellRecord], second: list[CellRecord]
                ) -> Estimate | None:
    """`second`'s gap minus `first`'s, paired by seed, across seeds on the logit scale of
    [-2, 2] (a change of a difference of rates)."""
    roles = (TRAIN, SP)
    a_runs, _ = run_frames(study, first, roles)
    b_runs, _ = run_frames(study, second, roles)
    per_seed = []
    for seed in (s for s in a_runs if s in b_runs):
        a = generalization_gap(*a_runs[seed], weighting=study.weighting)
        b = generalization_gap(*b_runs[seed], weighting=study.weighting)
        if a is not None and b is not None:
            per_seed.append(difference(a, b))
    return bounded(across_runs(per_seed), -2.0, 2.0)


def verdict_word(est: Estimate | None) -> str:
    """The pilot's verdict of a change that the paper expects to be negative."""
    word = VERDICT_WORDS[judge(est, -1)]
    if est is not None and word == "not visible" and (est.runs < MIN_SEEDS
                                                      or est.interval != "runs"):
        return f"{word} (fewer than {MIN_SEEDS} paired seeds: no interval across seeds)"
    return word


def pilot_verdicts(study: Study) -> list[Verdict]:
    """Per lambda setting with at least two training-scene counts: does the gap fall from the
    fewest scenes to the most, and does the held-out human-replay at-fault rate."""
    by_setting: dict[tuple, list[tuple[str, list[CellRecord]]]] = {}
    for label, cells in pilot_groups(study):
        p = cells[0].params
        by_setting.setdefault((p.get("anchor_minutes"), p.get("kl_coef") or 0.0), []).append(
            (label, cells))
    out = []
    for members in by_setting.values():
        if len(members) < 2:
            continue
        (a_label, a_cells), (b_label, b_cells) = members[0], members[-1]
        where = f"{b_label} − {a_label}"
        gap = _gap_change(study, a_cells, b_cells)
        out.append(Verdict("The generalization gap falls with more training scenes", where,
                           points(gap), PAPER_GAP, verdict_word(gap)))
        diff, _, _ = compare(study, a_cells, b_cells, AT_FAULT)
        at_fault = bounded(diff.estimate, -1.0, 1.0)
        out.append(Verdict("Held-out HR at-fault falls with more training scenes", where,
                           points(at_fault), PAPER_AT_FAULT[anchored(a_cells[0])],
                           verdict_word(at_fault)))
    return out


def verdict_lines(studies: Sequence[tuple[str, Study]]) -> list[str]:
    """Each study's verdict lines under its label (a generator's sweep)."""
    lines = []
    for label, study in studies:
        found = pilot_verdicts(study)
        lines.append(f"- **{label}**" + ("" if found else ": no pair of training-scene counts "
                                          "with finished cells yet"))
        lines += [f"  {v.line()}" for v in found]
    return lines


TABLES = (pilot_table,)
