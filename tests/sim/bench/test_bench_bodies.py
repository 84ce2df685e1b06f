"""The benchmark bodies of `spiced bench import` and `spiced bench realism` (sim/bench), called
directly on tiny inputs: they report what they timed, and the CLI only prints what they return;
and the stopwatch they and the trainer share."""

from __future__ import annotations

import json
import time

import pytest

from sim.bench.harness import Stopwatch
from sim.bench.importing import bench_import
from sim.bench.realism import bench_realism
from sim.data.gpudrive_export import export_store
from sim.data.store import ScenarioStore
from sim.realism import constant_velocity_rollouts
from sim.realism.submission import SubmissionError, scenario_rollouts, write_submission
from tests.cli_helpers import spiced
from tests.sim_fixtures import traffic_scene, write_traffic_store


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return write_traffic_store(tmp_path_factory.mktemp("bench") / "store", 3, "bench")


def test_bench_import_reimports_an_export_and_counts_what_it_wrote(store, tmp_path):
    export_store(store, tmp_path / "json")
    ticks = []
    result = bench_import([tmp_path / "json"], fmt="gpudrive-json", min_steps=2, repeats=2,
                          on_progress=lambda done, total: ticks.append((done, total)))
    assert result["files"] == 3 and result["scenarios_per_repeat"] == 3
    assert result["skipped_per_repeat"] == 0 and len(result["scenarios_per_s_all"]) == 2
    assert result["scenarios_per_s_median"] > 0 and result["scenarios_per_cpu_s_median"] > 0
    assert ticks == [(1, 3), (2, 3), (3, 3)]
    assert list(tmp_path.iterdir()) == [tmp_path / "json"]  # the imports were temporary


def test_bench_realism_scores_the_first_scene_of_a_store(store):
    result = bench_realism(store, rollouts=4, repeats=2)
    assert result["scenario_id"] == "bench-00" and result["rollouts"] == 4
    assert result["agents"] == 12 and result["repeats"] == 2
    assert 0 < result["seconds_min"] <= result["seconds_median"]


def _submission(path, scene, rollouts: int):
    arrays = constant_velocity_rollouts(scene, rollouts, noise_m=0.05)
    return write_submission(path, [scenario_rollouts(scene, **arrays)], method_name="bench")


def test_bench_realism_scores_a_submission_s_own_rollouts(store, tmp_path):
    scene = ScenarioStore(store).read(["bench-01"])[0]
    result = bench_realism(store, _submission(tmp_path / "sub.binproto", scene, 3), repeats=1)
    assert result["scenario_id"] == "bench-01" and result["rollouts"] == 3


def test_bench_realism_refuses_a_submission_of_another_scene(store, tmp_path):
    path = _submission(tmp_path / "sub.binproto", traffic_scene(scenario_id="elsewhere"), 2)
    with pytest.raises(SubmissionError, match="'elsewhere' is not in"):
        bench_realism(store, path, repeats=1)


def test_cli_bench_realism_prints_the_body_s_json(store):
    proc = spiced("bench", "realism", "--scenarios", store, "--rollouts", "2", "--repeats", "1",
                  "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["benchmark"] == "realism"


def test_stopwatch_laps_chain_phases_and_sum_to_the_span_they_cover():
    watch = Stopwatch()
    first = start = time.perf_counter()
    for _ in range(3):
        start = watch.lap("a", start)
        start = watch.lap("b", start)
    assert set(watch.phases) == {"a", "b"} and min(watch.phases.values()) >= 0.0
    assert sum(watch.phases.values()) == pytest.approx(start - first, abs=1e-9)
    assert watch.wall_s == watch.cpu_s == 0.0  # laps are not the with-blocks' totals
