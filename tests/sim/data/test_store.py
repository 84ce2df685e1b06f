"""Scenario store: bit-exact round trip, stable splits, partial reads, atomic writes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from sim.data import store as store_mod
from sim.data.store import SPLITS, ScenarioStore, split_of, store_info, write_store
from sim.errors import ScenarioError, StoreError
from tests.paths import ROOT
from tests.scenario_factory import random_scenario, random_scenarios


@pytest.fixture(scope="module")
def scenes():
    return random_scenarios(120, seed=3)


@pytest.fixture(scope="module")
def store_path(tmp_path_factory, scenes):
    path = tmp_path_factory.mktemp("stores") / "store"
    write_store(scenes, path)
    return path


def test_round_trip_is_bit_exact(store_path, scenes):
    store = ScenarioStore(store_path)
    got = store.read([s.scenario_id for s in scenes])
    for want, have in zip(scenes, got, strict=True):
        assert want.equals(have), want.scenario_id
        have.validate()
    # NaN fill values of invalid states survive too (their bytes are compared by `equals`).
    assert np.isnan(got[0].x[~got[0].valid]).all()


def test_round_trip_of_edge_shapes(tmp_path):
    rng = np.random.default_rng(0)
    edge = [random_scenario(rng, "one-agent-no-roads", agents=1, roads=0, lights=0),
            random_scenario(rng, "two-steps", agents=3, steps=2, roads=1, lights=1)]
    write_store(edge, tmp_path / "s")
    got = ScenarioStore(tmp_path / "s").read([s.scenario_id for s in edge])
    assert all(a.equals(b) for a, b in zip(edge, got, strict=True))


def test_counts_and_info(store_path, scenes):
    info = store_info(ScenarioStore(store_path))
    assert info["scenarios"] == len(scenes)
    assert info["agents"] == sum(s.num_agents for s in scenes)
    assert info["vehicles"] == sum(int((s.agent_type == 1).sum()) for s in scenes)
    assert info["road_edges"] == sum(int((s.road_type == 2).sum()) for s in scenes)
    assert info["scenarios_with_sdc"] == sum(s.sdc_index >= 0 for s in scenes)
    assert info["steps"] == 91
    assert sum(info["splits"].values()) == len(scenes)
    assert info["sources"] == {"random": {"scenarios": len(scenes), "agents": info["agents"]}}


def test_split_is_a_stable_function_of_the_id(store_path, scenes, tmp_path):
    store = ScenarioStore(store_path)
    for name in SPLITS:
        assert all(split_of(i) == name for i in store.ids(name))
    # Another store holding a subset puts each scene in the same split.
    subset = scenes[::3]
    write_store(subset, tmp_path / "subset")
    other = ScenarioStore(tmp_path / "subset")
    for name in SPLITS:
        assert set(other.ids(name)) <= set(store.ids(name))
    fractions = [len(store.ids(n)) / len(scenes) for n in SPLITS]
    assert fractions[0] > 0.65 and fractions[1] < 0.2 and fractions[2] < 0.2


def test_split_fractions_are_configurable():
    ids = [f"id-{i}" for i in range(4000)]
    train = sum(split_of(i, (0.5, 0.25, 0.25)) == "train" for i in ids) / len(ids)
    assert abs(train - 0.5) < 0.03
    assert all(split_of(i, (0.0, 0.0, 1.0)) == "test" for i in ids[:200])
    with pytest.raises(StoreError, match="fractions"):
        write_store([], "/tmp/never", fractions=(0.5, 0.6, 0.1))


def _corrupt_row_groups_after(parquet_file: Path, keep: int) -> None:
    """Overwrite the column data of every row group after the first `keep` with garbage."""
    meta = pq.ParquetFile(parquet_file).metadata
    start = min(meta.row_group(keep).column(c).data_page_offset
                for c in range(meta.num_columns))
    footer = parquet_file.stat().st_size - 8 - int.from_bytes(
        parquet_file.read_bytes()[-8:-4], "little")
    with parquet_file.open("r+b") as f:
        f.seek(start)
        f.write(b"\xff" * (footer - start))


def test_partial_read_touches_only_needed_row_groups(tmp_path, scenes):
    path = tmp_path / "partial"
    write_store(scenes, path)
    store = ScenarioStore(path)
    train_ids = store.ids("train")
    assert len(train_ids) > 2 * store_mod.ROW_GROUP_SCENARIOS
    first = store.read_split("train", store_mod.ROW_GROUP_SCENARIOS)
    _corrupt_row_groups_after(path / "train-00000.parquet", keep=1)
    for name in ("val", "test"):
        (path / f"{name}-00000.parquet").write_bytes(b"garbage")
    again = ScenarioStore(path).read_split("train", store_mod.ROW_GROUP_SCENARIOS)
    assert [s.scenario_id for s in again] == train_ids[: store_mod.ROW_GROUP_SCENARIOS]
    assert all(a.equals(b) for a, b in zip(first, again, strict=True))
    with pytest.raises(StoreError, match="cannot read"):
        ScenarioStore(path).read_split("train", store_mod.ROW_GROUP_SCENARIOS + 1)
    with pytest.raises(StoreError, match="val-00000.parquet"):
        ScenarioStore(path).read_split("val", 1)


def test_read_by_id_keeps_order_and_rejects_unknown(store_path):
    store = ScenarioStore(store_path)
    ids = store.ids()[::-7]
    assert [s.scenario_id for s in store.read(ids)] == ids
    assert [s.scenario_id for s in store.iter_split("val", batch=3)] == store.ids("val")
    with pytest.raises(StoreError, match="'nope' is not in store"):
        store.read(["nope"])
    with pytest.raises(StoreError, match="unknown split"):
        store.ids("training")


def test_existing_store_is_refused_then_replaced_only_with_overwrite(tmp_path, scenes):
    path = tmp_path / "s"
    write_store(scenes[:5], path)
    with pytest.raises(StoreError, match="already exists"):
        write_store(scenes[5:10], path)
    assert len(ScenarioStore(path)) == 5
    write_store(scenes[5:10], path, overwrite=True)
    assert set(ScenarioStore(path).ids()) == {s.scenario_id for s in scenes[5:10]}
    assert sorted(os.listdir(tmp_path)) == ["s"]


def test_failed_write_leaves_nothing_and_keeps_the_old_store(tmp_path, scenes):
    path = tmp_path / "s"
    write_store(scenes[:5], path)
    before = {p.name: p.read_bytes() for p in path.iterdir()}

    def broken():
        yield from scenes[5:40]
        yield scenes[5]  # duplicate id

    with pytest.raises(ScenarioError, match="duplicate scenario id"):
        write_store(broken(), path, overwrite=True)
    assert {p.name: p.read_bytes() for p in path.iterdir()} == before
    assert sorted(os.listdir(tmp_path)) == ["s"]
    with pytest.raises(ScenarioError):
        write_store(broken(), tmp_path / "new")
    assert sorted(os.listdir(tmp_path)) == ["s"]


def test_killed_write_leaves_no_store(tmp_path):
    """A process killed (SIGKILL) half-way through a write leaves no store at the target."""
    target = tmp_path / "killed"
    script = textwrap.dedent(f"""
        import os, signal, sys
        sys.path.insert(0, {str(ROOT)!r})
        from sim.data.store import write_store
        from tests.scenario_factory import random_scenarios
        def scenes():
            for i, s in enumerate(random_scenarios(200, seed=1)):
                if i == 150:
                    os.kill(os.getpid(), signal.SIGKILL)
                yield s
        write_store(scenes(), {str(target)!r})
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True)
    assert proc.returncode == -signal.SIGKILL
    assert not target.exists()
    leftovers = [p.name for p in tmp_path.iterdir()]
    assert all(name.startswith(".killed.tmp-") for name in leftovers)
    # The next write cleans the dead process's temporary and succeeds.
    write_store(random_scenarios(3, seed=2), target)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["killed"]


