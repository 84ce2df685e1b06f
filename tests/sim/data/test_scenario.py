"""The data model's validation: every broken field is refused with a message naming the scene."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sim.data.scenario import last_valid_positions
from sim.errors import ScenarioError
from tests.scenario_factory import random_scenario


@pytest.fixture
def scenario():
    return random_scenario(np.random.default_rng(1), "valid-scene", agents=5, roads=4, lights=2)


def test_valid_scenario_passes(scenario):
    assert scenario.validate() is scenario
    assert scenario.num_agents == 5 and scenario.num_steps == 91 and scenario.num_roads == 4


@pytest.mark.parametrize("change, message", [
    (lambda s: {"x": s.x.astype(np.float64)}, "x must have dtype float32"),
    (lambda s: {"y": s.y[:, :-1]}, "y has shape"),
    (lambda s: {"valid": s.valid.astype(np.int8)}, "valid must have dtype bool"),
    (lambda s: {"length": s.length[:-1]}, "length has shape"),
    (lambda s: {"agent_type": np.full_like(s.agent_type, 7)}, "agent_type outside"),
    (lambda s: {"sdc_index": s.num_agents}, "sdc_index"),
    (lambda s: {"tracks_to_predict": np.array([99], np.int32)}, "tracks_to_predict"),
    (lambda s: {"valid": np.zeros_like(s.valid)}, "no valid agent"),
    (lambda s: {"road_offsets": s.road_offsets[::-1].copy()}, "road_offsets"),
    (lambda s: {"road_type": np.full_like(s.road_type, 9)}, "road_type outside"),
    (lambda s: {"tl_state": np.full_like(s.tl_state, 12)}, "tl_state outside"),
    (lambda s: {"scenario_id": ""}, "empty scenario id"),
])
def test_broken_fields_are_refused(scenario, change, message):
    broken = dataclasses.replace(scenario, **change(scenario))
    with pytest.raises(ScenarioError, match=message):
        broken.validate()


def test_non_finite_valid_state_is_refused_but_invalid_nan_is_fine(scenario):
    assert np.isnan(scenario.x[~scenario.valid]).all()
    x = scenario.x.copy()
    a, t = np.argwhere(scenario.valid)[3]
    x[a, t] = np.inf
    with pytest.raises(ScenarioError, match=f"non-finite x at agent {a} step {t}"):
        dataclasses.replace(scenario, x=x).validate()


def test_last_valid_positions():
    x = np.array([[0, 1, 2, 3], [5, 6, 7, 8], [1, 1, 1, 1]], np.float32)
    valid = np.array([[1, 1, 0, 0], [0, 0, 0, 1], [0, 0, 0, 0]], bool)
    goal = last_valid_positions(x, -x, valid)
    np.testing.assert_array_equal(goal, [[1, -1], [8, -8], [0, 0]])
