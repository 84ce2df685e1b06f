"""Observations: layout, twin equivalence, partner ordering and cut, frame invariance, zeros."""

from __future__ import annotations

import numpy as np

from sim.core.observe import LAYOUT, OBS_DIM, Observer
from sim.core.world import WorldSettings, build_world
from tests import sim_twins as tw
from tests.sim_fixtures import Track, make_scenario, straight_road, straight_track


def _weights(n):
    return (np.full(n, 0.075), np.full(n, -1.0), np.full(n, -0.5), np.full(n, 1.0))


def _observe(world, agents, observed=None, collision=None):
    n = world.num_agents
    observed = np.ones(len(agents), bool) if observed is None else observed
    collision = np.zeros(n, bool) if collision is None else collision
    obs = Observer(agents)(world, observed, collision, *_weights(n))
    return obs.copy()


def test_layout_numbers():
    assert OBS_DIM == 1124 == 11 + 7 * 31 + 7 * 128
    assert LAYOUT.ego == slice(0, 11)
    assert LAYOUT.partner_slice == slice(11, 228) and LAYOUT.road_slice == slice(228, 1124)
    obs = np.arange(2 * OBS_DIM, dtype=np.float32).reshape(2, OBS_DIM)
    assert LAYOUT.partner_view(obs).shape == (2, 31, 7)
    assert LAYOUT.road_view(obs)[1, 0, 0] == OBS_DIM + 228
    assert LAYOUT.ego_index("collided") == 9
    assert LAYOUT.describe()["roads"][:3] == [228, 1124, 128]


def _random_world(rng, n_agents=60, n_roads=150):
    tracks = [straight_track(*rng.uniform(-70, 70, 2), rng.uniform(-np.pi, np.pi),
                             rng.uniform(0, 15), steps=3, length=rng.uniform(1, 6),
                             width=rng.uniform(0.5, 2.5), agent_type=int(rng.integers(1, 4)))
              for _ in range(n_agents)]
    roads = []
    for _ in range(n_roads):
        start = rng.uniform(-100, 100, 2)
        steps = rng.normal(0, 1, (int(rng.integers(2, 40)), 2)).cumsum(0)
        roads.append((int(rng.integers(0, 7)), start + steps))
    world = build_world([make_scenario(tracks, roads)], WorldSettings())
    world.set_from_log(0)
    world.present[rng.random(n_agents) < 0.1] = False
    return world


def test_observations_match_the_twin():
    rng = np.random.default_rng(0)
    for _ in range(4):
        world = _random_world(rng)
        agents = np.arange(world.num_agents, dtype=np.int64)
        observed = world.present.copy()
        collision = rng.random(world.num_agents) < 0.3
        got = _observe(world, agents, observed, collision)
        want = tw.observe_np(world, agents, observed, collision, _weights(world.num_agents),
                             LAYOUT)
        np.testing.assert_allclose(got, want, atol=2e-6)
        roads = LAYOUT.road_view(got)
        assert (roads[..., 2] > 0).sum(-1).max() == 128  # the road cap is exercised
        assert set(np.unique(roads[..., 6])) <= {0.0, 1.0, 2.0}


def test_one_observer_over_steps_and_worlds_matches_the_twin():
    # The observer keeps each agent's road window between calls: agents that stay in their
    # cell and agents that move to another one match the twin, and so do agents of a new world
    # put in the cells (same grid indices) they had in the old one.
    rng = np.random.default_rng(1)
    world = _random_world(rng)
    agents = np.arange(world.num_agents, dtype=np.int64)
    observer = Observer(agents)
    n = world.num_agents
    for step in range(6):
        if step == 4:
            cells = np.floor((np.stack([world.x, world.y], 1) - world.grid_origin[0]) / 5.0)
            world = _random_world(rng)
            world.x, world.y = (world.grid_origin[0] + (cells + 0.5) * 5.0).T
            world.present[:] = True
        else:
            moved = rng.random(n) < 0.5
            world.x += np.where(moved, rng.normal(0, 4.0, n), 0.0)
            world.y += np.where(moved, rng.normal(0, 4.0, n), 0.0)
        world.heading += rng.normal(0, 0.2, n)
        observed, collision = world.present.copy(), np.zeros(n, bool)
        got = observer(world, observed, collision, *_weights(n))
        want = tw.observe_np(world, agents, observed, collision, _weights(n), LAYOUT)
        np.testing.assert_allclose(got, want, atol=2e-6)