@pytest.mark.parametrize("damage, message", [
    (lambda p: (p / "_manifest.json").write_text("{not json"), "corrupted manifest"),
    (lambda p: (p / "_manifest.json").unlink(), "not a scenario store"),
    (lambda p: (p / "_manifest.json").write_text(json.dumps({"format": "x"})), "not a spiced"),
    (lambda p: _edit_manifest(p, format_version=99), "format version 99"),
    (lambda p: _edit_manifest(p, splits={}), "corrupted manifest"),
])
def test_damaged_manifest_is_a_clear_error(tmp_path, scenes, damage, message):
    path = tmp_path / "s"
    write_store(scenes[:4], path)
    damage(path)
    with pytest.raises(StoreError, match=message):
        ScenarioStore(path)


def _edit_manifest(path: Path, **changes) -> None:
    manifest = json.loads((path / "_manifest.json").read_text())
    manifest.update(changes)
    (path / "_manifest.json").write_text(json.dumps(manifest))


def test_missing_and_non_directory_paths(tmp_path):
    with pytest.raises(StoreError, match="does not exist"):
        ScenarioStore(tmp_path / "absent")
    (tmp_path / "file").write_text("x")
    with pytest.raises(StoreError, match="not a directory"):
        ScenarioStore(tmp_path / "file")


def _flip_middle(path: Path) -> None:
    """Invert 32 bytes in the middle of a file: inside a data page, which zstd's raw blocks
    would decode to other numbers without a page checksum."""
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 32] = bytes(b ^ 0xFF for b in data[middle:middle + 32])
    path.write_bytes(bytes(data))


def test_every_read_verifies_page_checksums(tmp_path):
    path = tmp_path / "s"
    write_store(random_scenarios(20, seed=9), path, fractions=(1.0, 0.0, 0.0))
    victim = path / "train-00000.parquet"
    _flip_middle(victim)
    store = ScenarioStore(path)
    with pytest.raises(StoreError, match=r"train-00000\.parquet"):
        store.read(store.ids("train"))
    with pytest.raises(StoreError, match=r"train-00000\.parquet"):
        list(store.iter_split("train"))
