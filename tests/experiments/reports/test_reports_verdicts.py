"""The paper's claims as verdict lines: the rule (an interval across seeds excluding 0 on the
claimed side), worked on a hand-made sweep, and the report's Findings section."""

from __future__ import annotations

import pytest

from experiments.reports.render import markdown
from experiments.reports.report import build_report
from experiments.reports.stats import Estimate
from experiments.reports.verdicts import claim_verdicts, judge, points
from tests.experiments.reports.test_reports_runs import _sweep


def _runs(mean: float, low: float, high: float, runs: int = 3) -> Estimate:
    return Estimate(mean, 0.1, 100, 10, (low, high), runs, "runs")


@pytest.mark.parametrize(("est", "sign", "verdict"), [
    (_runs(-0.05, -0.09, -0.01), -1, "established"),
    (_runs(-0.05, -0.09, 0.01), -1, "not established"),
    (_runs(0.05, 0.01, 0.09), -1, "contradicted"),
    (_runs(0.05, 0.01, 0.09), +1, "established"),
    (Estimate(-0.05, 0.01, 100, 10, (-0.07, -0.03), 1, "scenes"), -1, "not established"),
    (Estimate(-0.05, None, 100, 10, None, 3, "runs", "all equal"), -1, "not established"),
    (None, -1, "not measured yet"),
])
def test_the_verdict_rule(est, sign, verdict):
    """One run's interval over scenes leaves out the variance between runs, so it never
    establishes a claim; neither do runs without spread."""
    assert judge(est, sign) == verdict


def test_points_print_differences_signed_and_rates_plain():
    assert points(_runs(-0.052, -0.09, -0.011)) == "-5.2 pp [-9.0, -1.1] over 3 seeds"
    assert points(_runs(0.595, 0.262, 0.863), "%") == "59.5 % [26.2, 86.3] over 3 seeds"


def test_a_pinch_of_human_data_is_established_on_a_hand_made_sweep(tmp_path):
    """HR collision flags per scene, lambda 0 against the 30-minute anchor, seeds 0-2:
    differences -0.75, -0.75, -0.5 (mean -0.667). On the logit scale of [-1, 1] with 4 paired
    scenes: u = (d + 1) / 2 = 0.125, 0.125, 0.25, shrunk (4u + 1/2) / 5 = 0.2, 0.2, 0.3,
    logits -1.3863, -1.3863, -0.8473 (mean -1.2066, s 0.3112, se 0.1797, half 4.3027 * 0.1797
    = 0.7730),
    back: 2 expit(-1.2066 -+ 0.7730) - 1 = [-0.7573, -0.2135], below 0: established."""
    base = {0: [1, 1, 1, 0], 1: [1, 1, 1, 1], 2: [1, 1, 0, 0]}
    anchored = {0: [0, 0, 0, 0], 1: [0, 0, 0, 1], 2: [0, 0, 0, 0]}
    runs = {(None, s): f for s, f in base.items()} | {(30, s): f for s, f in anchored.items()}
    study = _sweep(tmp_path / "sweep", runs)
    verdicts = {v.claim: v for v in claim_verdicts(study)}
    at_fault = verdicts["A pinch of human data lowers HR at-fault"]
    assert at_fault.verdict == "established"
    assert at_fault.ours == "-66.7 pp [-75.7, -21.3] over 3 seeds"
    assert at_fault.paper.startswith("-1.4 pp")
    assert verdicts["A pinch of human data raises realism (meta-metric)"].verdict == (
        "not measured yet")
    gap = verdicts["λ=0 is not human-like: HR at-fault exceeds its SP at-fault"]
    assert gap.verdict == "not established"  # self-play got the same flags: gap 0 every seed
    text = markdown(build_report(study))
    assert "## Findings" in text and at_fault.line() in text
