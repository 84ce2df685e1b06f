"""WOSAC sim-agents realism: a numpy port of the official likelihood metric (configs 2024, 2025).

The Waymo Open Sim Agents Challenge scores R rollouts (32 in the challenge) of every *sim agent*
(each object valid at `current_time_index`) over the future steps (80 at 10 Hz) by how likely
the logged future is under the rollouts' feature distributions. This module reproduces the
official waymo-open-dataset 1.6.x metric numerically, without TensorFlow:

- Features are computed on the log history (steps 0..current) followed by the simulated (or
  logged) future, then sliced to the future steps. Kinematics use central differences (NaN pads
  at both ends); interactions use every sim agent; only the evaluated objects (the SDC plus
  `tracks_to_predict`, sorted by track id) are scored.
- Estimators: a histogram per evaluated object pooling every rollout and future step (NaN and
  log-invalid steps included, as officially), additive smoothing, log-probability of the bin of
  each logged value, averaged over the log-valid steps and exponentiated. Collision, off-road and
  traffic-light violation are per-object "any over log-valid steps" Bernoulli features.
- Element-wise arithmetic is float32 in the official order of operations, so values land in the
  same histogram bins; geometric searches run in numba kernels (float64 inside) with uniform
  grids over road segments so one scene x 32 rollouts takes well under a second.

Units: metres, radians, seconds. Shapes: S samples (the log plus R rollouts), N sim agents,
E evaluated objects, T steps of the scene, F future steps. Known difference from the official
code: the `Scenario` keeps one stop point per traffic-light lane, where the official code reads
the stop point of every step (they agree whenever a lane is reported at consecutive steps).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.data.scenario import LaneSubtype, RoadType, Scenario
from sim.data.stand_in import fully_valid_vehicles
from sim.realism.config import (
    BUCKETS,
    CONFIG_2025,
    F32,
    FEATURE_NAMES,
    VEHICLE_TYPE,
    RealismConfig,
    RealismError,
    RealismResult,
)
from sim.realism.estimators import bernoulli_log_likelihood, histogram_log_likelihood, masked_mean
from sim.realism.interaction import box_corners, distance_to_nearest_object, time_to_collision
from sim.realism.kinematic import kinematic_features, kinematic_validity
from sim.realism.map_features import RoadEdgeIndex, distance_to_road_edge, road_edge_index
from sim.realism.traffic_lights import (
    LaneIndex,
    Signals,
    lane_index,
    lane_signals,
    traffic_light_violation,
)

# ----------------------------------------------------------------------------- scene inputs


@dataclass(frozen=True)
class _Scene:
    """What the metric reads from a `Scenario`, restricted to the N sim agents.

    x, y, z, heading float32 [N, T] raw logged values (invalid steps keep their fill values, as
    the official code reads them); valid bool [N, T]; length, width, height float32 [N] (box at
    the current step for WOSAC scenes); is_vehicle bool [N]; evaluated int64 [E] positions among
    the sim agents, ordered by track id; sim_agents int64 [N] agent indices in the `Scenario`.
    """

    scenario_id: str
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    heading: np.ndarray
    valid: np.ndarray
    length: np.ndarray
    width: np.ndarray
    height: np.ndarray
    is_vehicle: np.ndarray
    evaluated: np.ndarray
    sim_agents: np.ndarray
    current: int
    dt_s: float


def sim_agent_indices(scenario: Scenario) -> np.ndarray:
    """Agent indices [N] of the sim agents: every agent valid at `current_time_index`."""
    return np.flatnonzero(scenario.valid[:, scenario.current_time_index])


def evaluated_agent_indices(scenario: Scenario) -> np.ndarray:
    """Agent indices [E] of the evaluated objects, sorted by track id: SDC + tracks_to_predict;
    in a scene whose SDC is a stand-in ego (`sim.data.stand_in`), which has no
    tracks_to_predict of its own, also every vehicle valid over the whole window."""
    chosen = set(int(i) for i in scenario.tracks_to_predict)
    if scenario.sdc_index >= 0:
        chosen.add(int(scenario.sdc_index))
    if scenario.sdc_source == "stand-in":
        chosen.update(int(i) for i in fully_valid_vehicles(scenario))
    return np.array(sorted(chosen, key=lambda a: int(scenario.agent_id[a])), np.int64)


def _scene_inputs(scenario: Scenario) -> _Scene:
    sim = sim_agent_indices(scenario)
    evaluated = evaluated_agent_indices(scenario)
    if evaluated.size == 0:
        raise RealismError(f"scenario {scenario.scenario_id!r}: no SDC and no tracks_to_predict "
                           "to evaluate")
    position = {int(a): i for i, a in enumerate(sim)}
    missing = [int(scenario.agent_id[a]) for a in evaluated if int(a) not in position]
    if missing:
        raise RealismError(f"scenario {scenario.scenario_id!r}: evaluated objects {missing} are "
                           f"not valid at step {scenario.current_time_index}")
    if scenario.current_time_index < 1 or scenario.num_steps - scenario.current_time_index < 3:
        raise RealismError(f"scenario {scenario.scenario_id!r}: needs history and >= 2 future "
                           f"steps, has {scenario.num_steps} steps with current index "
                           f"{scenario.current_time_index}")

    def take(a: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(a[sim])

    return _Scene(
        scenario_id=scenario.scenario_id,
        x=take(scenario.x), y=take(scenario.y), z=take(scenario.z),
        heading=take(scenario.heading), valid=take(scenario.valid),
        length=take(scenario.length).astype(F32), width=take(scenario.width).astype(F32),
        height=take(scenario.height).astype(F32),
        is_vehicle=take(scenario.agent_type) == VEHICLE_TYPE,
        evaluated=np.array([position[int(a)] for a in evaluated], np.int64),
        sim_agents=sim, current=int(scenario.current_time_index), dt_s=float(scenario.dt_s),
    )


# ----------------------------------------------------------------------------- entry points


@dataclass(frozen=True)
class _Features:
    """Per-sample features of the evaluated objects over the future steps, [S, E, F]."""

    speed: np.ndarray
    accel: np.ndarray
    ang_speed: np.ndarray
    ang_accel: np.ndarray
    object_distance: np.ndarray
    ttc: np.ndarray
    edge_distance: np.ndarray
    red_light: np.ndarray
    ade: np.ndarray  # [S, E]


def _check_rollouts(scene_id: str, arrays: dict[str, np.ndarray], agents: int, future: int):
    shape = arrays["x"].shape
    if len(shape) != 3 or shape[1:] != (agents, future) or shape[0] < 1:
        raise RealismError(f"scenario {scene_id!r}: rollouts must have shape [R, {agents}, "
                           f"{future}] (rollouts, scenario agents, future steps), got {shape}")
    for name, a in arrays.items():
        if a.shape != shape:
            raise RealismError(f"scenario {scene_id!r}: rollout {name} has shape {a.shape}, "
                               f"x has {shape}")


def _samples(scene: _Scene, future: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Full trajectories [S, N, T]: sample 0 is the log, then the rollouts after the history."""
    c = scene.current
    out = {}
    for name in ("x", "y", "z", "heading"):
        log = getattr(scene, name)
        sims = np.concatenate(
            [np.broadcast_to(log[:, : c + 1], future[name].shape[:2] + (c + 1,)), future[name]],
            axis=2)
        out[name] = np.concatenate([log[None], sims]).astype(F32)
    valid_sim = np.concatenate([scene.valid[:, : c + 1],
                                np.ones((scene.valid.shape[0], scene.valid.shape[1] - c - 1),
                                        bool)], axis=1)
    out["valid"] = np.concatenate([scene.valid[None],
                                   np.broadcast_to(valid_sim, future["x"].shape[:1]
                                                   + valid_sim.shape)])
    return out


