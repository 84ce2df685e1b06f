"""The interactive-subset filter on synthetic crossing, merging and non-crossing scenes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sim.data.interactive import InteractionRule, interaction_score, segment_crossings
from sim.data.store import ScenarioStore, write_store
from sim.errors import SpicedError
from tests.cli_helpers import assert_clean_error, spiced
from tests.sim_fixtures import make_scenario, straight_road, straight_track, traffic_scene


def crossing_scene(delay_s: float = 0.0, scenario_id: str = "cross") -> object:
    """The SDC drives east through x = 0 at t = 3.75 s; a car drives north through y = 0
    `delay_s` later (both 8 m/s)."""
    sdc = straight_track(-30.0, 0.0, 0.0, 8.0)
    other = straight_track(0.0, -30.0 - 8.0 * delay_s, np.pi / 2, 8.0)
    return make_scenario([sdc, other], straight_road(), sdc_index=0, scenario_id=scenario_id)


def merging_scene() -> object:
    """A car starts 4 m to the side of the SDC's lane, ahead of it, and drifts into the lane."""
    sdc = straight_track(-30.0, 0.0, 0.0, 8.0)
    merger = straight_track(-10.0, 4.0, -0.1, 8.0, yaw_rate=0.0)
    lateral = np.clip(4.0 - 0.2 * np.arange(91), 0.0, None)
    merger.y[:] = lateral
    merger.heading[:] = np.where(lateral > 0, -0.025, 0.0)
    return make_scenario([sdc, merger], straight_road(), sdc_index=0, scenario_id="merge")


def test_segment_crossings_by_hand():
    p = np.array([[0.0, 0.0], [2.0, 0.0]])
    assert segment_crossings(p, np.array([[1.0, -1.0], [1.0, 1.0]])).tolist() == [[True]]
    assert segment_crossings(p, np.array([[3.0, -1.0], [3.0, 1.0]])).tolist() == [[False]]
    # Touching at an end point is not a proper crossing.
    assert segment_crossings(p, np.array([[1.0, 0.0], [1.0, 1.0]])).tolist() == [[False]]


def test_crossing_counts_only_within_the_time_window():
    now = interaction_score(crossing_scene())
    assert (now.agents, now.crossing_agents, now.crossings) == (1, 1, 1)
    late = interaction_score(crossing_scene(delay_s=5.0))
    assert late.agents == 0
    assert interaction_score(crossing_scene(delay_s=5.0), InteractionRule(window_s=6.0)).agents == 1
    # A 90-degree crossing passes any angle threshold; parallel traffic never crosses.
    assert interaction_score(crossing_scene(), InteractionRule(min_angle_deg=80)).agents == 1
    assert interaction_score(traffic_scene()).agents == 0


def test_merging_counts():
    score = interaction_score(merging_scene())
    assert (score.agents, score.merging_agents, score.crossing_agents) == (1, 1, 0)


def test_filter_interactive_cli(tmp_path):
    scenes = [crossing_scene(scenario_id="cross-a"), traffic_scene(scenario_id="parallel"),
              crossing_scene(delay_s=5.0, scenario_id="late")]
    write_store(scenes, tmp_path / "store", fractions=(0.5, 0.0, 0.5))
    proc = spiced("data", "filter-interactive", tmp_path / "store", tmp_path / "inter",
                  "--top", 5, "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["written"] == 1
    assert ScenarioStore(tmp_path / "inter").ids() == ["cross-a"]
    assert_clean_error(spiced("data", "filter-interactive", tmp_path / "store",
                              tmp_path / "inter"), "exists", "--overwrite")
    assert_clean_error(spiced("data", "filter-interactive", tmp_path / "store",
                              tmp_path / "x", "--top", 0), "--top")
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("bad", [{"window_s": -1.0}, {"min_angle_deg": 100.0}])
def test_bad_rules_are_refused(bad):
    with pytest.raises(SpicedError):
        InteractionRule(**bad)


def test_followers_and_noisy_parallel_paths_do_not_count():
    rng = np.random.default_rng(0)
    sdc = straight_track(-30.0, 0.0, 0.0, 8.0)
    sdc.y[:] = rng.normal(0.0, 0.02, 91)
    # A car following 12 m behind in the same lane, its logged path jittering across the SDC's.
    follower = straight_track(-42.0, 0.0, 0.0, 8.0)
    follower.y[:] = rng.normal(0.0, 0.02, 91)
    scene = make_scenario([sdc, follower], straight_road(), sdc_index=0, scenario_id="follow")
    assert interaction_score(scene, InteractionRule(min_angle_deg=0)).crossings > 0
    assert interaction_score(scene).agents == 0
