"""The scenario curriculum's probabilities, worked out by hand on toy pools."""

from __future__ import annotations

import math

import numpy as np
import pytest

from experiments.training.curriculum import (
    FAILURE_PRIOR,
    SceneCurriculum,
    entropy_bits,
    scene_probabilities,
    smoothed_failure,
)
from sim.errors import SpicedError


def test_one_rollout_by_hand_on_four_scenes():
    # Four scenes, smoothing a = 0.5, floor 0.2; every f starts at the prior 1.
    # Rollout: scene 0 finished 4 episodes (1 failed), scene 1 2 (2 failed), scene 2 none,
    # scene 3 1 (0 failed). Rates 0.25, 1, -, 0.
    #   f0 = 0.5 * 1 + 0.5 * 0.25 = 0.625
    #   f1 = 0.5 * 1 + 0.5 * 1    = 1.0
    #   f2 = 1.0 (no episode: unchanged)
    #   f3 = 0.5 * 1 + 0.5 * 0    = 0.5
    # sum f = 3.125, shares 0.2, 0.32, 0.32, 0.16;
    # p = 0.2 / 4 + 0.8 * share = 0.05 + (0.16, 0.256, 0.256, 0.128)
    #   = 0.21, 0.306, 0.306, 0.178 (sum 1).
    cur = SceneCurriculum(4, smoothing=0.5, floor=0.2)
    assert cur.probabilities() == pytest.approx([0.25] * 4)  # all at the prior: uniform
    cur.record(np.array([0, 0, 1, 0, 3, 1, 0]),
               np.array([True, False, True, False, False, True, False]))
    p = cur.end_rollout()
    assert cur.failure == pytest.approx([0.625, 1.0, 1.0, 0.5])
    assert p == pytest.approx([0.21, 0.306, 0.306, 0.178])
    assert cur.episodes.sum() == 0 and cur.failures.sum() == 0  # counts cleared
    # Every scene keeps at least floor / N = 0.05.
    assert p.min() >= 0.2 / 4


def test_floor_ends_and_the_all_solved_case():
    f = np.array([0.625, 1.0, 1.0, 0.5])
    # floor 1: the uniform draw whatever f is; floor 0: f / sum f alone.
    assert scene_probabilities(f, 1.0) == pytest.approx([0.25] * 4)
    assert scene_probabilities(f, 0.0) == pytest.approx([0.2, 0.32, 0.32, 0.16])
    # Nothing fails anywhere: uniform (not 0 / 0).
    assert scene_probabilities(np.zeros(3), 0.0) == pytest.approx([1 / 3] * 3)


def test_smoothing_one_takes_the_last_rate_and_unseen_scenes_keep_the_prior():
    # a = 1: f = the rollout's rate where the scene finished episodes, the prior elsewhere.
    # Three scenes: 3 of 4 failed on scene 0, 0 of 2 on scene 2, scene 1 unseen.
    f = smoothed_failure(np.full(3, FAILURE_PRIOR), np.array([4.0, 0.0, 2.0]),
                         np.array([3.0, 0.0, 0.0]), smoothing=1.0)
    assert f == pytest.approx([0.75, 1.0, 0.0])
    # floor 0.4: p = 0.4 / 3 + 0.6 * (0.75, 1, 0) / 1.75
    #   = 0.13333 + (0.25714, 0.34286, 0) = 0.39048, 0.47619, 0.13333.
    assert scene_probabilities(f, 0.4) == pytest.approx([0.390476, 0.476190, 0.133333],
                                                        abs=1e-6)


def test_entropy_in_bits():
    # Uniform over 4: log2 4 = 2 bits; (1/2, 1/4, 1/4): 1/2 + 2 * 1/4 * 2 = 1.5 bits.
    assert entropy_bits(np.full(4, 0.25)) == pytest.approx(2.0)
    assert entropy_bits(np.array([0.5, 0.25, 0.25])) == pytest.approx(1.5)
    assert entropy_bits(np.array([1.0, 0.0])) == 0.0


def test_state_round_trips_and_wrong_sizes_are_refused():
    cur = SceneCurriculum(3, smoothing=0.3, floor=0.1)
    cur.record(np.array([0, 2]), np.array([False, True]))
    cur.end_rollout()
    cur.record(np.array([1]), np.array([True]))  # a rollout in progress
    again = SceneCurriculum(3, smoothing=0.3, floor=0.1)
    again.load_state_dict(cur.state_dict())
    assert again.end_rollout() == pytest.approx(cur.end_rollout())
    summary = cur.summary()
    assert summary["sampler_min_p"] >= 0.1 / 3 and summary["sampler_entropy_bits"] < math.log2(3)
    with pytest.raises(SpicedError, match="covers 3 scenes"):
        SceneCurriculum(4, 0.3, 0.1).load_state_dict(cur.state_dict())
    with pytest.raises(SpicedError, match="outside the pool"):
        cur.record(np.array([3]), np.array([True]))
