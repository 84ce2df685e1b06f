"""Bad input of `spiced demos extract` / `spiced train bc` / `spiced eval`: one line, exit 1."""

from __future__ import annotations

import json

import pytest

from tests.cli_helpers import assert_clean_error, spiced, tree_digest
from tests.sim_fixtures import write_traffic_store


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return write_traffic_store(tmp_path_factory.mktemp("demos_cli") / "store", 6, "d")


@pytest.fixture(scope="module")
def demos(store, tmp_path_factory):
    out = tmp_path_factory.mktemp("demos_out") / "demos"
    proc = spiced("demos", "extract", store, out, "--scenarios", 4, "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["rows"] == 4 * 90
    return out


def test_empty_budget(store, tmp_path):
    assert_clean_error(spiced("demos", "extract", store, tmp_path / "o", "--minutes", 0),
                       "positive number of minutes")
    assert_clean_error(spiced("demos", "extract", store, tmp_path / "o", "--limit", 0),
                       "--limit", "greater than or equal to 1")
    assert_clean_error(spiced("demos", "extract", store, tmp_path / "o"), "exactly one budget")
    assert not (tmp_path / "o").exists()


def test_demonstrations_of_another_layout(demos, tmp_path):
    import shutil

    copy = tmp_path / "old"
    shutil.copytree(demos, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["obs_layout"]["dim"] = 1000
    (copy / "manifest.json").write_text(json.dumps(manifest))
    before = tree_digest(copy)
    assert_clean_error(spiced("train", "bc", copy, "--out", tmp_path / "a.pt"),
                       "another observation layout")
    assert tree_digest(copy) == before and not (tmp_path / "a.pt").exists()


def test_missing_inputs(store, tmp_path):
    assert_clean_error(spiced("train", "bc", tmp_path / "none", "--out", tmp_path / "a.pt"),
                       "do not exist")
    assert_clean_error(spiced("eval", tmp_path / "none.pt", store), "none.pt", "does not exist")
    (tmp_path / "junk.pt").write_bytes(b"junk")
    assert_clean_error(spiced("eval", tmp_path / "junk.pt", store), "cannot read checkpoint")
    assert_clean_error(spiced("demos", "extract", tmp_path / "nostore", tmp_path / "o",
                              "--minutes", 10), "does not exist")
