"""The store as a Parquet dataset for other tools, and GPUDrive JSON export."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import duckdb
import numpy as np
import pandas as pd
import polars as pl
import pyarrow.dataset as ds
import pyarrow.parquet as pq
import pytest

from sim.data.gpudrive_export import scenario_to_json
from sim.data.gpudrive_json import read_json_file, scenario_from_json
from sim.data.store import ScenarioStore, write_store
from sim.data.store_places import MANIFEST, OLD_MANIFEST
from sim.generator import generate_store
from tests.cli_helpers import assert_clean_error, spiced, tree_digest
from tests.scenario_factory import random_scenarios
from tests.sim.data.test_gpudrive_json import _moving_heading_error

SCENES = 8

@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    path = tmp_path_factory.mktemp("interop") / "generated"
    # Junctions with lights, and the curved and roundabout families through the round trip
    # (version 2's scenes of this seed hold a signalised junction).
    generate_store(path, n=SCENES, seed=0, families=("four_way", "skewed", "roundabout",
                                                      "curved"), version=2)
    return path


@pytest.fixture(scope="module")
def exported(generated):
    out = generated.parent / "exported"
    proc = spiced("data", "export", generated, out, "--format", "gpudrive-json", "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["files"] == SCENES
    return out


@pytest.fixture(scope="module")
def reimported(exported):
    back = exported.parent / "reimported"
    proc = spiced("data", "import", exported, back, "--format", "gpudrive-json", "--strict")
    assert proc.returncode == 0, proc.stderr
    return back


def _count_with_pandas(store) -> int:
    code = f"import pandas as pd; print(len(pd.read_parquet({str(store)!r})))"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    return int(proc.stdout)


@pytest.mark.parametrize("which", ["generated", "reimported"])
def test_store_folder_reads_as_one_table_in_every_reader(which, request):
    store = request.getfixturevalue(which)
    handle = ScenarioStore(store)
    assert (store / MANIFEST).is_file() and not (store / OLD_MANIFEST).exists()
    ids = set(handle.ids())
    assert _count_with_pandas(store) == len(ids) == SCENES
    assert set(pd.read_parquet(store, columns=["scenario_id"])["scenario_id"]) == ids
    assert ds.dataset(store, format="parquet").count_rows() == len(ids)
    frame = pl.read_parquet(f"{store}/*.parquet")
    assert set(frame["scenario_id"]) == ids
    agents = duckdb.sql(f"SELECT sum(num_agents) FROM '{store}/*.parquet'").fetchall()[0][0]
    assert agents == handle.counts["agents"]


def test_the_split_is_a_column_in_every_reader(generated):
    handle = ScenarioStore(generated)
    want = {i: split for split in ("train", "val", "test") for i in handle.ids(split)}
    frame = pd.read_parquet(generated, columns=["scenario_id", "split"])
    assert dict(zip(frame["scenario_id"], frame["split"], strict=True)) == want
    rows = duckdb.sql(f"SELECT scenario_id, split FROM '{generated}/*.parquet'").fetchall()
    assert dict(rows) == want
    lazy = pl.scan_parquet(f"{generated}/*.parquet").select("scenario_id", "split").collect()
    assert dict(lazy.iter_rows()) == want


def test_every_column_says_its_unit_meaning_and_labels_in_every_reader(generated):
    """pyarrow's field metadata, pandas' attrs, duckdb's and polars' key-value metadata."""
    file = sorted(generated.glob("*.parquet"))[0]
    field = pq.read_schema(file).field("heading")
    assert field.metadata[b"unit"] == b"rad" and b"yaw" in field.metadata[b"description"]
    labels = json.loads(pq.read_schema(file).field("agent_type").metadata[b"labels"])
    assert labels == {"1": "vehicle", "2": "pedestrian", "3": "cyclist"}
    attrs = pd.read_parquet(generated, columns=["agent_type"]).attrs
    assert attrs["columns"]["agent_type"]["labels"] == labels
    assert attrs["columns"]["x"]["unit"] == "m" and attrs["format_version"] == 2
    kv = dict(duckdb.sql(f"SELECT decode(key), decode(value) FROM parquet_kv_metadata("
                         f"'{file}')").fetchall())
    columns = json.loads(kv["spiced.columns"])
    assert columns["tl_state"]["labels"]["6"] == "go"
    assert columns["road_type"]["labels"]["2"] == "road_edge"
    assert columns["road_subtype"]["labels"]["road_line"]["7"] == "solid_double_yellow"
    assert json.loads(pl.read_parquet_metadata(file)["spiced.columns"]) == columns
    assert set(columns) == set(pq.read_schema(file).names)
    assert all(c["description"] for c in columns.values())


def test_polars_reads_the_files_not_the_folder(generated):
    """What the store's docstring and the README say: polars refuses a folder holding a file
    that is not Parquet (the manifest), and reads the store given its files."""
    with pytest.raises(pl.exceptions.InvalidOperationError, match="_manifest.json"):
        pl.scan_parquet(generated).collect()
    assert pl.scan_parquet(f"{generated}/*.parquet").select(pl.len()).collect().item() == SCENES


def test_old_store_with_manifest_json_still_opens(tmp_path):
    path = tmp_path / "old"
    scenes = random_scenarios(3, seed=4)
    write_store(scenes, path)
    (path / MANIFEST).rename(path / OLD_MANIFEST)
    store = ScenarioStore(path)
    assert [s.scenario_id for s in store.read(store.ids())] == sorted(
        (s.scenario_id for s in scenes), key=store.ids().index)
    # --overwrite still takes the old store for a store.
    write_store(scenes[:1], path, overwrite=True)
    assert len(ScenarioStore(path)) == 1 and (path / MANIFEST).is_file()


def _assert_same_scenario(a, b) -> None:
    for f in dataclasses.fields(a):
        if f.name == "source":
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        if not isinstance(x, np.ndarray):
            assert x == y, (a.scenario_id, f.name)
        elif f.name == "heading":
            assert np.abs(np.angle(np.exp(1j * (x - y.astype(np.float64))))).max() < 1e-5
        elif x.dtype.kind == "f":
            np.testing.assert_allclose(y, x, rtol=1e-6, atol=1e-4, err_msg=f.name)
        else:
            np.testing.assert_array_equal(y, x, err_msg=f.name)


def test_export_then_import_gives_the_same_scenarios(generated, reimported):
    a, b = ScenarioStore(generated), ScenarioStore(reimported)
    assert sorted(a.ids()) == sorted(b.ids())
    originals = a.read(a.ids())
    # The scenes carry what the round trip must keep: an SDC, predicted tracks, lights.
    assert all(s.sdc_index >= 0 and s.tracks_to_predict.size for s in originals)
    assert any(s.tl_lane_id.size for s in originals)
    for s, t in zip(originals, b.read(a.ids()), strict=True):
        assert t.source == "gpudrive-json"
        _assert_same_scenario(s, t)


def test_exported_file_passes_the_json_readers_checks(exported):
    files = sorted(exported.glob("*.json"))
    assert len(files) == SCENES
    for path in files:
        s = read_json_file(path)  # validates, as for GPUDrive's own files
        assert s.source == "gpudrive-json" and path.stem == s.scenario_id
        # The headings check the GPUDrive files pass: radians, along the direction of motion.
        assert np.all(np.abs(s.heading[s.valid]) <= np.float32(np.pi))
        error = _moving_heading_error(s)
        assert error.size and np.median(error) < 0.1, path.name
        doc = json.loads(path.read_text())
        assert doc["metadata"]["sdc_track_index"] == s.sdc_index
        assert all(o["type"] in ("vehicle", "pedestrian", "cyclist") for o in doc["objects"])


def test_export_split_and_limit(generated, tmp_path):
    out = tmp_path / "two"
    proc = spiced("data", "export", generated, out, "--split", "train", "--limit", "2",
                  "--json")
    assert proc.returncode == 0, proc.stderr
    want = ScenarioStore(generated).ids("train")[:2]
    assert sorted(p.stem for p in out.glob("*.json")) == sorted(want)


def test_export_refuses_outputs_it_must_not_touch(generated, exported, tmp_path):
    before = tree_digest(exported)
    assert_clean_error(spiced("data", "export", generated, exported), "exists", "--overwrite")
    assert_clean_error(spiced("data", "export", generated, generated, "--overwrite"),
                       "input of this command")
    other = tmp_path / "notes"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    assert_clean_error(spiced("data", "export", generated, other, "--overwrite"),
                       "not a GPUDrive JSON export")
    assert (other / "keep.txt").read_text() == "mine"
    assert tree_digest(exported) == before


def test_non_finite_fill_at_invalid_steps_becomes_gpudrive_fill():
    s = random_scenarios(1, seed=9)[0]  # NaN at every invalid step
    text = json.dumps(scenario_to_json(s), allow_nan=False)
    back = scenario_from_json(json.loads(text), "x.json").validate()
    np.testing.assert_array_equal(back.valid, s.valid)
    np.testing.assert_array_equal(back.x[s.valid], s.x[s.valid])
    assert (back.x[~s.valid] == -10000).all()
