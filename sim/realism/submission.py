"""WOSAC submissions: read and validate `SimAgentsChallengeSubmission` files, write our own.

A submission holds, per scenario, a `ScenarioRollouts` of R joint scenes (32 in the challenge);
each joint scene has one `SimulatedTrajectory` per sim agent (every object valid at the current
step, index 10) with 80 future steps of center x, y, z (m) and heading (rad). The schema is
carried in `sim/data/protos/sim_agents_submission.proto` (wire-compatible with the official one).

Scenes for the metric come from WOMD TFRecords through `wosac_scenario`, which keeps every track
(also `TYPE_OTHER`, simulated in WOSAC) and the box size logged at the current step (the official
convention); or from a scenario store, whose per-agent median sizes and vehicle / pedestrian /
cyclist tracks make the numbers close to, but not exactly, the official ones.

Every malformed input raises `SubmissionError` with a one-line message naming the scenario.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
from google.protobuf.message import DecodeError

from sim.data.protos import scenario_pb2
from sim.data.protos import sim_agents_submission_pb2 as pb
from sim.data.scenario import Scenario
from sim.data.store import ScenarioStore
from sim.data.tfrecord import starts_like_tfrecord
from sim.data.womd import read_womd_protos, scenario_from_proto
from sim.errors import SpicedError
from sim.files import atomic_path
from sim.realism import CONFIG_2025, RealismConfig, RealismResult, SceneMaps, realism_metrics
from sim.realism.metric import evaluated_agent_indices

N_ROLLOUTS = 32


class SubmissionError(SpicedError):
    """A submission file is unreadable or does not fit its scenario (ids, steps, NaN, counts)."""


# ----------------------------------------------------------------------------- scenes


def wosac_scenario(proto: scenario_pb2.Scenario) -> Scenario:
    """A `Scenario` for the realism metric from a parsed WOMD message (not for `validate()`).

    Keeps every track, and sets each agent's box to the one logged at `current_time_index`,
    which is what the official metric uses for the simulated future.
    """
    scenario = scenario_from_proto(proto, keep_all_tracks=True)
    current = scenario.current_time_index
    boxes = np.array([[t.states[current].length, t.states[current].width,
                       t.states[current].height] for t in proto.tracks],
                     np.float32).reshape(-1, 3)
    return dataclasses.replace(scenario, length=boxes[:, 0].copy(), width=boxes[:, 1].copy(),
                               height=boxes[:, 2].copy())


def load_scenarios(path: str | Path, ids: Sequence[str] | None = None) -> dict[str, Scenario]:
    """Scenes by id from a WOMD TFRecord file (exact WOSAC inputs) or a scenario store directory.

    `ids` restricts what is loaded (a store reads only those rows); missing ids are not an error
    here, the caller reports them.
    """
    path = Path(path)
    if not path.exists():
        raise SubmissionError(f"scenarios {path} do not exist")
    if path.is_dir():
        store = ScenarioStore(path)
        known = store.ids()
        wanted = [i for i in ids if i in set(known)] if ids is not None else known
        return {s.scenario_id: s for s in store.read(wanted)}
    _check_womd_file(path)
    wanted_set = set(ids) if ids is not None else None
    return {p.scenario_id: wosac_scenario(p) for p in read_womd_protos(path)
            if wanted_set is None or p.scenario_id in wanted_set}


def unsubmitted_scenarios(path: str | Path, submitted: Iterable[str]) -> list[str]:
    """Ids of the scenes of `path` (store or WOMD TFRecord file) that have agents to score but
    that a submission holding `submitted` lacks, in file order (a scene without an SDC or
    tracks_to_predict cannot be scored, so it is never missing). Only the absent scenes are
    converted."""
    path = Path(path)
    given = set(submitted)
    if path.is_dir():
        ids = ScenarioStore(path).ids()
    else:
        _check_womd_file(path)
        ids = [p.scenario_id for p in read_womd_protos(path)]
    absent = [i for i in ids if i not in given]
    scenes = load_scenarios(path, absent) if absent else {}
    return [i for i in absent if evaluated_agent_indices(scenes[i]).size > 0]


def _check_womd_file(path: Path) -> None:
    if not starts_like_tfrecord(path):
        hint = (" (JSON scenes are imported into a store with `spiced data import`)"
                if path.suffix == ".json" else "")
        raise SubmissionError(f"scenarios {path} is neither a WOMD TFRecord file nor a "
                              f"scenario store directory{hint}")


def first_scenario(path: str | Path) -> Scenario:
    """The first scene of a WOMD TFRecord file or scenario store (reads only that one)."""
    path = Path(path)
    if path.is_dir():
        ids = ScenarioStore(path).ids()[:1]
    else:
        _check_womd_file(path)
        ids = [next(iter(read_womd_protos(path)), scenario_pb2.Scenario()).scenario_id]
    scenes = load_scenarios(path, ids)
    if not scenes:
        raise SubmissionError(f"{path} holds no scenario")
    return next(iter(scenes.values()))


# ----------------------------------------------------------------------------- reading


def read_submission(path: str | Path) -> pb.SimAgentsChallengeSubmission:
    """Parse a `SimAgentsChallengeSubmission` binproto; refuse empty or undecodable files."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SubmissionError(f"cannot read submission {path} ({exc.strerror})") from None
    try:
        submission = pb.SimAgentsChallengeSubmission.FromString(data)
    except DecodeError as exc:
        raise SubmissionError(f"{path}: not a SimAgentsChallengeSubmission ({exc})") from None
    if not submission.scenario_rollouts:
        raise SubmissionError(f"{path}: the submission has no scenario_rollouts")
    if submission.submission_type != pb.SimAgentsChallengeSubmission.SIM_AGENTS_SUBMISSION:
        # Its scalar fields are serialised after every scenario_rollouts entry: a file cut at
        # an entry's boundary parses, with fewer scenes and no submission_type.
        raise SubmissionError(f"{path}: the submission ends after "
                              f"{len(submission.scenario_rollouts)} scenario rollouts without "
                              f"its submission_type (the file is cut, or is not a WOSAC "
                              f"sim-agents submission)")
    seen: set[str] = set()
    for rollouts in submission.scenario_rollouts:
        if not rollouts.scenario_id:
            raise SubmissionError(f"{path}: a ScenarioRollouts has no scenario_id")
        if rollouts.scenario_id in seen:
            raise SubmissionError(f"{path}: scenario {rollouts.scenario_id!r} appears twice")
        seen.add(rollouts.scenario_id)
    return submission


