"""Batched world: offsets, controlled-agent choice, road segments and grids, scenario choice."""

from __future__ import annotations

import numpy as np
import pytest

from sim.core.world import (
    WorldSettings,
    agent_mass_kg,
    build_world,
    choose_scenarios,
    controlled_candidates,
    road_data,
)
from sim.data.scenario import AgentType, RoadType
from sim.errors import SpicedError
from tests import sim_twins as tw
from tests.sim_fixtures import make_scenario, straight_road, straight_track, traffic_scene


def _scenes():
    short = traffic_scene(5, seed=1, steps=40, scenario_id="short")
    return [traffic_scene(12, seed=0, scenario_id="a"), short,
            traffic_scene(3, seed=2, scenario_id="c")]


def test_agents_are_concatenated_with_world_offsets():
    scenes = _scenes()
    world = build_world(scenes, WorldSettings())
    assert world.num_worlds == 3 and world.num_agents == 20 and world.num_steps == 91
    assert world.agent_start.tolist() == [0, 12, 17, 20]
    assert world.world_of.tolist() == [0] * 12 + [1] * 5 + [2] * 3
    np.testing.assert_array_equal(world.log_x[12:17, :40], scenes[1].x)
    assert not world.log_valid[12:17, 40:].any()  # the short log is padded as invalid
    assert world.is_sdc.tolist().count(True) == 3 and world.is_sdc[[0, 12, 17]].all()


def test_controlled_candidates_put_the_sdc_first_and_respect_the_rules():
    tracks = [straight_track(0, -2, 0, 5), straight_track(10, -2, 0, 5),
              straight_track(20, 2, 0, 0.0),  # parked: starts at its goal
              straight_track(30, 2, 0, 1.5, agent_type=AgentType.PEDESTRIAN)]
    s = make_scenario(tracks, straight_road(), sdc_index=1)
    assert controlled_candidates(s, WorldSettings()).tolist() == [1, 0, 3]
    assert controlled_candidates(s, WorldSettings(control="vehicles")).tolist() == [1, 0]
    assert controlled_candidates(s, WorldSettings(control="sdc")).tolist() == [1]
    assert controlled_candidates(s, WorldSettings(control="none")).tolist() == []
    assert controlled_candidates(s, WorldSettings(max_controlled_per_world=1)).tolist() == [1]
    late = tracks[0]
    late.valid[:5] = False
    s2 = make_scenario([late, tracks[1]], sdc_index=0)
    assert controlled_candidates(s2, WorldSettings(control="sdc")).tolist() == []


def test_choose_scenarios_hits_the_target_exactly_and_deterministically():
    counts = [32, 0, 5, 17, 32, 1]
    chosen, takes = choose_scenarios(counts, 100, np.random.default_rng(0))
    assert sum(takes) == 100 and 1 not in chosen
    assert all(t <= counts[c] for c, t in zip(chosen, takes, strict=True))
    assert (chosen, takes) == choose_scenarios(counts, 100, np.random.default_rng(0))
    # A pool smaller than the target is cycled.
    chosen, takes = choose_scenarios([3, 4], 20, np.random.default_rng(1))
    assert sum(takes) == 20 and len(chosen) >= 5
    with pytest.raises(SpicedError, match="no scenario"):
        choose_scenarios([0, 0], 4, np.random.default_rng(0))


def test_weighted_choice_draws_in_proportion_and_never_an_empty_or_weightless_scene():
    counts = [1, 1, 1, 0]
    weights = np.array([0.7, 0.3, 0.0, 5.0])  # scene 3 has no agent: its weight is ignored
    chosen, takes = choose_scenarios(counts, 4000, np.random.default_rng(0), weights)
    assert sum(takes) == 4000 and set(chosen) <= {0, 1}
    assert abs(np.mean(np.asarray(chosen) == 0) - 0.7) < 0.03
    assert (chosen, takes) == choose_scenarios(counts, 4000, np.random.default_rng(0), weights)
    # A scene of several agents gives up to all of them per draw; the last draw is capped.
    chosen, takes = choose_scenarios([5, 2], 11, np.random.default_rng(2), np.array([1.0, 1.0]))
    assert sum(takes) == 11 and all(t <= [5, 2][c] for c, t in zip(chosen, takes, strict=True))
    with pytest.raises(SpicedError, match="no scenario with an agent"):
        choose_scenarios([1, 0], 4, np.random.default_rng(0), np.array([0.0, 1.0]))
    with pytest.raises(SpicedError, match="scene weights must be 2"):
        choose_scenarios([1, 1], 4, np.random.default_rng(0), np.array([1.0, -1.0]))


