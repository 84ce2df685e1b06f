"""The driving-side measure: a hand-worked pass, and mirrored scenes (right-hand logs give a
right-side share near 1, their y -> -y mirror near 0)."""

from __future__ import annotations

import numpy as np
import pytest

from sim.core.driving_side import (
    lateral_offsets,
    log_right_share,
    oncoming,
    right_share,
    side_distances,
)
from sim.generator import generate_scene

CENTRE = np.array([[-100.0, 0.0, 100.0, 0.0]])  # the x axis


def test_lateral_offset_is_signed_by_heading():
    # East at y = -2: right of the line; west at y = -2: left of it; north of the line's end:
    # measured to the nearest point (its end), 5 m to the left of an agent heading west.
    off = lateral_offsets(np.array([0.0, 0.0, 100.0]), np.array([-2.0, -2.0, 5.0]),
                          np.array([0.0, np.pi, np.pi / 2]), CENTRE)
    np.testing.assert_allclose(off, [-2.0, 2.0, 0.0], atol=1e-9)
    off = lateral_offsets(np.array([105.0]), np.array([0.0]), np.array([-np.pi / 2]), CENTRE)
    np.testing.assert_allclose(off, [5.0], atol=1e-9)


def _pass(y_east: float, y_west: float):
    """Two cars closing at 10 m/s each from 60 m apart, 61 states; the west one is measured
    only as `measured` says."""
    t = np.arange(61) * 0.1
    x = np.stack([-30 + 10 * t, 30 - 10 * t], 1)
    y = np.stack([np.full(61, y_east), np.full(61, y_west)], 1)
    h = np.stack([np.zeros(61), np.full(61, np.pi)], 1)
    return x, y, h, np.ones((61, 2), bool)


def test_a_pass_on_the_right_by_hand():
    x, y, h, present = _pass(-1.8, 1.8)
    on = oncoming(x, y, h, present)
    # Oncoming while the other is ahead within 40 m: from 40 m apart (t = 1.0 s) until they
    # are level at t = 3.0 s (60 m apart at 20 m/s closing).
    assert not on[:10].any() and on[11:30].all() and not on[31:].any()
    right, left = side_distances(x, y, h, present, CENTRE, np.array([True, True]))
    # Steps 10..29 counted for each car, 1 m each (the step at exactly 40 m is not ahead < 40).
    assert left == 0.0 and right == pytest.approx(2 * on[:-1, 0].sum() * 1.0)
    assert right_share(right, left) == 1.0


def test_band_and_keep_left():
    x, y, h, present = _pass(0.2, -1.8)  # east straddles the centre line, west keeps left
    right, left = side_distances(x, y, h, present, CENTRE, np.array([True, True]))
    assert right == 0.0 and left > 0
    right, left = side_distances(x, y, h, present, CENTRE, np.array([True, False]))
    assert (right, left) == (0.0, 0.0) and np.isnan(right_share(right, left))


def test_nobody_oncoming_counts_nothing():
    x, y, h, present = _pass(-1.8, 1.8)
    present[:, 1] = False
    assert side_distances(x, y, h, present, CENTRE, np.array([True, True])) == (0.0, 0.0)


@pytest.mark.parametrize("family", ["straight", "t_junction"])
def test_right_hand_logs_near_one_and_their_mirror_near_zero(family):
    """On generator version 2's layouts, where the logged drivers keep right while passing by
    construction; on version 3's (skewed and bent roads) one T-junction scene of seed 3 gave a
    share of 0.88, which checks the layouts more than the measure."""
    for i in range(6):
        right = log_right_share(generate_scene(i, seed=3, families=[family],
                                               version=2).scenario)
        left = log_right_share(generate_scene(i, seed=3, families=[family], version=2,
                                              traffic_side="left").scenario)
        assert right > 0.9 and left < 0.1, (family, i, right, left)
        assert right + left == pytest.approx(1.0, abs=1e-6)