def _features(scene: _Scene, traj: dict[str, np.ndarray], edges: RoadEdgeIndex,
              lanes: LaneIndex | None, signals: Signals | None) -> _Features:
    ev, c = scene.evaluated, scene.current
    fut = slice(c + 1, None)
    x, y, z, h, valid = traj["x"], traj["y"], traj["z"], traj["heading"], traj["valid"]
    kin = kinematic_features(x[:, ev], y[:, ev], z[:, ev], h[:, ev], scene.dt_s)
    planar_speed = kinematic_features(x, y, np.zeros_like(x), h, scene.dt_s)[0]
    xf, yf, hf, vf = (a[:, :, fut] for a in (x, y, h, valid))
    corners = box_corners(xf[:, ev], yf[:, ev], z[:, ev, fut], scene.length[ev, None],
                          scene.width[ev, None], scene.height[ev, None], hf[:, ev])
    steps = np.arange(c, x.shape[2])
    return _Features(
        *(k[:, :, fut] for k in kin),
        object_distance=distance_to_nearest_object(
            xf, yf, hf, scene.length, scene.width, vf, ev),
        ttc=time_to_collision(xf, yf, hf, planar_speed[:, :, fut], scene.length, scene.width,
                              vf, ev),
        edge_distance=distance_to_road_edge(corners, vf[:, ev], edges),
        red_light=traffic_light_violation(x[:, ev, c:], y[:, ev, c:], valid[:, ev, c:], steps,
                                          lanes, signals),
        ade=_ade(x[:, ev], y[:, ev], z[:, ev], scene.x[ev], scene.y[ev], scene.z[ev],
                 scene.valid[ev]),
    )


