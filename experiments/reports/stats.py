"""Means and standard errors clustered by scenario, from per-episode evaluation records.

Agents and rollouts of one scenario are not independent samples, so the scenario is the
cluster of every standard error. A per-agent metric's estimate is, under the default `agents`
weighting (the paper's estimand), the mean pooled over agent episodes with the cluster-robust
(linearised ratio) standard error; under `scenes`, the mean of the scenario means (each scenario
weighted once) with the standard deviation of those means over sqrt(#scenarios)
(`experiments.evaluation.eval_stats` states both). Event-level quantities (mean delta-v of at-fault
collisions, shares above a threshold) always pool the events of all scenarios, with the same
cluster-robust standard error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from experiments.evaluation.eval_stats import (
    DEFAULT_WEIGHTING,
    Weighting,
    check_weighting,
    pooled_ratio_se,
)

MPH_MPS = 0.44704


@dataclass(frozen=True)
class Estimate:
    """A mean with its standard error (None below two scenarios) and, once summarised by
    `experiments.reports.runs`, its 95 % interval.

    n counts the samples behind the mean (agent episodes or events), n_scenarios the clusters
    (for events: the scenarios that have any). `runs` is how many training runs the mean is
    over; `interval` says what `ci95` measures ("runs": a t-interval across the runs' means,
    "scenes": one run's clustered interval). `degenerate` names why an interval is not given
    (e.g. `1 scene`) where its data cannot support one; `iqm` is the interquartile mean of the
    runs' values (rows with at least 5 runs). `run_values` and `run_counts` keep each run's
    mean and sample count behind an across-runs estimate, so that `runs.bounded` can give a
    bounded quantity's interval on the logit scale; `scale` says on which scale the interval
    was computed ("logit" once bounded).
    """

    mean: float
    se: float | None
    n: int
    n_scenarios: int
    ci95: tuple[float, float] | None = None
    runs: int = 1
    interval: str | None = None
    degenerate: str | None = None
    iqm: float | None = None
    run_values: tuple[float, ...] = ()
    run_counts: tuple[int, ...] = ()
    scale: str = "linear"


def scenario_means(frame: pd.DataFrame, column: str) -> pd.Series:
    """Mean of `column` per scenario over its valid (non-NaN) rows, indexed by scenario id."""
    valid = frame[["scenario_id", column]].dropna()
    return valid.groupby("scenario_id", sort=True)[column].mean()


def _sums_counts(frame: pd.DataFrame, column: str) -> tuple[pd.Series, pd.Series]:
    """Per scenario (sorted ids): the sum and the number of valid rows of `column`."""
    grouped = frame[["scenario_id", column]].dropna().groupby("scenario_id", sort=True)[column]
    return grouped.sum(), grouped.size()


def with_derived(frame: pd.DataFrame, column: str) -> pd.DataFrame:
    """`frame` with `column` present: `safe_task_completion` (goal reached minus at-fault
    collision, per agent episode) is derived where records predate it."""
    if column in frame or column != "safe_task_completion":
        return frame
    return frame.assign(safe_task_completion=frame["goal_reached"]
                        - frame["at_fault_collision"])


def clustered_mean(frame: pd.DataFrame, column: str,
                   weighting: Weighting = DEFAULT_WEIGHTING) -> Estimate | None:
    """The estimate of `column` under `weighting` (module docstring) and its clustered standard
    error; None when nothing is valid."""
    check_weighting(weighting)
    frame = with_derived(frame, column)
    sums, counts = _sums_counts(frame, column)
    if sums.empty:
        return None
    n = int(counts.sum())
    if weighting == "agents":
        ratio, se = pooled_ratio_se(sums.to_numpy(np.float64), counts.to_numpy(np.float64))
        return Estimate(ratio, se, n, int(sums.size))
    return _over_scenarios((sums / counts).to_numpy(np.float64), n)


def paired_gap(first: pd.DataFrame, second: pd.DataFrame, column: str,
               weighting: Weighting = DEFAULT_WEIGHTING) -> Estimate | None:
    """Over the scenarios both frames hold, second's estimate minus first's. `scenes`: the
    mean of the per-scenario differences of scenario means. `agents`: the difference of the
    two pooled means, with the cluster-robust (linearised) standard error of the difference,
    se^2 = S/(S-1) sum_s (e2_s - e1_s)^2, e_s = (Y_s - r N_s) / N."""
    check_weighting(weighting)
    first, second = with_derived(first, column), with_derived(second, column)
    (y1, n1), (y2, n2) = _sums_counts(first, column), _sums_counts(second, column)
    shared = y1.index.intersection(y2.index)
    if shared.empty:
        return None
    if weighting == "scenes":
        diff = (y2.loc[shared] / n2.loc[shared] - y1.loc[shared] / n1.loc[shared])
        return _over_scenarios(diff.to_numpy(np.float64), int(shared.size))
    influence, gap = np.zeros(shared.size), 0.0
    for sign, y, n in ((-1.0, y1, n1), (1.0, y2, n2)):
        ys, ns = y.loc[shared].to_numpy(np.float64), n.loc[shared].to_numpy(np.float64)
        ratio = ys.sum() / ns.sum()
        gap += sign * ratio
        influence += sign * (ys - ratio * ns) / ns.sum()
    s = shared.size
    se = float(math.sqrt(s / (s - 1) * np.sum(influence**2))) if s > 1 else None
    return Estimate(float(gap), se, int(shared.size), int(s))


def _over_scenarios(values: np.ndarray, n: int) -> Estimate:
    s = values.size
    se = float(values.std(ddof=1) / math.sqrt(s)) if s > 1 else None
    return Estimate(float(values.mean()), se, n, int(s))


def events(frame: pd.DataFrame) -> pd.DataFrame:
    """One row per at-fault collision event: scenario_id, delta_v_mps."""
    lists = frame[["scenario_id", "at_fault_delta_v_mps"]]
    exploded = lists.explode("at_fault_delta_v_mps").dropna()
    return pd.DataFrame({"scenario_id": exploded["scenario_id"].to_numpy(),
                         "delta_v_mps": exploded["at_fault_delta_v_mps"].astype(np.float64)
                         .to_numpy()})


def pooled_ratio(event_frame: pd.DataFrame, column: str, scenarios: pd.Index) -> Estimate | None:
    """Pooled mean of `column` over events with the cluster-robust standard error.

    r = sum_s Y_s / sum_s N_s over the scenarios `scenarios` (those without events add 0 to
    both); se^2 = S/(S-1) sum_s (Y_s - r N_s)^2 / (sum_s N_s)^2.
    """
    if event_frame.empty:
        return None
    grouped = event_frame.groupby("scenario_id")[column]
    totals = grouped.sum().reindex(scenarios, fill_value=0.0).to_numpy(np.float64)
    counts = grouped.size().reindex(scenarios, fill_value=0).to_numpy(np.float64)
    ratio, se = pooled_ratio_se(totals, counts)
    with_events = int(np.count_nonzero(counts))
    return Estimate(ratio, se, int(counts.sum()), with_events)


def severity(frame: pd.DataFrame) -> dict[str, Estimate | None]:
    """The paper's severity summary over at-fault events: events, mean, max, shares > 1/5/15 mph.

    `events` and `max_mps` are plain numbers (se None); the mean and shares are pooled ratios.
    """
    scenarios = pd.Index(frame["scenario_id"].unique()).sort_values()
    ev = events(frame)
    out: dict[str, Estimate | None] = {
        "events": Estimate(float(len(ev)), None, len(ev), int(scenarios.size)),
        "mean_mps": pooled_ratio(ev, "delta_v_mps", scenarios),
        "max_mps": (Estimate(float(ev["delta_v_mps"].max()), None, len(ev),
                             int(scenarios.size)) if len(ev) else None),
    }
    for mph in (1, 5, 15):
        flagged = ev.assign(above=(ev["delta_v_mps"] > mph * MPH_MPS).astype(np.float64))
        out[f"share_above_{mph}mph"] = pooled_ratio(flagged, "above", scenarios)
    return out


def survival(delta_v_mps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sorted delta-v, share of events strictly above each), the survival curve's points."""
    x = np.sort(np.asarray(delta_v_mps, np.float64))
    above = 1.0 - np.searchsorted(x, x, side="right") / max(1, x.size)
    return x, above


def over_values(values: list[float]) -> Estimate | None:
    """Mean and standard error over independent values (e.g. anchors of several seeds)."""
    v = np.asarray([x for x in values if x is not None and not math.isnan(x)], np.float64)
    if v.size == 0:
        return None
    return _over_scenarios(v, int(v.size))
