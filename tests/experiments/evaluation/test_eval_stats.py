"""Clustered standard errors and the stratified bootstrap against hand-worked numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from experiments.evaluation.eval_stats import clustered_mean_se, stratified_bootstrap_ci, summarise
from sim.errors import SpicedError


def test_agent_weighted_estimate_and_clustered_se_by_hand():
    # Unequal scene sizes: a has 4 valid samples (sum 3), b 2 (sum 0), c 1 (sum 1; its NaN
    # sample is left out). Pooled over agent episodes: r = 4/7 (not the 7/12 of scene means).
    # Residuals Y_s - r N_s: a 3 - 16/7 = 5/7, b 0 - 8/7 = -8/7, c 1 - 4/7 = 3/7; their squares
    # sum to (25 + 64 + 9)/49 = 2; se^2 = S/(S-1) * 2 / N^2 = 3/2 * 2 / 49 = 3/49: se = sqrt(3)/7.
    values = np.array([1, 0, 1, 1, 0, 0, 1, np.nan])
    clusters = np.array(list("aaaabbcc"), object)
    m = clustered_mean_se(values, clusters)
    assert m["mean"] == pytest.approx(4 / 7)
    assert m["se"] == pytest.approx(math.sqrt(3) / 7)
    assert (m["n"], m["n_scenarios"]) == (7, 3)
    assert clustered_mean_se(values, clusters, "agents") == m
    # Treating the 7 samples as independent would give a different (wrong) answer.
    assert m["se"] != pytest.approx(np.nanstd(values, ddof=1) / math.sqrt(7))


def test_pooled_ratio_of_one_cluster_has_no_standard_error():
    m = clustered_mean_se(np.array([1.0, 0.0, 0.0]), np.array(list("aaa"), object))
    assert m["mean"] == pytest.approx(1 / 3) and m["se"] is None and m["n_scenarios"] == 1


def test_unknown_weighting_is_refused():
    with pytest.raises(SpicedError, match="weighting"):
        clustered_mean_se(np.array([1.0]), np.array(["a"], object), "rollouts")


def test_clustered_se_by_hand():
    # Scene-weighted. Scenario means: a 3/4, b 0, c 1 (its NaN sample is left out) -> 7/12;
    # variance ((2/12)^2 + (7/12)^2 + (5/12)^2) / 2 = 13/48; se = sqrt(13/48 / 3) = sqrt(13)/12.
    values = np.array([1, 0, 1, 1, 0, 0, 1, np.nan])
    clusters = np.array(list("aaaabbcc"), object)
    m = clustered_mean_se(values, clusters, "scenes")
    assert m["mean"] == pytest.approx(7 / 12)
    assert m["se"] == pytest.approx(math.sqrt(13) / 12)
    assert (m["n"], m["n_scenarios"]) == (7, 3)
    # Treating the 7 samples as independent would give a different (wrong) answer.
    assert m["se"] != pytest.approx(np.nanstd(values, ddof=1) / math.sqrt(7))


def test_empty_and_single_scenario():
    assert clustered_mean_se(np.array([np.nan]), np.array(["a"], object))["mean"] is None
    one = summarise(np.array([1.0, 3.0]), np.array(["a", "a"], object))
    assert one["mean"] == 2.0 and one["se"] is None and one["n_scenarios"] == 1
    assert summarise(np.zeros(0), np.zeros(0, object))["ci95"] is None


def test_bootstrap_of_constant_scenarios_is_a_point():
    values = np.array([1.0, 1.0, 3.0, 3.0, 3.0])
    clusters = np.array(list("aabbb"), object)
    assert stratified_bootstrap_ci(values, clusters, weighting="scenes") == [2.0, 2.0]
    # Pooled over the five agent episodes: (2 * 1 + 3 * 3) / 5 = 2.2.
    lo, hi = stratified_bootstrap_ci(values, clusters)
    assert lo == pytest.approx(2.2) and hi == pytest.approx(2.2)


def test_a_degenerate_bootstrap_is_marked_not_printed_as_a_point():
    # One rollout of the SDC per scene: scores 0.2 / 0.5 / 0.8 have an s.e. of 0.173 across the
    # three scenes, but nothing to resample within one, so the bootstrap would be [0.5, 0.5].
    one_each = summarise(np.array([0.2, 0.5, 0.8]), np.array(list("abc"), object))
    assert one_each["se"] == pytest.approx(math.sqrt(0.09 / 3))
    assert one_each["ci95"] is None and one_each["ci95_degenerate"] == "one sample per scenario"
    constant = summarise(np.array([1.0, 1.0, 3.0, 3.0]), np.array(list("aabb"), object))
    assert constant["ci95"] is None
    assert constant["ci95_degenerate"] == "every scenario's samples are equal"
    varied = summarise(np.array([1.0, 2.0, 3.0, 3.0]), np.array(list("aabb"), object))
    assert varied["ci95_degenerate"] is None and varied["ci95"][0] < varied["ci95"][1]


@pytest.mark.parametrize("binary", [True, False])
def test_bootstrap_interval_matches_the_normal_approximation(binary):
    # Scenario a: 100 samples, half 0 and half 1 (or 0 and 2): its mean's resampling s.d. is
    # 0.05 (or 0.1); scenario b is constant 1 (or 3). The mean of the two scenario means has
    # s.d. 0.025 (0.05), so the 95 % interval is about mean +- 1.96 of that.
    high, b = (1.0, 1.0) if binary else (2.0, 3.0)
    values = np.concatenate([np.tile([0.0, high], 50), np.full(10, b)])
    clusters = np.array(["a"] * 100 + ["b"] * 10, object)
    mean = (high / 2 + b) / 2
    sd = (0.025 if binary else 0.05)
    lo, hi = stratified_bootstrap_ci(values, clusters, weighting="scenes")
    assert lo == pytest.approx(mean - 1.96 * sd, abs=0.25 * sd)
    assert hi == pytest.approx(mean + 1.96 * sd, abs=0.25 * sd)
    assert stratified_bootstrap_ci(values, clusters, weighting="scenes") == [lo, hi]


def test_agent_weighted_bootstrap_matches_the_normal_approximation():
    # As above (binary), pooled: scenario a weighs 100/110, b (constant) 10/110, so the pooled
    # mean (50 + 10)/110 has resampling s.d. (100/110) * 0.05.
    values = np.concatenate([np.tile([0.0, 1.0], 50), np.ones(10)])
    clusters = np.array(["a"] * 100 + ["b"] * 10, object)
    mean, sd = 60 / 110, 100 / 110 * 0.05
    lo, hi = stratified_bootstrap_ci(values, clusters)
    assert lo == pytest.approx(mean - 1.96 * sd, abs=0.25 * sd)
    assert hi == pytest.approx(mean + 1.96 * sd, abs=0.25 * sd)
