"""The convention-switch grid's table and figure: which side each seed's policy drives on.

Rows: one per (lambda, seed), whose right-side share is that run's mean over its episodes on
held-out either-way scenes with a 95 % interval over those episodes (experiments.evaluation.
driving_sides), beside the run's human-replay at-fault rate on the store's right-hand test
scenes (clustered by scene); then one row per lambda across its seeds: the mean share with its
t-interval across seeds, the seeds' standard deviation (the spread a random convention shows:
near 50 points when seeds settle on either side at random, near 0 when all pick one) and how
many seeds drive mostly on the right (share > 50 %).
"""

from __future__ import annotations

import numpy as np

from experiments.reports.records import CellRecord, Study
from experiments.reports.runs import across_runs
from experiments.reports.stats import Estimate, clustered_mean
from experiments.reports.tables import Column, Row, Table, Value, stage_missing

GRID = "convention-switch"
SIDE_ROLE = "eval/either-way"
HUMAN_REPLAY_ROLE = "eval/human-replay"
KEY = "convention-switch"
COLUMNS = (Column("right_share", "right-side share (%)", "percent"),
           Column("seed_sd", "across-seed sd (pp)", "percent"),
           Column("right_seeds", "seeds mostly right", "count"),
           Column("hr_at_fault", "HR at-fault (%)", "percent"))
NOTES = (
    "Right-side share: of the distance the policy's agents drove off the centre line while "
    "passing oncoming traffic on held-out either-way scenes (an unmarked road where nothing "
    "forces a side), the part driven right of it (sim.core.driving_side); the anchor's human "
    "demonstrations drive on the right.",
    "Seed rows: the run's mean share over its episodes with a 95 % interval over those "
    "episodes (mean ± 1.96 s.e., cut to 0-100 %), and its human-replay at-fault rate on the "
    "store's right-hand test scenes with its interval clustered by scene.",
    "Across-seed rows: the mean of the seeds' values with a t-interval across seeds; the "
    "seeds' standard deviation of the share (near 50 points if each seed settles on a side "
    "at random, near 0 if all settle on one); the seeds whose share is above 50 %.",
    "‡ a row of one run (the seed rows). n/a: no interval, with the reason (e.g. every scene "
    "gave the same value).",
)


def _lambda(cell: CellRecord) -> float:
    return float(cell.params.get("kl_coef") or 0.0)


def _lambda_label(kl: float) -> str:
    return f"λ={kl:g}" + (" (no anchor)" if kl == 0 else " (reference anchor)")


def seed_share(study: Study, cell: CellRecord) -> Estimate | None:
    """A run's right-side share over its episodes, from its either-way evaluation."""
    stage = cell.stage(SIDE_ROLE)
    if stage is None or not stage.done:
        return None
    side = study.reader.metrics(stage).get("driving_side") or {}
    if side.get("share_mean") is None:
        return None
    ci = None
    if side.get("share_lo") is not None:
        ci = (float(side["share_lo"]), float(side["share_hi"]))
    return Estimate(float(side["share_mean"]), side.get("share_se"), int(side["episodes"]),
                    int(side["episodes"]), ci, 1, "episodes")


def seed_at_fault(study: Study, cell: CellRecord) -> Estimate | None:
    stage = cell.stage(HUMAN_REPLAY_ROLE)
    if stage is None or not stage.done:
        return None
    return clustered_mean(study.reader.episodes(stage), "at_fault_collision", study.weighting)


def _across_seeds(shares: list[float]) -> Estimate | None:
    """The seeds' mean share with a t-interval across them (one seed: its share, plain)."""
    if len(shares) == 1:
        return Estimate(shares[0], None, 1, 1)
    return across_runs([Estimate(s, None, 1, 1) for s in shares])


def _seed_spread(shares: list[float]) -> Estimate | None:
    if len(shares) < 2:
        return None
    sd = float(np.std(shares, ddof=1))
    return Estimate(sd, None, len(shares), len(shares), None, len(shares), "runs")


def _right_seeds(shares: list[float]) -> Estimate | None:
    if not shares:
        return None
    count = float(sum(s > 0.5 for s in shares))
    return Estimate(count, None, len(shares), len(shares), None, len(shares), "runs")


def convention_table(study: Study) -> Table:
    """Per seed, then per lambda across seeds (module docstring)."""
    cells = sorted(study.grid(GRID), key=lambda c: (_lambda(c), c.params.get("seed") or 0))
    rows = []
    for kl in sorted({_lambda(c) for c in cells}):
        group = [c for c in cells if _lambda(c) == kl]
        shares, faults = [], []
        for cell in group:
            share, fault = seed_share(study, cell), seed_at_fault(study, cell)
            missing = tuple(m for r in (SIDE_ROLE, HUMAN_REPLAY_ROLE)
                            if (m := stage_missing(cell, r)))
            rows.append(Row(f"{_lambda_label(kl)} · seed {cell.params.get('seed')}", 1,
                            {"right_share": Value(share),
                             "hr_at_fault": Value(across_runs([fault]))},
                            missing=missing))
            if share is not None:
                shares.append(share.mean)
            faults.append(fault)
        incomplete = len(shares) < len(group)
        values = {"right_share": Value(_across_seeds(shares), incomplete),
                  "seed_sd": Value(_seed_spread(shares), incomplete),
                  "right_seeds": Value(_right_seeds(shares), incomplete),
                  "hr_at_fault": Value(across_runs(faults), None in faults)}
        rows.append(Row(f"{_lambda_label(kl)} · across seeds", len(group), values))
    return Table(KEY, "Convention switch: driving side on either-way roads (self-play) and "
                 "human-replay at-fault rate", COLUMNS, tuple(rows), NOTES, paper_label=None,
                 count_header="seeds")


def convention_figure(study: Study):
    """Each seed's right-side share (with its interval over episodes) by lambda; None without
    any finished either-way evaluation."""
    cells = study.grid(GRID)
    points = [(c, est) for c in cells if (est := seed_share(study, c)) is not None]
    if not points:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lambdas = sorted({_lambda(c) for c in cells})
    fig, ax = plt.subplots(figsize=(5.0, 3.6))
    for i, kl in enumerate(lambdas):
        mine = [(c, e) for c, e in points if _lambda(c) == kl]
        for j, (cell, est) in enumerate(mine):
            x = i + (j - (len(mine) - 1) / 2) * 0.08
            low, high = est.ci95 if est.ci95 else (est.mean, est.mean)
            ax.errorbar([x], [100 * est.mean], yerr=[[100 * (est.mean - low)],
                                                      [100 * (high - est.mean)]],
                        fmt="o", color=f"C{i}", capsize=3)
            ax.annotate(f"s{cell.params.get('seed')}", (x, 100 * est.mean),
                        textcoords="offset points", xytext=(5, 2), fontsize=7)
    ax.axhline(50, color="grey", lw=0.8, ls="--")
    ax.set_xticks(range(len(lambdas)), [_lambda_label(k) for k in lambdas], fontsize=8)
    ax.set_xlim(-0.6, len(lambdas) - 0.4)
    ax.set_ylim(-5, 105)
    ax.set_ylabel("right-side share (%)")
    ax.set_title("Driving side per seed on either-way roads", fontsize=9)
    fig.tight_layout()
    return fig
