"""Statistics across training runs: a row's value, its 95 % interval, IQM and paired comparisons.

Each run (one seed of a cell) is summarised first, by the per-run estimate of
`experiments.reports.stats` (agent-weighted by default, clustered by scenario). Then:

  row value   the mean of its runs' estimates (each run weighs once)
  interval    k >= 2 runs: the t-interval over the runs' values, mean ± t(0.975, k-1) s/sqrt(k),
              s the sample standard deviation of the k run values. One run: that run's own
              interval over scenes, estimate ± t(0.975, S-1) se (S scenarios), marked `1 run`:
              it leaves out the variance between training runs.
  IQM         rows with at least 5 runs: the interquartile mean of the run values (rliable's
              trimmed mean: int(n / 4) values cut from each end, as `scipy.stats.trim_mean`).

Why a t-interval over runs and not a stratified bootstrap over runs and scenes: the paper's
grids run 2-5 seeds per cell, and a bootstrap over 3 runs has only 10 distinct resamples, so its
percentile interval is too narrow (it cannot be wider than the range of the runs); the t-interval
is exact for normal run means and widens honestly as runs get few (t = 12.7 for 2 runs, 4.3 for
3). Like rliable's bootstrap over runs, it is conditional on the test scenes: every row is
evaluated on the same test split, so the choice of those scenes shifts all rows alike and
cancels in the paired comparisons.

Paired comparisons (`paired_over_runs`): for each seed both rows hold, the difference of the two
runs' estimates over the test scenes both evaluated (`stats.paired_gap`: the same scenes and,
with the sweeps' shared evaluation seed, the same rollout seeds); the comparison is the mean of
those per-seed differences with the t-interval over seeds (one pair: the pair's clustered
interval, marked `1 run`). The probability of improvement is rliable's P(X > Y) over all pairs of
runs, X the runs of one row and Y of the other: the share of pairs (x, y) with x better than y,
ties counting one half (the Mann-Whitney U statistic over k_x k_y).

Degenerate intervals are never printed as a zero width; `degenerate` names the reason: fewer than
3 scenes behind a one-run interval (`1 scene`, `2 scenes`; for event quantities the scenes that
have events) or every value equal (`all equal`: no spread to measure).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from experiments.reports.stats import Estimate

LEVEL = 0.95
MIN_SCENES = 3  # below this a clustered interval over scenes is not given
IQM_MIN_RUNS = 5


def t_quantile(df: int, level: float = LEVEL) -> float:
    """The two-sided `level` quantile of Student's t with `df` degrees of freedom."""
    # scipy is installed with mlflow (one of its dependencies); scipy.special imports in a
    # fraction of scipy.stats' time.
    from scipy.special import stdtrit

    return float(stdtrit(df, 0.5 + level / 2))


def interquartile_mean(values: Sequence[float]) -> float:
    """The mean of the values left after cutting int(n / 4) from each end (rliable's IQM)."""
    ordered = np.sort(np.asarray(values, np.float64))
    cut = int(0.25 * ordered.size)
    return float(ordered[cut:ordered.size - cut].mean())


def scenes_text(n: int) -> str:
    return f"{n} scene" + ("" if n == 1 else "s")


def within_run(est: Estimate) -> Estimate:
    """One run's estimate with its interval over scenes, or the reason there is none. An
    estimate without a standard error over several scenes (a count or a maximum) is a plain
    number and gets neither."""
    if est.se is None and est.n_scenarios >= 2:
        return replace(est, runs=1)  # a count or maximum: no standard error by design
    if est.n_scenarios < MIN_SCENES or est.se is None:
        return replace(est, runs=1, interval="scenes", degenerate=scenes_text(est.n_scenarios))
    if est.se == 0.0:
        return replace(est, runs=1, interval="scenes", degenerate="all equal")
    half = t_quantile(est.n_scenarios - 1) * est.se
    return replace(est, runs=1, interval="scenes", ci95=(est.mean - half, est.mean + half))


def across_runs(estimates: Sequence[Estimate | None]) -> Estimate | None:
    """The row value over its runs' estimates (module docstring); None without any."""
    runs = [e for e in estimates if e is not None]
    if not runs:
        return None
    if len(runs) == 1:
        return within_run(runs[0])
    values = np.array([e.mean for e in runs], np.float64)
    est = _over_runs(values, n=sum(e.n for e in runs),
                     n_scenarios=max(e.n_scenarios for e in runs))
    return replace(est, run_counts=tuple(e.n for e in runs))


