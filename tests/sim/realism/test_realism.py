"""WOSAC realism: official fixture, hand-built features, estimators, kernels against twins."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sim.data.scenario import LaneSubtype, RoadType, SignalState
from sim.realism import (
    CONFIG_2024,
    CONFIG_2025,
    RealismError,
    SceneMaps,
    constant_velocity_rollouts,
    get_config,
    realism_metrics,
)
from sim.realism.config import FEATURE_NAMES, HistogramSpec
from sim.realism.estimators import (
    bernoulli_log_likelihood,
    histogram_bins,
    histogram_edges,
    histogram_log_likelihood,
)
from sim.realism.interaction import (
    box_corners,
    convex_box_distance,
    distance_to_nearest_object,
    time_to_collision,
)
from sim.realism.kinematic import kinematic_features, kinematic_validity
from sim.realism.map_features import (
    distance_to_road_edge,
    road_edge_index,
    signed_distance_to_road_edges,
)
from sim.realism.submission import load_scenarios, read_submission, score_submission
from sim.realism.traffic_lights import lane_index, nearest_lane_segment, traffic_light_violation
from tests.paths import SHARED_DATA
from tests.realism_twins import (
    corners_2d,
    make_scene,
    nearest_lane_segment_np,
    nearest_object_np,
    polygon_signed_distance,
    road_edge_distance_np,
)

DATA = SHARED_DATA / "womd"
FIXTURE = DATA / "wosac_fixture_official.json"
needs_data = pytest.mark.skipif(not FIXTURE.exists(), reason="../shared/data/womd is absent")

# ----------------------------------------------------------------------------- official fixture


@pytest.fixture(scope="module")
def official_results():
    submission = read_submission(DATA / "test_submission.binproto")
    scenes = load_scenarios(DATA / "motion_data_one_scenario.tfrecord")
    return {name: score_submission(submission, scenes, config)[0]
            for name, config in (("2024", CONFIG_2024), ("2025", CONFIG_2025))}


@pytest.mark.shared_data
@needs_data
@pytest.mark.parametrize("config", ["2024", "2025"])
def test_every_field_equals_the_official_fixture(official_results, config):
    expected = json.loads(FIXTURE.read_text())["fixture_constant_velocity"][config]
    got = official_results[config].to_dict()
    assert len(expected) == 16
    for name, value in expected.items():
        assert got[name] == pytest.approx(value, abs=1e-5), name


@pytest.mark.shared_data
@needs_data
def test_fixture_buckets_are_weighted_means(official_results):
    r = official_results["2025"]
    assert r.num_rollouts == 32 and r.num_sim_agents == 50 and r.num_evaluated == 4
    kin = [getattr(r, f"{n}_likelihood") for n in FEATURE_NAMES[:4]]
    assert r.kinematic_metrics == pytest.approx(np.mean(kin), abs=1e-6)
    assert r.map_based_metrics == pytest.approx(
        (0.05 * r.distance_to_road_edge_likelihood + 0.25 * r.offroad_indication_likelihood
         + 0.05 * r.traffic_light_violation_likelihood) / 0.35, abs=1e-6)


# ----------------------------------------------------------------------------- configs


def test_configs_differ_only_in_road_edge_and_traffic_light_weights():
    for name in FEATURE_NAMES:
        a, b = CONFIG_2024.feature(name), CONFIG_2025.feature(name)
        assert a.histogram == b.histogram
        if name not in ("distance_to_road_edge", "traffic_light_violation"):
            assert a.weight == b.weight
    assert CONFIG_2024.distance_to_road_edge.weight == 0.10
    assert CONFIG_2025.distance_to_road_edge.weight == 0.05
    assert CONFIG_2024.traffic_light_violation.weight == 0.0
    assert sum(CONFIG_2025.feature(n).weight for n in FEATURE_NAMES) == pytest.approx(1.0)
    assert sum(CONFIG_2024.feature(n).weight for n in FEATURE_NAMES) == pytest.approx(1.0)
    with pytest.raises(RealismError, match="unknown realism config"):
        get_config("2023")


# ----------------------------------------------------------------------------- estimators


def test_histogram_edges_and_bins_by_hand():
    spec = HistogramSpec(0.0, 4.0, 4, 0.1)
    assert histogram_edges(spec).tolist() == [0.0, 1.0, 2.0, 3.0, 4.0]
    values = np.array([-3.0, 0.0, 0.99, 1.0, 3.5, 4.0, 9.0, np.nan])
    # Edges belong to the bin on their right; clipped values and NaN end in the edge bins.
    assert histogram_bins(values, spec).tolist() == [0, 0, 0, 1, 3, 3, 3, 3]


def test_histogram_log_likelihood_by_hand():
    spec = HistogramSpec(0.0, 4.0, 4, 0.1)
    # One object, two rollouts x three steps pooled: bins 0, 1, 1 | 3, 3 (NaN), 3 (clipped).
    sim = np.array([[[0.5, 1.5, 1.5]], [[3.9, np.nan, 10.0]]], np.float32)
    log = np.array([[1.0, 2.5, 0.2]], np.float32)
    counts = np.array([1, 2, 0, 3]) + 0.1
    expected = np.log(counts[[1, 2, 0]] / counts.sum())
    got = histogram_log_likelihood(spec, log, sim)
    np.testing.assert_allclose(got[0], expected, rtol=1e-6)


def test_histograms_are_per_object():
    spec = HistogramSpec(0.0, 2.0, 2, 0.1)
    sim = np.array([[[0.5], [1.5]]] * 3, np.float32)  # object 0 always low, object 1 high
    got = histogram_log_likelihood(spec, np.array([[0.5], [0.5]], np.float32), sim)
    np.testing.assert_allclose(got[:, 0], np.log([3.1 / 3.2, 0.1 / 3.2]), atol=1e-6)


def test_bernoulli_by_hand():
    sim = np.array([[True, False], [False, False], [False, False], [False, True]])
    got = bernoulli_log_likelihood(0.001, np.array([True, True]), sim)
    np.testing.assert_allclose(got, np.log([1.001 / 4.002, 1.001 / 4.002]), rtol=1e-6)
    got = bernoulli_log_likelihood(0.001, np.array([False, False]), sim)
    np.testing.assert_allclose(got, np.log([3.001 / 4.002] * 2), rtol=1e-6)


# ----------------------------------------------------------------------------- kinematics


def test_kinematics_of_a_straight_constant_speed_track():
    t = np.arange(8, dtype=np.float32)
    x, y = (3.0 * 0.1 * t)[None], (4.0 * 0.1 * t)[None]  # 5 m/s
    speed, accel, ang, ang_acc = kinematic_features(x, y, np.zeros_like(x),
                                                    np.zeros_like(x), 0.1)
    assert np.isnan(speed[0, [0, -1]]).all() and np.isnan(accel[0, [0, 1, -2, -1]]).all()
    np.testing.assert_allclose(speed[0, 1:-1], 5.0, rtol=1e-5)
    np.testing.assert_allclose(accel[0, 2:-2], 0.0, atol=1e-3)
    np.testing.assert_allclose(ang[0, 1:-1], 0.0)


def test_angular_speed_wraps_across_pi():
    heading = np.array([[3.1, -3.1, -3.0, -2.9]], np.float32)
    x = np.zeros_like(heading)
    _, _, ang, _ = kinematic_features(x, x, x, heading, 0.1)
    # From 3.1 to -3.0 is +0.183 rad over two steps, not -6.1.
    np.testing.assert_allclose(ang[0, 1], (2 * math.pi - 6.1) / 2 / 0.1, rtol=1e-4)


def test_kinematic_validity_needs_both_neighbours():
    valid = np.array([[True, True, True, False, True, True, True]])
    speed_valid, accel_valid = kinematic_validity(valid)
    assert speed_valid[0].tolist() == [False, True, False, True, False, True, False]
    # Accelerations use steps i-2, i, i+2: step 2 is valid although step 3 is not.
    assert accel_valid[0].tolist() == [False, False, True, False, True, False, False]


# ----------------------------------------------------------------------------- object distance


def _square(x, y, side=2.0):
    h = side / 2
    return (np.array([x + h, x - h, x - h, x + h]), np.array([y + h, y + h, y - h, y - h]))


def test_box_distance_at_known_separations():
    ax, ay = _square(0, 0)
    assert convex_box_distance(ax, ay, *_square(5, 0), np.empty(8), np.empty(8)) == \
        pytest.approx(3.0)
    assert convex_box_distance(ax, ay, *_square(3, 4), np.empty(8), np.empty(8)) == \
        pytest.approx(math.hypot(1, 2))
    # Overlap of 0.5 m along x: minus the penetration depth.
    assert convex_box_distance(ax, ay, *_square(1.5, 0.2), np.empty(8), np.empty(8)) == \
        pytest.approx(-0.5)


def test_box_distance_kernel_equals_its_twin():
    rng = np.random.default_rng(11)
    scratch = np.empty(8), np.empty(8)
    for _ in range(300):
        a = corners_2d(0.0, 0.0, rng.uniform(-4, 4), rng.uniform(0.5, 6), rng.uniform(0.5, 3))
        b = corners_2d(*rng.uniform(-8, 8, 2), rng.uniform(-4, 4), rng.uniform(0.5, 6),
                       rng.uniform(0.5, 3))
        got = convex_box_distance(a[:, 0].copy(), a[:, 1].copy(), b[:, 0].copy(),
                                  b[:, 1].copy(), *scratch)
        assert got == pytest.approx(polygon_signed_distance(a, b), abs=1e-9)


def _pair(dx, dy, heading2=0.0):
    x = np.array([[[0.0], [dx]]], np.float32)
    y = np.array([[[0.0], [dy]]], np.float32)
    h = np.array([[[0.0], [heading2]]], np.float32)
    size_l, size_w = np.array([4.0, 4.0], np.float32), np.array([2.0, 2.0], np.float32)
    valid = np.ones((1, 2, 1), bool)
    return distance_to_nearest_object(x, y, h, size_l, size_w, valid, np.array([0]))[0, 0, 0]


def test_rounded_boxes_keep_their_flat_sides_and_round_their_corners():
    assert _pair(7.0, 0.0) == pytest.approx(3.0, abs=1e-5)  # nose to tail: 3 m gap
    assert _pair(0.0, 5.0) == pytest.approx(3.0, abs=1e-5)  # side by side
    # Corner to corner: the cores' corners (inset 0.7 m) are farther apart than the boxes'.
    gap = 1.0
    expected = math.sqrt(2) * (1.4 + gap) - 1.4
    assert _pair(4.0 + gap, 2.0 + gap) == pytest.approx(expected, abs=1e-5)
    assert expected > math.sqrt(2) * gap
    assert _pair(3.0, 0.0) < 0  # overlapping by 1 m: collision
    assert _pair(3.0, 0.0) == pytest.approx(-1.0, abs=1e-5)


def test_invalid_partners_are_ignored():
    x = np.array([[[0.0], [5.0], [100.0]]], np.float32)
    zero = np.zeros_like(x)
    sizes = np.full(3, 2.0, np.float32)
    valid = np.array([[[True], [False], [True]]])
    d = distance_to_nearest_object(x, zero, zero, sizes, sizes, valid, np.array([0]))
    assert d[0, 0, 0] == pytest.approx(98.0, abs=1e-4)
    valid[0, 2, 0] = False
    d = distance_to_nearest_object(x, zero, zero, sizes, sizes, valid, np.array([0]))
    assert d[0, 0, 0] == pytest.approx(1e10)


def test_nearest_object_kernel_equals_its_twin():
    rng = np.random.default_rng(3)
    S, N, F = 2, 7, 5
    x = rng.uniform(-12, 12, (S, N, F)).astype(np.float32)
    y = rng.uniform(-12, 12, (S, N, F)).astype(np.float32)
    h = rng.uniform(-np.pi, np.pi, (S, N, F)).astype(np.float32)
    length = rng.uniform(1, 6, N).astype(np.float32)
    width = rng.uniform(0.5, 2.5, N).astype(np.float32)
    valid = rng.random((S, N, F)) > 0.2
    evaluated = np.array([0, 3, 5])
    got = distance_to_nearest_object(x, y, h, length, width, valid, evaluated)
    want = nearest_object_np(x.astype(float), y.astype(float), h.astype(float),
                             length.astype(float), width.astype(float), valid, evaluated)
    np.testing.assert_allclose(got, want, atol=2e-4, rtol=1e-6)
    assert (got < 0).any() and (got > 0).any()


# ----------------------------------------------------------------------------- time to collision


def _ttc(dx, dy=0.0, heading2=0.0, v_ego=10.0, v_other=5.0, other_valid=True):
    x = np.array([[[0.0], [dx]]], np.float32)
    y = np.array([[[0.0], [dy]]], np.float32)
    h = np.array([[[0.0], [heading2]]], np.float32)
    speed = np.array([[[v_ego], [v_other]]], np.float32)
    sizes_l, sizes_w = np.array([4.0, 4.0], np.float32), np.array([2.0, 2.0], np.float32)
    valid = np.array([[[True], [other_valid]]])
    return time_to_collision(x, y, h, speed, sizes_l, sizes_w, valid, np.array([0]))[0, 0, 0]


def test_ttc_of_a_follower():
    # Gap from the ego's front to the leader's back: 20 - 2 - 2 = 16 m; closing at 5 m/s.
    assert _ttc(20.0) == pytest.approx(3.2, rel=1e-6)
    assert _ttc(40.0) == 5.0  # 7.2 s is capped
    assert _ttc(20.0, v_other=12.0) == 5.0  # opening gap
    assert _ttc(-20.0) == 5.0  # the other is behind
    assert _ttc(20.0, dy=2.4) == 5.0  # beside the lane, no lateral overlap
    assert _ttc(20.0, other_valid=False) == 5.0


def test_ttc_heading_rules():
    assert _ttc(20.0, heading2=math.radians(60)) < 5.0  # within 75 deg, large overlap
    assert _ttc(20.0, heading2=math.radians(80)) == 5.0
    # A lateral overlap under 0.5 m (0.17 m, 0.22 m here) needs alignment within 10 deg.
    assert _ttc(20.0, dy=2.0, heading2=math.radians(5)) < 5.0
    assert _ttc(20.0, dy=2.4, heading2=math.radians(20)) == 5.0
    assert _ttc(20.0, dy=1.5, heading2=math.radians(20)) < 5.0  # overlap 1.1 m


# ----------------------------------------------------------------------------- road edges


def _edge(points):
    return np.asarray(points, np.float32)


def test_distance_to_a_straight_road_edge():
    # Oriented +x: the road is on the left (port) side, y > 0.
    edges = road_edge_index([_edge([[-50, 0, 0], [50, 0, 0]])])
    pts = np.array([[0, 5, 0], [0, -3, 0], [10, 0.5, 0]], np.float32)
    np.testing.assert_allclose(signed_distance_to_road_edges(pts, edges), [-5, 3, -0.5],
                               atol=1e-5)


def test_a_car_drifting_across_a_road_edge_goes_off_road():
    edges = road_edge_index([_edge([[-50, 0, 0], [150, 0, 0]])])  # road for y > 0
    t = np.arange(40, dtype=np.float32)
    y = 3.0 - 0.1 * t  # from 3 m inside to 0.9 m beyond the edge
    corners = box_corners(2.0 * t, y, 0.0, 4.0, 2.0, 1.5, 0.0)
    d = distance_to_road_edge(corners, np.ones(40, bool), edges)
    # The most off-road corner is 1 m (half the width) below the centre.
    np.testing.assert_allclose(d, 1.0 - y, atol=1e-5)
    off = d > 0
    assert not off[:20].any() and off[21:].all()
    assert distance_to_road_edge(corners, np.zeros(40, bool), edges)[0] == -1e10


def test_sign_at_polyline_corners_follows_convexity():
    # A left-turning corner (convex road side is the inside of the turn).
    edges = [_edge([[0, 0, 0], [10, 0, 0], [10, 10, 0]])]
    index = road_edge_index(edges)
    pts = np.array([[12, -2, 0], [8, 2, 0], [11, 5, 0], [5, -1, 0]], np.float32)
    got = signed_distance_to_road_edges(pts, index)
    np.testing.assert_allclose(got, road_edge_distance_np(pts.astype(float), edges), atol=1e-5)
    assert got[0] == pytest.approx(math.hypot(2, 2), abs=1e-5) and got[1] < 0


def test_z_stretch_picks_the_edge_at_the_right_level():
    ground = _edge([[-50, 0, 0], [50, 0, 0]])  # road for y > 0
    bridge = _edge([[50, 3, 8], [-50, 3, 8]])  # road for y < 3, 8 m up
    index = road_edge_index([ground, bridge])
    low = np.array([[0, 2.5, 0]], np.float32)  # on the ground road, 0.5 m below the bridge edge
    high = np.array([[0, 2.5, 8]], np.float32)
    assert signed_distance_to_road_edges(low, index)[0] == pytest.approx(-2.5, abs=1e-5)
    assert signed_distance_to_road_edges(high, index)[0] == pytest.approx(-0.5, abs=1e-5)


def test_road_edge_kernel_equals_its_twin():
    rng = np.random.default_rng(5)
    edges = []
    for n in (2, 5, 9, 14):
        centre = rng.uniform(-60, 60, 2)
        angles = np.sort(rng.uniform(0, 2 * np.pi, n))
        ring = np.stack([centre[0] + 25 * np.cos(angles), centre[1] + 25 * np.sin(angles),
                         rng.uniform(-1, 1, n)], axis=1)
        edges.append(ring.astype(np.float32))
    closed = edges[2].copy()
    closed[-1] = closed[0]
    edges += [closed, np.concatenate([edges[3][:-1], edges[3][:1]])]  # cyclic, longest
    pts = np.concatenate([rng.uniform(-120, 120, (300, 2)), rng.uniform(-2, 2, (300, 1))],
                         axis=1).astype(np.float32)
    pts = np.concatenate([pts, np.array([[5000.0, -4000.0, 0.0]], np.float32)])  # off the grid
    got = signed_distance_to_road_edges(pts, road_edge_index(edges))
    want = road_edge_distance_np(pts.astype(float), edges)
    np.testing.assert_allclose(got, want, atol=1e-4)


def test_no_road_edges_is_a_clear_error():
    scene = make_scene(np.zeros((1, 91)), np.zeros((1, 91)))
    with pytest.raises(RealismError, match="no road edges"):
        SceneMaps(scene)


# ----------------------------------------------------------------------------- traffic lights


def _light_scene(state: SignalState, speed=10.0):
    t = np.arange(91)
    x = (30.5 + speed * 0.1 * (t - 10))[None]  # passes x = 50 between steps 29 and 30
    lane = np.stack([np.linspace(0, 100, 11), np.zeros(11), np.zeros(11)], axis=1)
    edge = [[-10, -5, 0], [200, -5, 0]]
    lights = (np.array([1000]), np.full((1, 91), state, np.int8), np.array([[50.0, 0.0, 0.0]]))
    return make_scene(x, np.zeros((1, 91)), roads=[
        (RoadType.LANE, LaneSubtype.SURFACE_STREET, lane), (RoadType.ROAD_EDGE, 0, edge)],
        lights=lights)


def _violations(scene):
    maps = SceneMaps(scene)
    c = scene.current_time_index
    return traffic_light_violation(scene.x[:, c:], scene.y[:, c:], scene.valid[:, c:],
                                   np.arange(c, 91), maps.lanes, maps.signals)


def test_landing_exactly_on_the_stop_point_is_not_a_crossing():
    scene = _light_scene(SignalState.STOP)
    scene.x[0] -= 0.5  # now at x = 50 exactly at step 30: neither behind nor ahead there
    assert not _violations(scene).any()


def test_running_a_red_light():
    got = _violations(_light_scene(SignalState.STOP))
    assert got.shape == (1, 80)
    # Flagged at step 30, the first step past the stop point (future index 30 - 11).
    assert np.flatnonzero(got[0]).tolist() == [19]
    assert _violations(_light_scene(SignalState.ARROW_STOP)).any()
    assert not _violations(_light_scene(SignalState.GO)).any()
    assert not _violations(_light_scene(SignalState.STOP, speed=0.5)).any()


def test_traffic_light_likelihood_in_the_metric():
    scene = _light_scene(SignalState.STOP)
    stopped = {k: v.copy() for k, v in constant_velocity_rollouts(scene, 4).items()}
    stopped["x"][:] = scene.x[0, 10]
    result = realism_metrics(scene, **stopped)
    # The log runs the light, no rollout does: p = 0.001 / 4.002.
    assert result.traffic_light_violation_likelihood == pytest.approx(0.001 / 4.002, rel=1e-4)
    assert result.simulated_traffic_light_violation_rate == 0.0
    log = {k: np.repeat(getattr(scene, k)[None, :, 11:], 4, axis=0)
           for k in ("x", "y", "z", "heading")}
    replay = realism_metrics(scene, **log)
    assert replay.simulated_traffic_light_violation_rate == 1.0
    assert replay.traffic_light_violation_likelihood == pytest.approx(4.001 / 4.002, rel=1e-6)


def test_nearest_lane_kernel_equals_its_twin():
    rng = np.random.default_rng(9)
    lanes = [np.concatenate([np.cumsum(rng.normal(0, 5, (n, 2)), axis=0) + rng.uniform(-50, 50, 2),
                             np.zeros((n, 1))], axis=1).astype(np.float32) for n in (2, 6, 11)]
    index = lane_index(lanes, np.array([7, 8, 9]))
    pts = rng.uniform(-80, 80, (400, 2)).astype(np.float32)
    got = nearest_lane_segment(pts, index)
    want = nearest_lane_segment_np(pts.astype(float), index.start, index.end)
    assert (got == want).all()


# ----------------------------------------------------------------------------- whole metric


def _road_scene():
    """Three cars on a 20 m wide road along +x: the SDC (0) and a follower to predict (2)."""
    t = np.arange(91)
    x = np.stack([10 + 1.0 * t, 40 + 0.8 * t, -5 + 1.0 * t])
    y = np.stack([np.zeros(91), np.full(91, 4.0), np.zeros(91)])
    valid = np.ones((3, 91), bool)
    valid[1, 60:] = False
    edges = [(RoadType.ROAD_EDGE, 1, [[-100, -10, 0], [300, -10, 0]]),
             (RoadType.ROAD_EDGE, 1, [[300, 10, 0], [-100, 10, 0]])]
    return make_scene(x, y, valid=valid, roads=edges, sdc=0, tracks_to_predict=[2])


def _replay(scene, n=8):
    return {k: np.repeat(getattr(scene, k)[None, :, 11:], n, axis=0)
            for k in ("x", "y", "z", "heading")}


def test_log_replay_is_realistic_and_off_road_rollouts_are_not():
    scene = _road_scene()
    replay = realism_metrics(scene, **_replay(scene))
    assert replay.average_displacement_error == 0.0
    assert replay.min_average_displacement_error == 0.0
    assert replay.simulated_collision_rate == 0.0 and replay.simulated_offroad_rate == 0.0
    assert replay.offroad_indication_likelihood == pytest.approx(8.001 / 8.002, rel=1e-6)
    off = _replay(scene)
    off["y"][:, 2] = -15.0  # the evaluated follower drives beyond the right edge
    bad = realism_metrics(scene, **off)
    assert bad.simulated_offroad_rate == 0.5  # 1 of 2 evaluated objects, every rollout
    assert bad.offroad_indication_likelihood < 0.05
    assert bad.metametric < replay.metametric
    weights = {n: CONFIG_2025.feature(n).weight for n in FEATURE_NAMES}
    assert bad.metametric == pytest.approx(
        sum(w * getattr(bad, f"{n}_likelihood") for n, w in weights.items()), abs=1e-6)


def test_ade_counts_history_steps_with_zero_error():
    scene = _road_scene()
    shifted = _replay(scene, 2)
    shifted["x"][0] += 1.0
    result = realism_metrics(scene, **shifted)
    # 80 of 91 valid steps are off by 1 m in rollout 0, none in rollout 1 (SDC and follower).
    assert result.average_displacement_error == pytest.approx(80 / 91 / 2, rel=1e-5)
    assert result.min_average_displacement_error == 0.0


def test_agents_invalid_at_the_current_step_are_ignored():
    scene = _road_scene()
    scene.valid[1, 10] = False
    rollouts = _replay(scene, 3)
    rollouts["x"][:, 1] = np.nan  # not a sim agent: its rows are never read
    result = realism_metrics(scene, **rollouts)
    assert result.num_sim_agents == 2 and result.num_evaluated == 2


def test_malformed_rollouts_are_refused():
    scene = _road_scene()
    good = _replay(scene, 2)
    with pytest.raises(RealismError, match=r"shape \[R, 3, 80\]"):
        realism_metrics(scene, **{k: v[:, :, :79] for k, v in good.items()})
    bad = {k: v.copy() for k, v in good.items()}
    bad["heading"][1, 0, 5] = np.inf
    with pytest.raises(RealismError, match="non-finite rollout values in heading"):
        realism_metrics(scene, **bad)
    lonely = make_scene(np.zeros((1, 91)), np.zeros((1, 91)), sdc=-1,
                        roads=[(RoadType.ROAD_EDGE, 1, [[0, 0, 0], [1, 0, 0]])])
    with pytest.raises(RealismError, match="no SDC and no tracks_to_predict"):
        realism_metrics(lonely, **_replay(lonely, 1))