def _sim_agents(scenario: Scenario) -> np.ndarray:
    return np.flatnonzero(scenario.valid[:, scenario.current_time_index])


def _fail(scenario_id: str, message: str) -> SubmissionError:
    return SubmissionError(f"scenario {scenario_id!r}: {message}")


def rollout_arrays(rollouts: pb.ScenarioRollouts, scenario: Scenario,
                   expected_rollouts: int | None = N_ROLLOUTS) -> dict[str, np.ndarray]:
    """Validate a `ScenarioRollouts` against its scene; return x, y, z, heading [R, A, F].

    A is the scene's agent count and F its future steps; rows of agents that are not sim agents
    are zero. Every joint scene must hold each sim agent exactly once (no other object), every
    field F finite values, and there must be `expected_rollouts` joint scenes (any number >= 1
    when None).
    """
    sid = scenario.scenario_id
    if rollouts.scenario_id != sid:
        raise _fail(sid, f"rollouts are for scenario {rollouts.scenario_id!r}")
    count = len(rollouts.joint_scenes)
    if count == 0 or (expected_rollouts is not None and count != expected_rollouts):
        wanted = expected_rollouts if expected_rollouts is not None else ">= 1"
        raise _fail(sid, f"{count} joint scenes, expected {wanted}")
    steps = scenario.num_steps - scenario.current_time_index - 1
    sim = _sim_agents(scenario)
    row = {int(scenario.agent_id[a]): int(a) for a in sim}
    out = {k: np.zeros((count, scenario.num_agents, steps), np.float32)
           for k in ("x", "y", "z", "heading")}
    for r, scene in enumerate(rollouts.joint_scenes):
        _fill_joint_scene(scene, r, row, steps, sid, out)
    return out


def _fill_joint_scene(scene: pb.JointScene, r: int, row: dict[int, int], steps: int, sid: str,
                      out: dict[str, np.ndarray]) -> None:
    ids = [t.object_id for t in scene.simulated_trajectories]
    unknown = sorted(set(ids) - set(row))
    missing = sorted(set(row) - set(ids))
    repeated = sorted(i for i, n in Counter(ids).items() if n > 1)
    for what, bad in (("are not sim agents of the scene", unknown), ("are missing", missing),
                      ("appear more than once", repeated)):
        if bad:
            raise _fail(sid, f"joint scene {r}: object ids {_short(bad)} {what}")
    for trajectory in scene.simulated_trajectories:
        for name, field in (("x", "center_x"), ("y", "center_y"), ("z", "center_z"),
                            ("heading", "heading")):
            values = np.asarray(getattr(trajectory, field), np.float32)
            if values.size != steps:
                raise _fail(sid, f"joint scene {r}: object {trajectory.object_id} has "
                                 f"{values.size} {field} steps, expected {steps}")
            if not np.isfinite(values).all():
                raise _fail(sid, f"joint scene {r}: object {trajectory.object_id} has "
                                 f"non-finite {field}")
            out[name][r, row[trajectory.object_id]] = values


