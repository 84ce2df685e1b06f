"""Scenes built in worker processes are the scenes built in one: same ids, same order, same
store content digest, whatever the number of workers or the pool they come from."""

from __future__ import annotations

import pytest

from sim.bench.generator import bench_generator
from sim.data.store import ScenarioStore
from sim.generator import GeneratorError, generate_scenarios, generate_store
from sim.generator.parallel import chunks, scene_pool
from tests.sim.generator.test_generator import _digest


def test_chunks_cover_every_index_once_in_order():
    assert [list(c) for c in chunks(10, 4)] == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9]]
    assert chunks(0) == []


def test_a_store_written_by_two_workers_is_the_one_written_by_one(tmp_path):
    one = generate_store(tmp_path / "one", n=9, seed=5)
    two = generate_store(tmp_path / "two", n=9, seed=5, workers=2)
    assert one["splits"] == two["splits"]
    assert ScenarioStore(tmp_path / "one").content_digest() == \
        ScenarioStore(tmp_path / "two").content_digest()
    three = generate_store(tmp_path / "v1-three", n=5, seed=5, version=1, workers=3)
    single = generate_store(tmp_path / "v1-one", n=5, seed=5, version=1)
    assert three["metadata"] == single["metadata"]
    assert ScenarioStore(tmp_path / "v1-three").content_digest() == \
        ScenarioStore(tmp_path / "v1-one").content_digest()


def test_a_shared_pool_gives_the_same_scenes_in_order():
    with scene_pool(2) as pool:
        ids = [s.scenario_id for s in generate_scenarios(7, seed=2, workers=2, pool=pool)]
        again = _digest(generate_scenarios(6, seed=2, families=["roundabout"], workers=2,
                                           pool=pool))
    assert ids == [s.scenario_id for s in generate_scenarios(7, seed=2)]
    assert again == _digest(generate_scenarios(6, seed=2, families=["roundabout"]))


def test_workers_below_one_are_refused():
    with pytest.raises(GeneratorError, match="workers"):
        list(generate_scenarios(2, workers=0))


def test_bench_generator_reports_its_workers():
    ticks = []
    result = bench_generator(n=3, repeats=2, workers=2,
                             on_progress=lambda done, total: ticks.append(done))
    assert result["workers"] == 2 and len(result["scenarios_per_s_all"]) == 2
    assert result["scenarios_per_s_median"] > 0 and result["scenarios_per_cpu_s_median"] is None
    assert ticks == [1, 2, 3]
    assert bench_generator(n=2, repeats=1)["scenarios_per_cpu_s_median"] > 0
