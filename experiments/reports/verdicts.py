"""The paper's claims, each as verdict lines with our numbers beside the paper's.

A verdict rests on a paired difference across seeds (`comparisons.compare`: per seed both rows
ran, the difference of the two runs' estimates over the same test scenes, then the mean over
seeds with its 95 % interval on the logit scale of [-1, 1], `runs.bounded`):

  established       the interval excludes 0 on the side the paper claims;
  contradicted      it excludes 0 on the other side;
  not established   it holds 0, or rests on fewer than 2 paired seeds (one run's interval
                    leaves out the variance between training runs, so it cannot carry a claim).

The claims (DESIGN section 8, PAPER.md): a pinch of human data makes self-play human-like
(human-replay at-fault collisions and realism, the reference anchor against lambda 0); more
human data helps (each anchor budget against the next); more training maps help on held-out
maps (the fewest against the most training scenes, per anchor setting); lambda 0 reaches a high
self-play score but is not human-like (its human-replay minus self-play at-fault gap).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import pandas as pd

from experiments.reports import paper_numbers as paper
from experiments.reports.comparisons import HR, SP, Metric, compare
from experiments.reports.layouts import cell_label, cell_order
from experiments.reports.records import CellRecord, Study
from experiments.reports.runs import across_runs, across_values, bounded
from experiments.reports.stats import Estimate, clustered_mean, paired_gap
from experiments.reports.tables import run_frames, seed_groups

AT_FAULT = Metric("hr_at_fault", "HR at-fault", HR, "at_fault_collision", "low")
COLLISION = Metric("hr_collision", "HR collision", HR, "collision", "low")
REALISM = "eval/realism"
MIN_SEEDS = 2


@dataclass(frozen=True)
class Verdict:
    """One line: the claim, what was compared, our estimate, the paper's, the verdict."""

    claim: str
    comparison: str
    ours: str
    paper: str
    verdict: str

    def line(self) -> str:
        return (f"- **{self.claim}** ({self.comparison}): {self.ours}; paper: {self.paper}. "
                f"**{self.verdict}**.")


def judge(est: Estimate | None, expected_sign: int) -> str:
    """The verdict of a difference whose claimed direction has sign `expected_sign`."""
    if est is None:
        return "not measured yet"
    if est.ci95 is None or est.runs < MIN_SEEDS or est.interval != "runs":
        return "not established"
    low, high = est.ci95
    if (expected_sign < 0 and high < 0) or (expected_sign > 0 and low > 0):
        return "established"
    if (expected_sign < 0 and low > 0) or (expected_sign > 0 and high < 0):
        return "contradicted"
    return "not established"


def points(est: Estimate | None, unit: str = "pp") -> str:
    """`-5.2 pp [-9.0, -1.1] over 3 seeds` (a difference; unit "%" a rate, "meta-metric" a
    difference of WOSAC scores), or why there is no number."""
    if est is None:
        return "no finished pair yet"
    scale, sign, digits = {"pp": (100.0, "+", 1), "%": (100.0, "", 1)}.get(unit, (1.0, "+", 3))
    values = [est.mean, *(est.ci95 or ())]
    shown = [f"{v * scale:{sign}.{digits}f}" for v in values]
    text = f"{shown[0]} {unit}" if unit in ("pp", "%") else shown[0]
    if est.ci95 is not None:
        text += f" [{shown[1]}, {shown[2]}]"
    elif est.degenerate:
        text += f" [n/a: {est.degenerate}]"
    return text + f" over {est.runs} seed" + ("" if est.runs == 1 else "s")


def _difference(study: Study, first: list[CellRecord], second: list[CellRecord],
                metric: Metric) -> Estimate | None:
    diff, _, _ = compare(study, first, second, metric)
    return bounded(diff.estimate, -1.0, 1.0)


def _realism_difference(study: Study, first: list[CellRecord], second: list[CellRecord]
                        ) -> Estimate | None:
    """Second minus first realism meta-metric, paired by seed (each run's mean over scenes)."""
    def per_seed(cells: list[CellRecord]) -> dict:
        out = {}
        for cell in cells:
            stage = cell.stage(REALISM)
            payload = study.reader.realism(stage) if stage and stage.done else None
            frame = pd.DataFrame(list((payload or {}).get("scenes") or []))
            if "metametric" in frame:
                out[cell.params.get("seed")] = float(frame["metametric"].mean())
        return out

    a, b = per_seed(first), per_seed(second)
    diffs = [b[s] - a[s] for s in a if s in b]
    est = across_values(diffs)
    if est is not None and len(diffs) >= MIN_SEEDS:
        est = bounded(est, -1.0, 1.0)
    return est


def _paper_gap(key: str, first: float | None, second: float | None) -> str:
    """Table 1's second row minus its first (anchor minutes, None: lambda 0), as printed."""
    a, b = paper.TABLE1.get(first, {}).get(key), paper.TABLE1.get(second, {}).get(key)
    if a is None or b is None:
        return "—"
    return (f"{100 * (b.value - a.value):+.1f} pp ({100 * b.value:.1f} % vs "
            f"{100 * a.value:.1f} %, Table 1)")


def _minutes(value) -> float | None:
    return None if value is None else float(value)


def _groups(study: Study, grid: str) -> list[tuple[str, list[CellRecord]]]:
    return seed_groups(study.grid(grid), cell_label, cell_order)


def _setting(group) -> tuple:
    p = group[1][0].params
    return p.get("anchor_minutes"), float(p.get("kl_coef") or 0.0), p.get("train_scenarios")


