"""Summary statistics of per-episode records with scenarios as clusters (numpy only).

Agents and rollouts of one scenario share its road layout and traffic, so they are not
independent samples: every standard error treats the scenario as the cluster. Two estimands:

  agents (default, the paper's: metrics "computed per active agent per episode and averaged
        across agents and scenarios")
        mean  the pooled mean over agent episodes, r = sum_s Y_s / sum_s N_s (Y_s the sum and
              N_s the number of scenario s's valid samples): a 60-agent scene weighs 20 times
              a 3-agent one
        se    the cluster-robust (linearised ratio) standard error
              se^2 = S / (S - 1) sum_s (Y_s - r N_s)^2 / (sum_s N_s)^2,
              the estimator the severity summary uses for event quantities
  scenes
        mean  the mean over scenarios of each scenario's mean (every scenario weighs the same)
        se    the sample standard deviation of those scenario means over sqrt(#scenarios)

  ci95  a stratified bootstrap percentile interval (rliable's method, Agarwal et al. 2021,
        "Deep RL at the edge of the statistical precipice"): each scenario is a stratum; a
        replicate resamples every scenario's own samples with replacement, keeping the scenario
        set fixed, and recomputes the estimate (pooled or mean of scenario means); the interval
        is the 2.5 and 97.5 percentiles of `BOOTSTRAP_REPLICATES` replicates. It measures the
        rollout-to-rollout noise *given these scenarios*; `se` also covers their choice.

NaN samples (metric not defined for that agent) are left out; a scenario without any valid
sample does not count.
"""

from __future__ import annotations

import math
from typing import get_args

import numpy as np

from experiments.pipeline.vocabulary import Weighting
from sim.errors import SpicedError

WEIGHTINGS: tuple[str, ...] = get_args(Weighting)
DEFAULT_WEIGHTING: Weighting = "agents"
WEIGHTING_TEXT = {
    "agents": "pooled over agent episodes (agent-weighted, the paper's estimand); s.e. "
              "clustered by scenario (linearised ratio)",
    "scenes": "mean of scene means (scene-weighted: every scene counts once); s.e. = s.d. of "
              "scene means / sqrt(scenes)",
}
BOOTSTRAP_REPLICATES = 2000
BOOTSTRAP_SEED = 0


def check_weighting(weighting: str) -> Weighting:
    """The weighting, or a SpicedError naming the choices."""
    if weighting not in WEIGHTINGS:
        raise SpicedError(f"weighting must be one of {', '.join(WEIGHTINGS)}, got {weighting!r}")
    return weighting  # type: ignore[return-value]


def _groups(values: np.ndarray, clusters: np.ndarray) -> list[np.ndarray]:
    values = np.asarray(values, np.float64)
    keep = ~np.isnan(values)
    values, clusters = values[keep], np.asarray(clusters)[keep]
    order = np.argsort(clusters, kind="stable")
    values, clusters = values[order], clusters[order]
    _, starts = np.unique(clusters, return_index=True)
    return np.split(values, starts[1:]) if values.size else []


def pooled_ratio_se(totals: np.ndarray, counts: np.ndarray) -> tuple[float, float | None]:
    """(r, se) of the pooled ratio r = sum totals / sum counts over S clusters, with the
    cluster-robust standard error sqrt(S/(S-1) sum (Y_s - r N_s)^2) / sum N_s (None below two
    clusters)."""
    totals, counts = np.asarray(totals, np.float64), np.asarray(counts, np.float64)
    n = counts.sum()
    ratio = float(totals.sum() / n)
    s = totals.size
    if s < 2:
        return ratio, None
    residual = totals - ratio * counts
    return ratio, float(math.sqrt(s / (s - 1) * np.sum(residual**2)) / n)


