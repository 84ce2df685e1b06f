"""Events against the brute-force twin and on hand-built scenes; rewards and done rules."""

from __future__ import annotations

import numpy as np
import pytest

from sim.core.arrays import AgentState
from sim.core.events import (
    DoneRules,
    Events,
    EventSettings,
    PreviousEvents,
    RewardedEvents,
    RewardWeights,
    apply_rewards,
    box_radius,
    done_rules,
    world_events,
)
from sim.core.world import WorldSettings, build_world
from sim.data.scenario import AgentType
from sim.data.womd import read_womd_file
from tests import sim_twins as tw
from tests.paths import SHARED_DATA
from tests.sim_fixtures import make_scenario, straight_road, straight_track
from tests.sim_twins import rewards_np


def _world(tracks, roads=None):
    world = build_world([make_scenario(tracks, roads if roads is not None else straight_road())],
                        WorldSettings())
    world.set_from_log(0)
    return world


def _events(world, tracked=None, settings=None):
    settings = settings or EventSettings()
    tracked = np.arange(world.num_agents) if tracked is None else tracked
    ev = Events.zeros(world.num_agents)
    check = np.isin(world.agent_type, settings.offroad_types)
    world_events(world, tracked, ev, settings, box_radius(world.box_length, world.box_width),
                 check)
    return ev


def _car(x, y, heading=0.0, speed=0.0, **kw):
    return straight_track(x, y, heading, speed, steps=5, **kw)


def test_events_match_the_twin_on_random_crowded_scenes():
    rng = np.random.default_rng(0)
    seen = np.zeros(2, int)
    for _ in range(8):
        n = 40
        tracks = [_car(*rng.uniform(-25, 25, 2), rng.uniform(-np.pi, np.pi), rng.uniform(0, 10),
                       length=rng.uniform(1, 6), width=rng.uniform(0.5, 2.5),
                       agent_type=int(rng.integers(1, 4))) for _ in range(n)]
        world = _world(tracks, straight_road(length_m=80, half_width_m=rng.uniform(3, 12)))
        world.present[rng.random(n) < 0.1] = False
        world.vx[:] = rng.normal(0, 5, n)
        world.vy[:] = rng.normal(0, 5, n)
        tracked = np.flatnonzero(rng.random(n) < 0.7)
        ev = _events(world, tracked)
        check = np.isin(world.agent_type, EventSettings().offroad_types)
        twin = tw.events_np(world, tracked, 2.0, check)
        for name, want in twin.items():
            got = getattr(ev, name)
            np.testing.assert_allclose(got[tracked], want[tracked], atol=1e-9, err_msg=name)
        seen += [ev.collision[tracked].sum(), ev.offroad[tracked].sum()]
    assert (seen > 10).all()  # both events well represented


def test_overlapping_boxes_collide_and_separate_ones_do_not():
    world = _world([_car(0, -2), _car(4.4, -2), _car(20, -2)])
    ev = _events(world)
    assert ev.collision.tolist() == [True, True, False]
    assert ev.partner.tolist() == [1, 0, -1]


def test_box_crossing_a_road_edge_is_offroad():
    # The edges lie at y = +-6: a 1.8 m wide car centred at y = 5.5 reaches y = 6.4.
    world = _world([_car(0, 5.5), _car(20, 4.0), _car(40, 20.0), _car(60, 5.5, heading=1.2)])
    ev = _events(world)
    assert ev.offroad.tolist() == [True, False, False, True]  # wholly beyond an edge is not
    # Pedestrians are not checked by default.
    world = _world([_car(0, 5.5, agent_type=AgentType.PEDESTRIAN, length=0.5, width=0.5)])
    world.y[0] = 6.0
    assert not _events(world).offroad[0]


def test_goal_within_two_metres():
    tracks = [_car(0, -2), _car(20, -2)]
    world = _world(tracks)
    world.goal[0] = [1.9, -2.0]
    world.goal[1] = [22.1, -2.0]
    assert _events(world).goal_reached.tolist() == [True, False]