def pinch_verdicts(study: Study, reference_minutes: float | None) -> list[Verdict]:
    groups = _groups(study, "human-data-scaling")
    base = [g for g in groups if _setting(g)[:2] == (None, 0.0)]
    anchored = [g for g in groups if _setting(g)[0] is not None and _setting(g)[1] > 0]
    if not base or not anchored:
        return []
    ref = [g for g in anchored if _setting(g)[0] == reference_minutes] or anchored[:1]
    (b_label, b_cells), (r_label, r_cells) = base[0], ref[0]
    where = f"{r_label} − {b_label}"
    out = []
    for metric, paper_key in ((AT_FAULT, "hr_at_fault"), (COLLISION, "hr_collision")):
        est = _difference(study, b_cells, r_cells, metric)
        theirs = _paper_gap(paper_key, None, _minutes(_setting(ref[0])[0]))
        out.append(Verdict(f"A pinch of human data lowers {metric.header}", where,
                           points(est), theirs, judge(est, -1)))
    est = _realism_difference(study, b_cells, r_cells)
    a, b = paper.REALISM[None]["metametric"], paper.REALISM[30.0]["metametric"]
    out.append(Verdict("A pinch of human data raises realism (meta-metric)", where,
                       points(est, "meta-metric"),
                       f"{b.value - a.value:+.3f} ({b.value:.3f} vs {a.value:.3f}, 30 min)",
                       judge(est, +1)))
    return out


def more_data_verdicts(study: Study) -> list[Verdict]:
    anchored = [g for g in _groups(study, "human-data-scaling")
                if _setting(g)[0] is not None and _setting(g)[1] > 0]
    anchored.sort(key=lambda g: float(_setting(g)[0]))
    out = []
    for (a_label, a_cells), (b_label, b_cells) in zip(anchored, anchored[1:], strict=False):
        est = _difference(study, a_cells, b_cells, AT_FAULT)
        theirs = _paper_gap("hr_at_fault", _minutes(_setting((a_label, a_cells))[0]),
                            _minutes(_setting((b_label, b_cells))[0]))
        out.append(Verdict("More human data lowers HR at-fault", f"{b_label} − {a_label}",
                           points(est), theirs, judge(est, -1)))
    return out


def map_verdicts(study: Study) -> list[Verdict]:
    groups = _groups(study, "map-scaling")
    settings: dict[tuple, list] = {}
    for g in groups:
        settings.setdefault(_setting(g)[:2], []).append(g)
    out = []
    for members in settings.values():
        members.sort(key=lambda g: float(_setting(g)[2] or 0))
        if len(members) < 2:
            continue
        (a_label, a_cells), (b_label, b_cells) = members[0], members[-1]
        for metric, theirs in ((AT_FAULT, "at-fault 14 % at 10 scenes → 0.5-1 % at 50k"),
                               (COLLISION, "collision 25.2 % → 2 %")):
            est = _difference(study, a_cells, b_cells, metric)
            out.append(Verdict(f"More training maps lower held-out {metric.header}",
                               f"{b_label} − {a_label}", points(est), theirs, judge(est, -1)))
    return out


def unregularised_verdicts(study: Study) -> list[Verdict]:
    """Lambda 0's self-play score, and its human-replay minus self-play at-fault gap."""
    base = [g for g in _groups(study, "human-data-scaling") if _setting(g)[:2] == (None, 0.0)]
    if not base:
        return []
    label, cells = base[0]
    runs, _ = run_frames(study, cells, (SP, HR))
    score = bounded(across_runs([clustered_mean(sp, "score", study.weighting)
                                 for sp, _ in runs.values()]), 0.0, 1.0)
    gap = bounded(across_runs([paired_gap(sp, hr, "at_fault_collision", study.weighting)
                               for sp, hr in runs.values()]), -1.0, 1.0)
    row = paper.TABLE1[None]
    shown = (f"no self-play score printed; SP collision {100 * row['sp_collision'].value:.1f} "
             f"%, SP route progress {100 * row['sp_progress'].value:.1f} % (Table 1)")
    score_text = points(score, "%")
    gap_paper = paper.MAP_SCALING[(50000, None)]["gap"]
    return [Verdict("λ=0 reaches a high self-play score", label, score_text,
                    shown, "reported, no threshold"),
            Verdict("λ=0 is not human-like: HR at-fault exceeds its SP at-fault", label,
                    points(gap), f"+{gap_paper.text} pp at 50k scenes", judge(gap, +1))]


def reference_minutes(study: Study) -> float | None:
    """The anchor budget the study fixes: the one its map-scaling cells use, else the paper's
    30 minutes where the human-data grid has it, else its smallest."""
    fixed = {float(c.params["anchor_minutes"]) for c in study.grid("map-scaling")
             if c.params.get("anchor_minutes") is not None}
    if len(fixed) == 1:
        return fixed.pop()
    budgets = sorted({float(c.params["anchor_minutes"]) for c in study.grid("human-data-scaling")
                      if c.params.get("anchor_minutes") is not None})
    if 30.0 in budgets:
        return 30.0
    return budgets[0] if budgets else None


def claim_verdicts(study: Study) -> list[Verdict]:
    """Every claim's verdict lines the study's grids can speak to (module docstring)."""
    return [*pinch_verdicts(study, reference_minutes(study)), *more_data_verdicts(study),
            *map_verdicts(study), *unregularised_verdicts(study)]


def findings_lines(verdicts: Sequence[Verdict]) -> list[str]:
    return [v.line() for v in verdicts]