def clustered_mean_se(values: np.ndarray, clusters: np.ndarray,
                      weighting: Weighting = DEFAULT_WEIGHTING) -> dict:
    """{'mean', 'se', 'n', 'n_scenarios'} with scenarios as clusters under `weighting` (see the
    module docstring); mean None without samples, se None below two scenarios."""
    check_weighting(weighting)
    groups = _groups(values, clusters)
    n = int(sum(g.size for g in groups))
    if not groups:
        return {"mean": None, "se": None, "n": 0, "n_scenarios": 0}
    if weighting == "agents":
        mean, se = pooled_ratio_se(np.array([g.sum() for g in groups]),
                                   np.array([g.size for g in groups]))
        return {"mean": mean, "se": se, "n": n, "n_scenarios": len(groups)}
    means = np.array([g.mean() for g in groups])
    se = float(means.std(ddof=1) / math.sqrt(means.size)) if means.size > 1 else None
    return {"mean": float(means.mean()), "se": se, "n": n, "n_scenarios": int(means.size)}


def _resampled_means(g: np.ndarray, replicates: int, rng: np.random.Generator) -> np.ndarray:
    if g.size == 1 or np.all(g == g[0]):
        return np.full(replicates, g[0])
    if np.all((g == 0) | (g == 1)):
        # A resample of a 0/1 sample is a binomial count: the same distribution, no index draws.
        return rng.binomial(g.size, g.mean(), replicates) / g.size
    return g[rng.integers(0, g.size, (replicates, g.size))].mean(axis=1)


def stratified_bootstrap_ci(values: np.ndarray, clusters: np.ndarray,
                            replicates: int = BOOTSTRAP_REPLICATES, seed: int = BOOTSTRAP_SEED,
                            level: float = 0.95,
                            weighting: Weighting = DEFAULT_WEIGHTING) -> list[float] | None:
    """[lo, hi] percentile interval of the estimate under the stratified bootstrap (module
    docstring); None without samples. Deterministic for a given seed. A replicate keeps each
    scenario's sample size, so the pooled mean is the scenario means weighted by their sizes."""
    check_weighting(weighting)
    groups = _groups(values, clusters)
    if not groups:
        return None
    sizes = np.array([g.size for g in groups], np.float64)
    weights = sizes / sizes.sum() if weighting == "agents" else np.full(len(groups),
                                                                        1.0 / len(groups))
    rng = np.random.default_rng(seed)
    total = np.zeros(replicates)
    for g, w in zip(groups, weights, strict=True):
        total += w * _resampled_means(g, replicates, rng)
    tail = 50.0 * (1.0 - level)
    lo, hi = np.percentile(total, [tail, 100.0 - tail])
    return [float(lo), float(hi)]


def bootstrap_degenerate(values: np.ndarray, clusters: np.ndarray) -> str | None:
    """Why the stratified bootstrap cannot measure any noise here, or None. It resamples within
    each scenario, so with one valid sample per scenario (the SDC's one rollout per scene in
    human-replay, say) or with every scenario's samples equal, every replicate is the estimate
    itself and the interval is a point, however large the s.e. across scenarios."""
    groups = _groups(values, clusters)
    if not groups:
        return None
    if all(g.size == 1 for g in groups):
        return "one sample per scenario"
    if all(np.all(g == g[0]) for g in groups):
        return "every scenario's samples are equal"
    return None


def summarise(values: np.ndarray, clusters: np.ndarray,
              weighting: Weighting = DEFAULT_WEIGHTING) -> dict:
    """{'mean', 'se', 'n', 'n_scenarios', 'ci95', 'ci95_degenerate'} of one metric (as
    summary.json holds it): where the bootstrap is degenerate (`bootstrap_degenerate`), ci95 is
    None and ci95_degenerate says why, instead of a zero-width interval."""
    out = clustered_mean_se(values, clusters, weighting)
    reason = bootstrap_degenerate(values, clusters)
    out["ci95"] = None if reason else stratified_bootstrap_ci(values, clusters,
                                                              weighting=weighting)
    out["ci95_degenerate"] = reason
    return out