def _short(ids: list[int], limit: int = 8) -> str:
    shown = ", ".join(str(i) for i in ids[:limit])
    return f"[{shown}{', ...' if len(ids) > limit else ''}]"


# ----------------------------------------------------------------------------- writing


def scenario_rollouts(scenario: Scenario, x: np.ndarray, y: np.ndarray, z: np.ndarray,
                      heading: np.ndarray) -> pb.ScenarioRollouts:
    """A `ScenarioRollouts` from our rollouts: x, y, z (m), heading (rad) [R, A, F].

    Arrays cover the scene's A agents over the F future steps; only sim agents are written.
    """
    arrays = {"x": x, "y": y, "z": z, "heading": heading}
    steps = scenario.num_steps - scenario.current_time_index - 1
    for name, a in arrays.items():
        a = np.asarray(a)
        if a.ndim != 3 or a.shape[1:] != (scenario.num_agents, steps):
            raise _fail(scenario.scenario_id, f"{name} has shape {a.shape}, expected "
                                              f"[R, {scenario.num_agents}, {steps}]")
    sim = _sim_agents(scenario)
    if not all(np.isfinite(np.asarray(a)[:, sim]).all() for a in arrays.values()):
        raise _fail(scenario.scenario_id, "non-finite rollout values of sim agents")
    out = pb.ScenarioRollouts(scenario_id=scenario.scenario_id)
    for r in range(np.asarray(x).shape[0]):
        scene = out.joint_scenes.add()
        for a in sim:
            scene.simulated_trajectories.add(
                object_id=int(scenario.agent_id[a]),
                center_x=np.asarray(x[r, a], np.float32).tolist(),
                center_y=np.asarray(y[r, a], np.float32).tolist(),
                center_z=np.asarray(z[r, a], np.float32).tolist(),
                heading=np.asarray(heading[r, a], np.float32).tolist(),
            )
    return out


def write_submission(path: str | Path, rollouts: Iterable[pb.ScenarioRollouts], *,
                     method_name: str, account_name: str = "", description: str = "",
                     authors: Sequence[str] = (), affiliation: str = "",
                     num_model_parameters: str = "") -> Path:
    """Write a `SimAgentsChallengeSubmission` binproto atomically (temporary name, then rename)."""
    submission = pb.SimAgentsChallengeSubmission(
        scenario_rollouts=list(rollouts),
        submission_type=pb.SimAgentsChallengeSubmission.SIM_AGENTS_SUBMISSION,
        unique_method_name=method_name, account_name=account_name, description=description,
        authors=list(authors), affiliation=affiliation,
        num_model_parameters=num_model_parameters,
        uses_lidar_data=False, uses_camera_data=False, uses_public_model_pretraining=False,
        acknowledge_complies_with_closed_loop_requirement=True,
    )
    path = Path(path)
    try:
        with atomic_path(path) as tmp:
            tmp.write_bytes(submission.SerializeToString())
    except OSError as exc:
        raise SubmissionError(f"cannot write submission {path} ({exc.strerror})") from None
    return path


# ----------------------------------------------------------------------------- scoring


def score_submission(submission: pb.SimAgentsChallengeSubmission, scenarios: dict[str, Scenario],
                     config: RealismConfig = CONFIG_2025,
                     expected_rollouts: int | None = N_ROLLOUTS) -> list[RealismResult]:
    """Realism of every scenario of a submission, in submission order.

    Each submitted scenario must be in `scenarios` (see `load_scenarios`).
    """
    missing = [r.scenario_id for r in submission.scenario_rollouts
               if r.scenario_id not in scenarios]
    if missing:
        raise SubmissionError(f"scenarios {missing[:5]} of the submission are not among the "
                              f"{len(scenarios)} loaded scenarios")
    results = []
    for rollouts in submission.scenario_rollouts:
        scenario = scenarios[rollouts.scenario_id]
        arrays = rollout_arrays(rollouts, scenario, expected_rollouts)
        results.append(realism_metrics(scenario, **arrays, config=config,
                                       maps=SceneMaps(scenario)))
    return results
