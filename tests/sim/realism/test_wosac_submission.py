"""WOSAC submissions: round trip, malformed files, the official fixture, `spiced eval realism`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sim.data.protos import sim_agents_submission_pb2 as pb
from sim.data.scenario import RoadType
from sim.data.store import write_store
from sim.data.womd import read_womd_protos
from sim.realism import realism_metrics
from sim.realism.submission import (
    SubmissionError,
    first_scenario,
    load_scenarios,
    read_submission,
    rollout_arrays,
    scenario_rollouts,
    score_submission,
    unsubmitted_scenarios,
    write_submission,
)
from tests.cli_helpers import assert_clean_error, spiced
from tests.paths import SHARED_DATA
from tests.realism_twins import make_scene

DATA = SHARED_DATA / "womd"
SCENES = DATA / "motion_data_one_scenario.tfrecord"
SUBMISSION = DATA / "test_submission.binproto"
FIXTURE = DATA / "wosac_fixture_official.json"
needs_data = pytest.mark.skipif(not FIXTURE.exists(), reason="../shared/data/womd is absent")


def _scene():
    t = np.arange(91)
    x = np.stack([1.0 * t, 30 + 0.5 * t, 60 + 0 * t])
    y = np.stack([np.zeros(91), np.full(91, 3.0), np.full(91, -3.0)])
    valid = np.ones((3, 91), bool)
    valid[2, 5:15] = False  # not valid at step 10: not a sim agent
    edges = [(RoadType.ROAD_EDGE, 1, [[-100, -10, 0], [300, -10, 0]])]
    return make_scene(x, y, valid=valid, roads=edges, sdc=0, tracks_to_predict=[1],
                      scenario_id="hand-01")


def _rollouts(scene, n=4, seed=0):
    rng = np.random.default_rng(seed)
    return {k: (np.repeat(getattr(scene, k)[None, :, 11:], n, axis=0)
                + rng.normal(0, 0.1, (n, scene.num_agents, 80))).astype(np.float32)
            for k in ("x", "y", "z", "heading")}


def _written(tmp_path, scene, arrays) -> Path:
    return write_submission(tmp_path / "sub.binproto",
                            [scenario_rollouts(scene, **arrays)], method_name="test")


def test_round_trip_keeps_sim_agents_and_their_values(tmp_path):
    scene, arrays = _scene(), _rollouts(_scene())
    path = _written(tmp_path, scene, arrays)
    sub = read_submission(path)
    assert sub.submission_type == pb.SimAgentsChallengeSubmission.SIM_AGENTS_SUBMISSION
    assert sub.unique_method_name == "test"
    rollouts = sub.scenario_rollouts[0]
    assert [t.object_id for t in rollouts.joint_scenes[0].simulated_trajectories] == [100, 101]
    back = rollout_arrays(rollouts, scene, expected_rollouts=4)
    for k in arrays:
        np.testing.assert_array_equal(back[k][:, :2], arrays[k][:, :2])
        assert (back[k][:, 2] == 0).all()
    direct = realism_metrics(scene, **arrays)
    scored = score_submission(sub, {scene.scenario_id: scene}, expected_rollouts=4)[0]
    assert scored == direct
    assert list(tmp_path.iterdir()) == [path]  # no temporary left behind


def _mutated(scene, arrays, edit) -> pb.ScenarioRollouts:
    rollouts = scenario_rollouts(scene, **arrays)
    edit(rollouts)
    return rollouts


@pytest.mark.parametrize(("edit", "message"), [
    (lambda r: setattr(r.joint_scenes[1].simulated_trajectories[0], "object_id", 999),
     r"joint scene 1: object ids \[999\] are not sim agents"),
    (lambda r: setattr(r.joint_scenes[0].simulated_trajectories[1], "object_id", 102),
     r"object ids \[102\] are not sim agents"),  # invalid at the current step
    (lambda r: r.joint_scenes[2].simulated_trajectories.pop(),
     r"joint scene 2: object ids \[101\] are missing"),
    (lambda r: r.joint_scenes[0].simulated_trajectories.add().CopyFrom(
        r.joint_scenes[0].simulated_trajectories[0]),
     r"object ids \[100\] appear more than once"),
    (lambda r: r.joint_scenes[3].simulated_trajectories[1].center_y.pop(),
     "object 101 has 79 center_y steps, expected 80"),
    (lambda r: r.joint_scenes[0].simulated_trajectories[0].heading.__setitem__(7, float("nan")),
     "object 100 has non-finite heading"),
    (lambda r: r.joint_scenes.pop(), "3 joint scenes, expected 4"),
    (lambda r: setattr(r, "scenario_id", "other"), "rollouts are for scenario 'other'"),
])
def test_malformed_rollouts_give_clear_errors(edit, message):
    scene = _scene()
    rollouts = _mutated(scene, _rollouts(scene), edit)
    with pytest.raises(SubmissionError, match=message) as info:
        rollout_arrays(rollouts, scene, expected_rollouts=4)
    assert "hand-01" in str(info.value) and "\n" not in str(info.value)


def test_the_challenge_needs_32_rollouts():
    scene = _scene()
    rollouts = scenario_rollouts(scene, **_rollouts(scene))
    with pytest.raises(SubmissionError, match="4 joint scenes, expected 32"):
        rollout_arrays(rollouts, scene)
    assert rollout_arrays(rollouts, scene, expected_rollouts=None)["x"].shape == (4, 3, 80)


def test_unreadable_files_give_clear_errors(tmp_path):
    with pytest.raises(SubmissionError, match="cannot read submission"):
        read_submission(tmp_path / "absent.binproto")
    garbage = tmp_path / "garbage.binproto"
    garbage.write_bytes(b"\xff\xff\xff\xff not a proto")
    with pytest.raises(SubmissionError, match="not a SimAgentsChallengeSubmission"):
        read_submission(garbage)
    empty = tmp_path / "empty.binproto"
    empty.write_bytes(b"")
    with pytest.raises(SubmissionError, match="no scenario_rollouts"):
        read_submission(empty)


def test_writing_refuses_nan_and_wrong_shapes(tmp_path):
    scene, arrays = _scene(), _rollouts(_scene())
    arrays["x"][0, 1, 3] = np.nan
    with pytest.raises(SubmissionError, match="non-finite"):
        scenario_rollouts(scene, **arrays)
    with pytest.raises(SubmissionError, match=r"expected \[R, 3, 80\]"):
        scenario_rollouts(scene, **{k: v[:, :, :70] for k, v in _rollouts(scene).items()})


def test_scores_need_every_submitted_scenario(tmp_path):
    scene = _scene()
    sub = read_submission(_written(tmp_path, scene, _rollouts(scene)))
    with pytest.raises(SubmissionError, match=r"scenarios \['hand-01'\] of the submission"):
        score_submission(sub, {}, expected_rollouts=4)


def test_scenes_load_from_a_store(tmp_path):
    scene, arrays = _scene(), _rollouts(_scene())
    write_store([scene], tmp_path / "store")
    loaded = load_scenarios(tmp_path / "store", ["hand-01", "absent"])
    assert list(loaded) == ["hand-01"] and loaded["hand-01"].equals(scene)
    sub = read_submission(_written(tmp_path, scene, arrays))
    assert score_submission(sub, loaded, expected_rollouts=4)[0] == realism_metrics(scene,
                                                                                     **arrays)


# ----------------------------------------------------------------------------- official files


@pytest.mark.shared_data
@needs_data
def test_the_official_test_submission_reads_and_validates():
    sub = read_submission(SUBMISSION)
    (rollouts,) = sub.scenario_rollouts
    scene = load_scenarios(SCENES)[rollouts.scenario_id]
    arrays = rollout_arrays(rollouts, scene)
    assert arrays["x"].shape == (32, scene.num_agents, 80)
    assert int(scene.valid[:, 10].sum()) == 50
    # Box sizes come from the current step (the official convention), not the track medians.

    proto = next(read_womd_protos(SCENES))
    assert scene.length.tolist() == pytest.approx([t.states[10].length for t in proto.tracks])


@pytest.mark.shared_data
@needs_data
def test_cli_eval_realism_prints_the_official_numbers():
    proc = spiced("eval", "realism", "--scenarios", SCENES, "--submission", SUBMISSION,
                  "--config", "2024", "--json")
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    expected = json.loads(FIXTURE.read_text())["fixture_constant_velocity"]["2024"]
    for name, value in expected.items():
        assert got["scenes"][0][name] == pytest.approx(value, abs=1e-5), name
        assert got["mean"][name] == pytest.approx(value, abs=1e-5), name


@pytest.mark.shared_data
@needs_data
def test_cli_eval_realism_refuses_a_malformed_submission(tmp_path):
    sub = read_submission(SUBMISSION)
    sub.scenario_rollouts[0].joint_scenes[5].simulated_trajectories[3].center_x.pop()
    bad = tmp_path / "bad.binproto"
    bad.write_bytes(sub.SerializeToString())
    proc = spiced("eval", "realism", "--scenarios", SCENES, "--submission", bad)
    assert_clean_error(proc, "637f20cafde22ff8", "joint scene 5", "79 center_x steps")


def test_cli_eval_realism_missing_files(tmp_path):
    proc = spiced("eval", "realism", "--scenarios", tmp_path / "none.tfrecord",
                  "--submission", tmp_path / "none.binproto")
    assert_clean_error(proc, "does not exist")


def test_a_submission_cut_at_a_record_boundary_is_refused(tmp_path):
    """Such a file still parses: it is refused for ending early, not scored on the scenes left
    with exit code 0."""
    scene = _scene()
    other = make_scene(scene.x, scene.y, valid=scene.valid, sdc=0, tracks_to_predict=[1],
                       scenario_id="hand-02")
    path = write_submission(tmp_path / "sub.binproto",
                            [scenario_rollouts(s, **_rollouts(s)) for s in (scene, other)],
                            method_name="test")
    first = pb.SimAgentsChallengeSubmission(scenario_rollouts=[
        read_submission(path).scenario_rollouts[0]]).SerializeToString()
    data = path.read_bytes()
    assert data.startswith(first)  # a cut at the first entry's boundary
    cut = tmp_path / "cut.binproto"
    cut.write_bytes(first)
    with pytest.raises(SubmissionError, match="ends after 1 scenario rollouts"):
        read_submission(cut)


def test_scenarios_of_another_format_are_named_so(tmp_path):
    """`eval realism --scenarios x.json` names the format, not a TFRecord header error."""
    scenes = tmp_path / "x.json"
    scenes.write_text('{"scenario_id": "a"}')
    for read in (load_scenarios, first_scenario):
        with pytest.raises(SubmissionError, match="neither a WOMD TFRecord file nor a scenario "
                                                  "store.*spiced data import"):
            read(scenes)


def test_a_submission_lacking_a_scene_is_refused_unless_allowed(tmp_path):
    """A well-formed submission that covers one of the store's two scenes: refused in one line
    naming the absent scene, scored on the one it holds with --allow-missing (and a note)."""
    scene = _scene()
    other = make_scene(scene.x, scene.y, valid=scene.valid, sdc=0, tracks_to_predict=[1],
                       scenario_id="hand-02")
    write_store([scene, other], tmp_path / "store")
    path = _written(tmp_path, scene, _rollouts(scene))
    assert unsubmitted_scenarios(tmp_path / "store", ["hand-01"]) == ["hand-02"]
    assert unsubmitted_scenarios(tmp_path / "store", ["hand-01", "hand-02"]) == []
    base = ("eval", "realism", "--scenarios", tmp_path / "store", "--submission", path,
            "--rollouts", 4, "--json")
    assert_clean_error(spiced(*base), "lacks 1 scene", "hand-02", "--allow-missing")
    proc = spiced(*base, "--allow-missing")
    assert proc.returncode == 0, proc.stderr
    payload = json.loads(proc.stdout)
    assert [s["scenario_id"] for s in payload["scenes"]] == ["hand-01"]
    assert payload["scenes_missing"] == 1 and "without 1 scene" in proc.stderr
