"""`spiced data info|render` through the real command line, good and bad input."""

from __future__ import annotations

import json

import pytest

from sim.data.store import ScenarioStore, write_store
from tests.cli_helpers import assert_clean_error, spiced, tree_digest
from tests.scenario_factory import random_scenarios


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("cli") / "store"
    write_store(random_scenarios(30, seed=5), path)
    return path


def test_help_lists_the_groups():
    proc = spiced("--help")
    assert proc.returncode == 0
    for group in ("data", "bench"):
        assert group in proc.stdout


def test_info_json_has_the_documented_keys(store):
    proc = spiced("data", "info", store, "--json")
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    for key in ("scenarios", "steps", "agents", "vehicles", "pedestrians", "cyclists", "lanes",
                "road_lines", "road_edges", "scenarios_with_sdc", "splits"):
        assert key in info
    assert info["scenarios"] == 30
    assert set(info["splits"]) == {"train", "val", "test"}
    assert sum(info["splits"].values()) == 30
    diversity = info["diversity"]
    assert diversity["signatures"] == 30 and 1 <= diversity["distinct"] <= 30
    assert set(diversity["test_nearest_train"]) == {"mean", "median", "zero_share", "max"}


def test_info_table(store):
    proc = spiced("data", "info", store)
    assert proc.returncode == 0 and "scenarios" in proc.stdout and "30" in proc.stdout


def test_render_by_id_and_index(store, tmp_path):
    sid = ScenarioStore(store).ids()[3]
    out = tmp_path / "a.png"
    proc = spiced("data", "render", store, "--scenario", sid, "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    proc = spiced("data", "render", store, "--index", 0, "--out", tmp_path / "b.png")
    assert proc.returncode == 0 and (tmp_path / "b.png").stat().st_size > 10_000


def _damaged_copy(store, tmp_path, damage):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(store, copy)
    damage(copy)
    return copy


@pytest.mark.parametrize("command", ["info", "render"])
def test_missing_path(command, tmp_path):
    args = ["--out", tmp_path / "x.png", "--index", 0] if command == "render" else []
    assert_clean_error(spiced("data", command, tmp_path / "absent", *args), "absent",
                       "does not exist")


def test_directory_that_is_not_a_store(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    before = tree_digest(tmp_path)
    assert_clean_error(spiced("data", "info", tmp_path), "not a scenario store")
    assert tree_digest(tmp_path) == before


def test_corrupted_manifest(store, tmp_path):
    copy = _damaged_copy(store, tmp_path, lambda p: (p / "_manifest.json").write_text("{oops"))
    before = tree_digest(copy)
    assert_clean_error(spiced("data", "info", copy), "corrupted manifest", "_manifest.json")
    assert tree_digest(copy) == before


def test_corrupted_parquet(store, tmp_path):
    def damage(p):
        f = p / "train-00000.parquet"
        f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])

    copy = _damaged_copy(store, tmp_path, damage)
    before = tree_digest(copy)
    sid = ScenarioStore(copy).ids("train")[0]
    proc = spiced("data", "render", copy, "--scenario", sid, "--out", tmp_path / "x.png")
    assert_clean_error(proc, "train-00000.parquet")
    assert tree_digest(copy) == before
    assert not (tmp_path / "x.png").exists()


def test_unknown_scenario_id_and_index(store, tmp_path):
    before = tree_digest(store)
    out = tmp_path / "x.png"
    assert_clean_error(spiced("data", "render", store, "--scenario", "no-such-id", "--out", out),
                       "no-such-id")
    assert_clean_error(spiced("data", "render", store, "--index", 999, "--out", out), "999")
    assert not out.exists() and tree_digest(store) == before


def test_render_keeps_an_existing_picture_when_it_fails(store, tmp_path):
    out = tmp_path / "keep.png"
    out.write_bytes(b"old picture")
    assert_clean_error(spiced("data", "render", store, "--index", 0, "--step", 500, "--out", out,
                              "--overwrite"), "--step 500")
    assert out.read_bytes() == b"old picture"