def _over_runs(values: np.ndarray, n: int, n_scenarios: int) -> Estimate:
    k = int(values.size)
    mean = float(values.mean())
    sd = float(values.std(ddof=1))
    iqm = interquartile_mean(values) if k >= IQM_MIN_RUNS else None
    kept = tuple(float(v) for v in values)
    if sd == 0.0:
        return Estimate(mean, None, n, n_scenarios, None, k, "runs", "all equal", iqm, kept)
    se = sd / math.sqrt(k)
    half = t_quantile(k - 1) * se
    return Estimate(mean, se, n, n_scenarios, (mean - half, mean + half), k, "runs", None, iqm,
                    kept)


def _logit(u: np.ndarray) -> np.ndarray:
    return np.log(u) - np.log1p(-u)


def _expit(z: float) -> float:
    return float(1.0 / (1.0 + math.exp(-z))) if z > -700 else 0.0


def _shrunk(share: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """The empirical-logit share (share n + 1/2) / (n + 1) of each value: strictly inside
    (0, 1), so that runs at exactly 0 % or 100 % keep a finite logit (Haldane-Anscombe)."""
    return (share * counts + 0.5) / (counts + 1.0)


def bounded(est: Estimate | None, low: float, high: float) -> Estimate | None:
    """A quantity bounded to [low, high] (rates in [0, 1], differences of rates in [-1, 1])
    with its 95 % interval computed on the logit scale of (x - low) / (high - low) and mapped
    back, so that it never leaves the bounds (a t-interval's symmetric bars reach -10 % for a
    15 % rate over 3 runs):

      across runs   each run's value x_i (n_i samples) as the empirical logit
                    z_i = logit((u_i n_i + 1/2) / (n_i + 1)), u_i = (x_i - low) / (high - low);
                    the t-interval over the z_i, mapped back;
      one run       the delta method on that scale: z = logit(u~), se_z = se / ((high - low)
                    u~ (1 - u~)), z +- t(0.975, S - 1) se_z, mapped back.

    The row's value stays the plain mean of the runs (the paper's estimand); where the logit
    interval (centred on the runs' logit mean) would leave it outside, the interval is
    widened to include it. Degenerate estimates and plain numbers come back unchanged."""
    if est is None or est.ci95 is None or not (math.isfinite(low) and math.isfinite(high)):
        return est
    width = high - low
    if est.interval == "runs" and len(est.run_values) >= 2:
        counts = np.asarray(est.run_counts or [0] * len(est.run_values), np.float64)
        u = np.clip((np.asarray(est.run_values, np.float64) - low) / width, 0.0, 1.0)
        z = _logit(_shrunk(u, counts))
        centre = float(z.mean())
        half = t_quantile(z.size - 1) * float(z.std(ddof=1)) / math.sqrt(z.size)
    elif est.interval == "scenes" and est.se is not None:
        u = float(_shrunk(np.clip((est.mean - low) / width, 0.0, 1.0), np.float64(est.n)))
        centre = float(_logit(np.float64(u)))
        half = t_quantile(est.n_scenarios - 1) * est.se / (width * u * (1.0 - u))
    else:
        return est
    lo, hi = (low + width * _expit(centre - half), low + width * _expit(centre + half))
    return replace(est, ci95=(min(lo, est.mean), max(hi, est.mean)), scale="logit")


def across_values(values: Sequence[float | None]) -> Estimate | None:
    """The mean over independent per-run numbers (e.g. anchors of several seeds) with the
    t-interval across them; one number is shown plain."""
    kept = np.asarray([v for v in values if v is not None and not math.isnan(v)], np.float64)
    if kept.size == 0:
        return None
    if kept.size == 1:
        return Estimate(float(kept[0]), None, 1, 0)
    return _over_runs(kept, n=int(kept.size), n_scenarios=0)


def paired_over_runs(differences: Sequence[Estimate | None]) -> Estimate | None:
    """A comparison from its per-seed paired differences (module docstring)."""
    return across_runs(differences)


def probability_of_improvement(first: Sequence[float], second: Sequence[float],
                               higher_is_better: bool) -> float | None:
    """P(a run of `second` beats a run of `first`) over all pairs, ties one half; None when
    either side has no run."""
    x = np.asarray([v for v in second if v is not None and not math.isnan(v)], np.float64)
    y = np.asarray([v for v in first if v is not None and not math.isnan(v)], np.float64)
    if x.size == 0 or y.size == 0:
        return None
    diff = (x[:, None] - y[None, :]) * (1.0 if higher_is_better else -1.0)
    return float(np.mean((diff > 0) + 0.5 * (diff == 0)))


def interval_width(est: Estimate) -> float | None:
    return None if est.ci95 is None else est.ci95[1] - est.ci95[0]