def test_partners_nearest_first_and_cut_at_50_m():
    dists = [49.9, 3.0, 50.1, 20.0, 7.0]
    tracks = [straight_track(0, 0, 0.3, 5.0, steps=3)]
    tracks += [straight_track(d * np.cos(k), d * np.sin(k), 0.0, 1.0, steps=3)
               for k, d in enumerate(dists)]
    world = build_world([make_scenario(tracks)], WorldSettings())
    world.set_from_log(0)
    partners = LAYOUT.partner_view(_observe(world, np.array([0])))[0]
    ranges = np.hypot(partners[:, 0], partners[:, 1]) / 0.02
    np.testing.assert_allclose(ranges[:4], [3.0, 7.0, 20.0, 49.9], atol=1e-3)
    assert (partners[4:] == 0).all()


def test_more_than_31_partners_keeps_the_31_nearest():
    rng = np.random.default_rng(1)
    pos = rng.uniform(-30, 30, (60, 2))
    tracks = [straight_track(0, 0, 0, 0, steps=3)] + [straight_track(*p, 0, 0, steps=3)
                                                       for p in pos]
    world = build_world([make_scenario(tracks)], WorldSettings())
    world.set_from_log(0)
    partners = LAYOUT.partner_view(_observe(world, np.array([0])))[0]
    got = np.sort(np.hypot(partners[:, 0], partners[:, 1]) / 0.02)
    want = np.sort(np.hypot(pos[:, 0], pos[:, 1]))[:31]
    np.testing.assert_allclose(got, want, atol=1e-3)


def _transform(tracks, roads, angle, shift):
    c, s = np.cos(angle), np.sin(angle)

    def move(px, py):
        return c * px - s * py + shift[0], s * px + c * py + shift[1]

    out = []
    for t in tracks:
        x, y = move(t.x, t.y)
        out.append(Track(x, y, (t.heading + angle + np.pi) % (2 * np.pi) - np.pi, t.valid,
                         t.length, t.width, t.agent_type, c * t.vx - s * t.vy,
                         s * t.vx + c * t.vy))
    moved = [(kind, np.column_stack(move(p[:, 0], p[:, 1]))) for kind, p in roads]
    return out, moved


def test_rotating_and_translating_the_scene_leaves_observations_unchanged():
    tracks = [straight_track(-8.0, -2.0, 0.0, 6.0, steps=4, yaw_rate=0.2),
              straight_track(5.0, 2.0, np.pi, 4.0, steps=4),
              straight_track(10.0, -2.0, 0.1, 7.0, steps=4, width=2.2)]
    roads = straight_road(length_m=70.0, x0=-35.0, spacing_m=0.7)
    base = None
    for angle, shift in [(0.0, (0.0, 0.0)), (1.1, (250.0, -40.0)), (-2.7, (-1e3, 3e3))]:
        moved_tracks, moved_roads = _transform(tracks, roads, angle, shift)
        world = build_world([make_scenario(moved_tracks, moved_roads)], WorldSettings())
        world.set_from_log(2)
        obs = _observe(world, np.arange(3))
        roads_block = LAYOUT.road_view(obs)
        # Which cell a segment falls in depends on the frame; the set of segments does not.
        canon = np.stack([r[np.lexsort(np.round(r.T, 3)[::-1])] for r in roads_block])
        if base is None:
            base = (obs, canon)
            assert (roads_block[..., 2] > 0).sum() == 3 * 5 * 8  # 70 m in 9.8 m chords
            continue
        np.testing.assert_allclose(obs[:, :228], base[0][:, :228], atol=2e-4)
        np.testing.assert_allclose(canon, base[1], atol=2e-4)


def test_unobserved_agents_get_zeros():
    world = build_world([make_scenario([straight_track(0, 0, 0, 1, steps=3),
                                        straight_track(5, 0, 0, 1, steps=3)],
                                       straight_road())], WorldSettings())
    world.set_from_log(0)
    obs = _observe(world, np.array([0, 1]), observed=np.array([True, False]))
    assert (obs[1] == 0).all() and (obs[0] != 0).sum() > 20