def test_takes_cap_the_controlled_agents_per_world():
    world = build_world(_scenes(), WorldSettings(), takes=[4, 5, 1])
    per_world = np.bincount(world.world_of[world.controlled], minlength=3)
    assert per_world.tolist() == [4, 5, 1]


def test_masses_follow_the_footprint_rule():
    mass = agent_mass_kg(np.array([1, 1, 2, 3]), np.array([4.5, 9.0, 0.5, 2.0]),
                         np.array([1.8, 1.8, 0.5, 0.8]))
    np.testing.assert_allclose(mass, [1500.0, 3000.0, 75.0, 90.0])


def test_box_scale_shrinks_collision_boxes_only():
    world = build_world(_scenes(), WorldSettings(box_scale=0.7))
    np.testing.assert_allclose(world.box_length, world.length * 0.7)
    np.testing.assert_allclose(world.box_width, world.width * 0.7)


def test_road_grids_match_the_twin_per_world():
    scenes = _scenes()
    settings = WorldSettings()
    world = build_world(scenes, settings)
    # The off-road test's copy of the edge segments, in table order.
    np.testing.assert_array_equal(world.edge_pack, world.edge_seg[world.edge_items])
    for w, s in enumerate(scenes):
        rd = road_data(s, settings)
        nx, ny = int(world.grid_nx[w]), int(world.grid_ny[w])
        base = world.cell_base[w]
        for kind, by_mid in (("edge", False), ("obs", True)):
            seg = getattr(rd, f"{kind}_seg")
            twin = tw.grid_np(seg, rd.origin_x, rd.origin_y, 5.0, nx, ny, by_mid)
            seg_base = getattr(world, f"{kind}_seg_start")[w]
            start, items = getattr(world, f"{kind}_start"), getattr(world, f"{kind}_items")
            for c in range(nx * ny):
                got = items[start[base + c]:start[base + c + 1]] - seg_base
                assert got.tolist() == twin[c], (w, kind, c)
    # Two edges of 300 m at 0.5 m spacing, as logged; observed polylines simplified to 10 m.
    rd = road_data(scenes[0], settings)
    assert len(rd.edge_seg) == 2 * 600
    assert len(rd.obs_seg) == 5 * 30
    assert set(rd.obs_type.tolist()) == {RoadType.LANE, RoadType.ROAD_LINE, RoadType.ROAD_EDGE}


def test_road_cache_is_filled_and_reused():
    cache = {}
    scenes = _scenes()
    build_world(scenes, WorldSettings(), road_cache=cache)
    assert set(cache) == {"a", "short", "c"}
    first = cache["a"]
    build_world(scenes[:1], WorldSettings(), road_cache=cache)
    assert cache["a"] is first


def test_bad_settings_and_inputs_are_refused():
    with pytest.raises(SpicedError, match="init_step"):
        build_world(_scenes(), WorldSettings(init_step=90))
    with pytest.raises(SpicedError, match="box_scale"):
        WorldSettings(box_scale=0.0)
    with pytest.raises(SpicedError, match="no scenarios"):
        build_world([], WorldSettings())


def test_set_from_log_puts_agents_on_their_log():
    world = build_world(_scenes(), WorldSettings())
    world.set_from_log(0)
    np.testing.assert_allclose(world.x, world.log_x[:, 0])
    np.testing.assert_allclose(world.speed[:12], np.where(np.arange(12) % 2, 8.0, 6.0), atol=1e-5)
    np.testing.assert_allclose(world.prev_dx[:12], world.speed[:12] * 0.1)
    world.set_from_log(50)
    assert not world.present[12:17].any() and world.present[:12].all()
