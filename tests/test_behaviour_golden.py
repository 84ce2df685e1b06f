"""Golden behaviour checks that hold on any machine (see `tests.behaviour_golden`): the
generator's scenes, and 40 self-play steps on stored generated scenes and on real scenes,
against stored values under stated tolerances."""

from __future__ import annotations

import numpy as np
import pytest

from tests import behaviour_golden as bg


@pytest.mark.parametrize("name", ["generated_scenes", "generated_sim"])
def test_generated_fixture_behaviour_is_unchanged(name):
    assert bg.check(name) == []


@pytest.mark.shared_data
@pytest.mark.skipif(not (bg.DATA / "womd").is_dir(), reason="../shared/data is absent")
def test_real_fixture_behaviour_is_unchanged():
    assert bg.check("real_sim") == []


def test_tolerances_pass_float32_rounding_and_catch_a_step_of_motion():
    x = np.array([[0.0, 104.37, -58.2]])
    one_ulp = np.nextafter(x.astype(np.float32), np.float32(np.inf)).astype(np.float64)
    assert bg.deviation("state", one_ulp, x) <= 1.0
    assert bg.deviation("state", x + 1e-3, x) > 1.0
    assert bg.deviation("exact", np.array([True, False]), np.array([True, True])) == np.inf
    assert bg.deviation("obs", np.zeros((2, 3)), np.zeros((3, 2))) == np.inf


def test_aggregate_tolerance_scales_with_the_elements_summed():
    # 10 elements each 0.9 x tolerance off: the sum may be 9 x atol off and pass; 20 x fails.
    atol, _ = bg.TOLERANCE["obs"]
    expected = np.array([1.0])
    assert bg.deviation("obs_sum", expected + 9 * atol, expected, n=10) <= 1.0
    assert bg.deviation("obs_sum", expected + 20 * atol, expected, n=10) > 1.0


def test_stored_scenes_round_trip_through_arrays():
    scenes = bg.stored_generated_scenes()
    again = bg.scenes_from_arrays(bg.scenes_to_arrays(scenes))
    assert [s.scenario_id for s in again] == [s.scenario_id for s in scenes]
    assert all(np.array_equal(a.x, b.x) and np.array_equal(a.road_points, b.road_points)
               for a, b in zip(again, scenes, strict=True))