def test_rear_ender_is_at_fault_and_the_car_hit_is_not():
    world = _world([_car(0, -2, speed=10.0), _car(4.3, -2, speed=0.0)])
    ev = _events(world)
    assert ev.collision.all()
    assert ev.at_fault_collision.tolist() == [True, False]
    # Delta-v, equal 1500 kg masses, closing at 10 m/s: 0.5 * 1.1 * 10 = 5.5 m/s each.
    np.testing.assert_allclose(ev.delta_v_mps, [5.5, 5.5])
    np.testing.assert_allclose(ev.at_fault_delta_v_mps, [5.5, 0.0])


def test_side_strike_blames_the_striker():
    # Car 0 drives north into the flank of car 1, which drives east across its path.
    world = _world([_car(0, -2.0, heading=np.pi / 2, speed=8.0), _car(0.0, 0.3, speed=8.0)])
    ev = _events(world)
    assert ev.collision.all() and ev.at_fault_collision.tolist() == [True, False]


def test_delta_v_car_on_pedestrian_hand_worked():
    ped = _car(2.5, -2, speed=0.0, agent_type=AgentType.PEDESTRIAN, length=0.8, width=0.8)
    world = _world([_car(0, -2, speed=10.0), ped])
    ev = _events(world)
    # m_ped / (m_car + m_ped) (1 + e) closing = 75 / 1575 * 1.1 * 10 for the car, and
    # 1500 / 1575 * 1.1 * 10 for the pedestrian.
    np.testing.assert_allclose(ev.delta_v_mps, [75 / 1575 * 11, 1500 / 1575 * 11])
    # Moving apart: no delta-v.
    world.vx[1] = 20.0
    assert _events(world).delta_v_mps.tolist() == [0.0, 0.0]


def test_absent_agents_neither_collide_nor_are_hit():
    world = _world([_car(0, -2), _car(4.0, -2)])
    world.present[1] = False
    ev = _events(world)
    assert not ev.collision.any()


def _moving_state(n: int) -> AgentState:
    """Every agent present, moving at 1 m/s (so a finished one shows as stopped)."""
    return AgentState(*(np.zeros(n) for _ in range(3)), *(np.ones(n) for _ in range(3)),
                      np.ones(n, bool))


def _flags(collision, offroad, goal) -> RewardedEvents:
    return RewardedEvents(collision, offroad, goal)


def _rewards(events, settings, done=None, n=4, was=None):
    agents = np.arange(n, dtype=np.int64)
    done = np.zeros(n, bool) if done is None else done
    was = (np.zeros(n, bool), np.zeros(n, bool)) if was is None else was
    state = _moving_state(n)
    reward = np.zeros(n)
    weights = RewardWeights(*(np.full(n, v) for v in (
        settings.goal_weight, settings.collision_weight, settings.offroad_weight)))
    apply_rewards(agents, _flags(events["collision"], events["offroad"], events["goal"]),
                  PreviousEvents(*was), weights, done_rules(settings), done, state, reward)
    return reward, done, state.present, state.vx


EV = {"collision": np.array([1, 0, 0, 1], bool), "offroad": np.array([0, 1, 0, 1], bool),
      "goal": np.array([0, 0, 1, 0], bool)}


@pytest.mark.parametrize("behaviour", ["continue", "stop", "remove"])
def test_sparse_reward_and_done_rules(behaviour):
    settings = EventSettings(collision_behaviour=behaviour, offroad_behaviour=behaviour)
    reward, done, present, vx = _rewards(EV, settings)
    assert reward.tolist() == [-1.0, -1.0, 1.0, -2.0]
    expect_done = [True, True, True, True] if behaviour != "continue" else [False, False, True,
                                                                           False]
    assert done.tolist() == expect_done
    if behaviour == "remove":
        assert present.tolist() == [False] * 4
    else:
        assert present.tolist() == [True, True, False, True]  # goal_remove
    assert (vx[done] == 0).all() and (vx[~done] == 1).all()