def _ade(x, y, z, log_x, log_y, log_z, log_valid) -> np.ndarray:
    """Mean 3D displacement (m) over log-valid steps of the whole scene, [S, E]."""
    err = np.sqrt((x - log_x) ** 2 + (y - log_y) ** 2 + (z - log_z) ** 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        return (np.where(log_valid, err, F32(0)).sum(axis=-1, dtype=F32)
                / log_valid.sum(axis=-1).astype(F32))


def _likelihoods(config: RealismConfig, f: _Features, log_valid: np.ndarray,
                 is_vehicle: np.ndarray) -> dict[str, float]:
    """The ten likelihoods plus the simulated rates; log_valid [E, F], is_vehicle [E]."""
    speed_valid, accel_valid = kinematic_validity(log_valid)
    vehicle_valid = log_valid & is_vehicle[:, None]

    def hist(name: str, values: np.ndarray, mask: np.ndarray) -> float:
        ll = histogram_log_likelihood(config.feature(name).histogram, values[0], values[1:])
        return float(np.exp(F32(masked_mean(ll, mask))))

    def flag(name: str, per_step: np.ndarray, mask: np.ndarray) -> tuple[float, np.ndarray]:
        any_flag = (per_step & mask).any(axis=-1)
        ll = bernoulli_log_likelihood(config.feature(name).bernoulli_pseudocount, any_flag[0],
                                      any_flag[1:])
        return float(np.exp(np.mean(ll, dtype=F32))), any_flag[1:]

    collision, sim_collision = flag("collision_indication", f.object_distance < 0, log_valid)
    offroad, sim_offroad = flag("offroad_indication", f.edge_distance > 0, log_valid)
    red_light, _ = flag("traffic_light_violation", f.red_light, vehicle_valid)
    return {
        "linear_speed_likelihood": hist("linear_speed", f.speed, speed_valid),
        "linear_acceleration_likelihood": hist("linear_acceleration", f.accel, accel_valid),
        "angular_speed_likelihood": hist("angular_speed", f.ang_speed, speed_valid),
        "angular_acceleration_likelihood": hist("angular_acceleration", f.ang_accel,
                                                accel_valid),
        "distance_to_nearest_object_likelihood": hist("distance_to_nearest_object",
                                                      f.object_distance, log_valid),
        "collision_indication_likelihood": collision,
        "time_to_collision_likelihood": hist("time_to_collision", f.ttc, vehicle_valid),
        "distance_to_road_edge_likelihood": hist("distance_to_road_edge", f.edge_distance,
                                                 log_valid),
        "offroad_indication_likelihood": offroad,
        "traffic_light_violation_likelihood": red_light,
        "simulated_collision_rate": float(sim_collision.mean()),
        "simulated_offroad_rate": float(sim_offroad.mean()),
        "simulated_traffic_light_violation_rate": float(
            (f.red_light[1:] & log_valid).any(axis=-1).mean()),
    }


def _weighted(config: RealismConfig, scores: dict[str, float], names) -> float:
    # Officially a Python sum of float32 proto fields, stored back as float32.
    total = sum(float(F32(config.feature(n).weight)) * float(F32(scores[f"{n}_likelihood"]))
                for n in names)
    return float(F32(total))


def _bucket(config: RealismConfig, scores: dict[str, float], names) -> float:
    total = sum(config.feature(n).weight for n in names)
    return _weighted(config, scores, names) / total if total > 0 else float("nan")


class SceneMaps:
    """Road-edge and lane indexes of one scenario, built once and reused across calls."""

    def __init__(self, scenario: Scenario) -> None:
        edges = [scenario.polyline(r) for r in np.flatnonzero(
            scenario.road_type == RoadType.ROAD_EDGE)]
        try:
            self.edges = road_edge_index(edges)
        except RealismError as exc:
            raise RealismError(f"scenario {scenario.scenario_id!r}: {exc}") from None
        lanes = np.flatnonzero((scenario.road_type == RoadType.LANE)
                               & (scenario.road_subtype == LaneSubtype.SURFACE_STREET))
        self.lanes = lane_index([scenario.polyline(r) for r in lanes], scenario.road_id[lanes])
        self.signals = lane_signals(scenario, self.lanes) if self.lanes is not None else None


def realism_metrics(scenario: Scenario, x: np.ndarray, y: np.ndarray, z: np.ndarray,
                    heading: np.ndarray, config: RealismConfig = CONFIG_2025,
                    maps: SceneMaps | None = None) -> RealismResult:
    """Score rollouts of one scenario with the WOSAC realism metric.

    x, y, z (m) and heading (rad): float [R, A, F] for the scenario's A agents over the F future
    steps after `current_time_index` (80 for WOMD). Only sim agents (valid at the current step)
    are read; rows of other agents are ignored and may hold anything. Box sizes are the
    scenario's per-agent sizes. `maps` (from `SceneMaps(scenario)`) may be passed to reuse the
    road indexes across calls.
    """
    scene = _scene_inputs(scenario)
    future_steps = scenario.num_steps - scenario.current_time_index - 1
    arrays = {"x": x, "y": y, "z": z, "heading": heading}
    arrays = {k: np.asarray(v) for k, v in arrays.items()}
    _check_rollouts(scenario.scenario_id, arrays, scenario.num_agents, future_steps)
    future = {k: v[:, scene.sim_agents].astype(F32) for k, v in arrays.items()}
    bad = [k for k, v in future.items() if not np.isfinite(v).all()]
    if bad:
        raise RealismError(f"scenario {scenario.scenario_id!r}: non-finite rollout values in "
                           f"{', '.join(bad)} of sim agents")
    maps = maps or SceneMaps(scenario)
    traj = _samples(scene, future)
    feats = _features(scene, traj, maps.edges, maps.lanes, maps.signals)
    log_valid = scene.valid[scene.evaluated, scene.current + 1:]
    scores = _likelihoods(config, feats, log_valid, scene.is_vehicle[scene.evaluated])
    ade = feats.ade[1:]
    return RealismResult(
        scenario_id=scenario.scenario_id,
        metametric=_weighted(config, scores, FEATURE_NAMES),
        average_displacement_error=float(np.mean(ade, dtype=F32)),
        min_average_displacement_error=float(np.min(np.mean(ade, axis=1, dtype=F32))),
        **scores,
        kinematic_metrics=_bucket(config, scores, BUCKETS["kinematic"]),
        interactive_metrics=_bucket(config, scores, BUCKETS["interactive"]),
        map_based_metrics=_bucket(config, scores, BUCKETS["map_based"]),
        num_rollouts=int(x.shape[0]),
        num_sim_agents=int(scene.sim_agents.size),
        num_evaluated=int(scene.evaluated.size),
    )


def constant_velocity_rollouts(scenario: Scenario, n_rollouts: int = 32, noise_m: float = 0.0,
                               seed: int = 0) -> dict[str, np.ndarray]:
    """A baseline: every agent keeps its velocity and heading from the current step.

    Returns x, y, z (m), heading (rad) float32 [R, A, F]; `noise_m` adds Gaussian position noise
    per step so rollouts differ.
    """
    c = scenario.current_time_index
    steps = np.arange(1, scenario.num_steps - c, dtype=np.float64) * scenario.dt_s
    rng = np.random.default_rng(seed)
    shape = (n_rollouts, scenario.num_agents, steps.size)

    def advance(p: np.ndarray, v: np.ndarray) -> np.ndarray:
        line = p[:, c, None] + v[:, c, None] * steps
        return (line + rng.normal(0.0, noise_m, shape) if noise_m else
                np.broadcast_to(line, shape)).astype(F32)

    return {
        "x": advance(scenario.x, scenario.vx), "y": advance(scenario.y, scenario.vy),
        "z": np.broadcast_to(scenario.z[:, c, None], shape).astype(F32),
        "heading": np.broadcast_to(scenario.heading[:, c, None], shape).astype(F32),
    }