def test_done_agents_get_no_reward_and_weights_apply():
    settings = EventSettings(goal_weight=2.0, collision_weight=-0.5, offroad_weight=-0.25,
                             goal_remove=False)
    reward, done, present, _ = _rewards(EV, settings, done=np.array([0, 0, 0, 1], bool))
    assert reward.tolist() == [-0.5, -0.25, 2.0, 0.0]
    assert present.all() and done.tolist() == [False, False, True, True]


@pytest.mark.shared_data
def test_offroad_and_collisions_agree_with_shapely_on_real_scenes():
    import shapely


    data = SHARED_DATA / "womd"
    if not data.exists():
        pytest.skip(f"real data not found at {data}")
    checked = 0
    for path in sorted(data.glob("*.tfrecord")):
        for s in read_womd_file(path):
            world = build_world([s], WorldSettings())
            edges = shapely.MultiLineString([p[:, :2] for p in s.roads_of_type(2) if len(p) > 1])
            for t in (0, 45, 90):
                world.set_from_log(t)
                ev = _events(world, settings=EventSettings(offroad_types=(1, 2, 3)))
                idx = np.flatnonzero(world.present)
                boxes = [shapely.Polygon(tw.corners_np(world.x[i], world.y[i], world.heading[i],
                                                       world.box_length[i], world.box_width[i]))
                         for i in idx]
                crossing = shapely.intersects(shapely.boundary(boxes), edges)
                np.testing.assert_array_equal(ev.offroad[idx], crossing)
                tree = shapely.STRtree(boxes)
                pairs = tree.query(boxes, predicate="intersects")
                hit = np.zeros(len(idx), bool)
                hit[pairs[0][pairs[0] != pairs[1]]] = True
                np.testing.assert_array_equal(ev.collision[idx], hit)
                checked += len(idx)
    assert checked > 300


def test_goal_done_false_keeps_the_agent_running():
    reward, done, present, _ = _rewards(EV, EventSettings(goal_done=False))
    assert reward.tolist() == [-1.0, -1.0, 1.0, -2.0]
    assert not done.any() and present.all()


def test_penalty_is_paid_once_per_event():
    # Agents 0 and 3 were already in contact / off-road at the previous step: the event goes
    # on, and costs nothing more. Agent 1's off-road starts now and pays.
    was = (np.array([1, 0, 0, 1], bool), np.array([0, 0, 0, 1], bool))
    reward, done, _, _ = _rewards(EV, EventSettings(), was=was)
    assert reward.tolist() == [0.0, -1.0, 1.0, 0.0]
    assert done.tolist() == [False, False, True, False]
    # Under stop or remove the agent is done at its event's first step anyway.
    reward, done, _, _ = _rewards(EV, EventSettings(collision_behaviour="remove"), was=was)
    assert reward.tolist() == [0.0, -1.0, 1.0, 0.0] and done.tolist() == [True, False, True,
                                                                            True]


def test_rewards_match_the_twin_on_random_cases():
    rng = np.random.default_rng(0)
    for _ in range(50):
        n = 40
        flags = [rng.random(n) < 0.3 for _ in range(3)]
        was = [rng.random(n) < 0.5 for _ in range(2)]
        weights = [rng.normal(size=n) for _ in range(3)]
        done0 = rng.random(n) < 0.2
        goal_done, goal_remove = bool(rng.integers(2)), bool(rng.integers(2))
        codes = int(rng.integers(3)), int(rng.integers(3))
        done, state, reward = done0.copy(), _moving_state(n), np.zeros(n)
        apply_rewards(np.arange(n, dtype=np.int64), _flags(*flags), PreviousEvents(*was),
                      RewardWeights(*weights), DoneRules(goal_done, goal_remove, *codes), done,
                      state, reward)
        present, speed = state.present, state.speed
        want = rewards_np(*flags, weights, goal_done, goal_remove, *codes, done0,
                          np.ones(n, bool), *was)
        np.testing.assert_allclose(reward, want[0])
        np.testing.assert_array_equal(done, want[1])
        np.testing.assert_array_equal(present, want[2])
        np.testing.assert_array_equal(speed == 0, want[3])
