"""`spiced data import` end to end on the real files and on damaged copies of them (in tmp_path).

Needs ../shared/data; skipped cleanly without it.
"""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sim.data.importer import ImportFailedError, find_sources, import_scenarios
from sim.data.store import ScenarioStore
from sim.data.tfrecord import read_records, write_records
from sim.data.womd import read_womd_file
from tests.cli_helpers import ROOT, assert_clean_error, spiced, tree_digest
from tests.paths import SHARED_DATA

DATA = SHARED_DATA
WOMD = DATA / "womd"
GPUDRIVE = DATA / "gpudrive_json"
NOCTURNE = DATA / "nocturne_json"
NEW_JSON = (GPUDRIVE
            / "data_processed_debug_gpudrive_tfrecord-00000-of-00150_6d2a107f2e8390a.json")

pytestmark = [pytest.mark.shared_data,
              pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data is absent")]


def _all_ids(store: Path) -> list[str]:
    return ScenarioStore(store).ids()


def _info(store: Path) -> dict:
    proc = spiced("data", "info", store, "--json")
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_womd_glob_and_mixed_sources(tmp_path):
    out = tmp_path / "mixed"
    proc = spiced("data", "import", str(WOMD / "*.tfrecord"), NOCTURNE, NEW_JSON, out)
    assert proc.returncode == 0, proc.stderr
    assert "wrote 7 scenarios" in proc.stdout
    info = _info(out)
    sources = {k: v["scenarios"] for k, v in info["sources"].items()}
    assert sources == {"womd": 2, "nocturne-json": 4, "gpudrive-json": 1}
    # The two WOMD scenes come back exactly as the importer read them.
    store = ScenarioStore(out)
    for path in sorted(WOMD.glob("*.tfrecord")):
        (s,) = read_womd_file(path)
        (back,) = store.read([s.scenario_id])
        assert back.equals(s)


def _short_files() -> set[str]:
    with (DATA / "gpudrive_json_index.tsv").open() as handle:
        return {r["file"] for r in csv.DictReader(handle, delimiter="\t") if int(r["steps"]) < 91}


def test_json_folders_skip_short_scenes_with_their_reason(tmp_path):
    out = tmp_path / "json"
    proc = spiced("data", "import", GPUDRIVE, NOCTURNE, out)
    assert proc.returncode == 0, proc.stderr
    files = find_sources([GPUDRIVE, NOCTURNE])
    short = _short_files()
    assert len(short) == 3
    skipped = [line for line in proc.stderr.splitlines() if line.startswith("skipped: ")]
    assert len(skipped) == len(short)
    for name in short:
        (line,) = [s for s in skipped if name in s]
        assert "11 steps, fewer than --min-steps 91" in line
    assert len(_all_ids(out)) == len(files) - len(short)
    assert _info(out)["steps_min"] == 91
    assert "skipped 3 (too-few-steps: 3)" in proc.stdout

    every = tmp_path / "every"
    proc = spiced("data", "import", GPUDRIVE, NOCTURNE, every, "--min-steps", "2", "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["scenarios_written"] == len(files) == 79 and summary["problems"] == []


def test_strict_refuses_short_scenes_and_writes_nothing(tmp_path):
    out = tmp_path / "strict"
    proc = spiced("data", "import", GPUDRIVE, out, "--strict")
    assert_clean_error(proc, "fewer than --min-steps 91", "--strict")
    assert not out.exists() and list(tmp_path.iterdir()) == []


def _bad_inputs(folder: Path) -> dict[str, str]:
    """Damaged copies of the real files; returns file name -> expected reason."""
    folder.mkdir()
    data = (WOMD / "motion_data_one_scenario.tfrecord").read_bytes()
    (folder / "truncated.tfrecord").write_bytes(data[: len(data) - 100])
    flipped = bytearray(data)
    flipped[1000] ^= 0x10
    (folder / "corrupted.tfrecord").write_bytes(bytes(flipped))
    record = next(read_records(WOMD / "womd_scenario_input.tfrecord"))
    write_records(folder / "unparseable.tfrecord", [record[:5000]])
    shutil.copy(WOMD / "womd_scenario_input.tfrecord", folder / "good.tfrecord")
    text = NEW_JSON.read_text()
    (folder / "not_json.json").write_text(text[:1000])
    doc = json.loads(text)
    (folder / "good.json").write_text(text)
    (folder / "no_roads.json").write_text(json.dumps({k: v for k, v in doc.items()
                                                       if k != "roads"}))
    nan = json.loads(text)
    nan["objects"][0]["position"][0]["x"] = float("nan")
    nan["objects"][0]["valid"][0] = True
    (folder / "nan.json").write_text(json.dumps(nan))
    empty = json.loads(text)
    for obj in empty["objects"]:
        obj["valid"] = [False] * len(obj["valid"])
    (folder / "no_valid.json").write_text(json.dumps(empty))
    return {"truncated.tfrecord": "truncated", "corrupted.tfrecord": "bad-crc",
            "unparseable.tfrecord": "unparseable", "not_json.json": "not-json",
            "no_roads.json": "missing-keys", "nan.json": "non-finite",
            "no_valid.json": "no-valid-agent"}


def test_bad_inputs_are_each_reported_once_and_the_rest_imported(tmp_path):
    bad = tmp_path / "in"
    expected = _bad_inputs(bad)
    before = tree_digest(bad)
    out = tmp_path / "out"
    proc = spiced("data", "import", bad, out, "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["files"] == len(expected) + 2 and summary["scenarios_written"] == 2
    assert summary["files_with_problems"] == len(expected)
    got = {Path(p["file"]).name: p["reason"] for p in summary["problems"]}
    assert got == expected and len(summary["problems"]) == len(expected)
    for problem in summary["problems"]:
        assert problem["file"] in problem["message"] and "\n" not in problem["message"]
    assert sorted(_all_ids(out)) == sorted(["6d2a107f2e8390a", "ee519cf571686d19"])
    assert tree_digest(bad) == before

    strict = tmp_path / "strict"
    proc = spiced("data", "import", bad, strict, "--strict")
    assert_clean_error(proc, str(bad), "--strict: nothing written")
    assert not strict.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in", "out"]


def test_existing_store_is_refused_unless_overwrite(tmp_path):
    out = tmp_path / "store"
    assert import_scenarios([NOCTURNE], out).scenarios_written == 4
    before = tree_digest(out)
    proc = spiced("data", "import", str(WOMD / "*.tfrecord"), out)
    assert_clean_error(proc, str(out), "--overwrite")
    assert tree_digest(out) == before
    proc = spiced("data", "import", str(WOMD / "*.tfrecord"), out, "--overwrite")
    assert proc.returncode == 0, proc.stderr
    assert sorted(_all_ids(out)) == ["637f20cafde22ff8", "ee519cf571686d19"]


def test_worker_processes_write_the_same_store(tmp_path):
    one = import_scenarios([WOMD, NOCTURNE], tmp_path / "one", min_steps=2)
    two = import_scenarios([WOMD, NOCTURNE], tmp_path / "two", min_steps=2, workers=2)
    assert one.scenarios_written == two.scenarios_written == 6
    # womd/ also holds the WOSAC fixture JSON, which is not a scene: reported, not fatal.
    assert [p.message for p in one.problems] == [p.message for p in two.problems]
    a, b = ScenarioStore(tmp_path / "one"), ScenarioStore(tmp_path / "two")
    assert a.ids() == b.ids()
    for x, y in zip(a.read(a.ids()), b.read(b.ids()), strict=True):
        assert x.equals(y)


@pytest.mark.parametrize("args, fragment", [
    (["nowhere/*.tfrecord"], "matches no file"),
    (["nowhere.json"], "no such file"),
    ([str(NOCTURNE), "--format", "csv"], "'csv' is not one of"),
])
def test_bad_arguments_are_clean_errors(tmp_path, args, fragment):
    sources, options = args[:1], args[1:]
    proc = spiced("data", "import", *sources, tmp_path / "out", *options)
    assert_clean_error(proc, fragment)
    assert not (tmp_path / "out").exists()


def test_forced_format_mismatch_is_reported_per_file(tmp_path):
    sources = [NOCTURNE / "example_scenario.json", WOMD / "womd_scenario_input.tfrecord"]
    summary = import_scenarios(sources, tmp_path / "out", fmt="womd")
    assert summary.scenarios_written == 1
    (problem,) = summary.problems
    assert "example_scenario.json" in problem.message and problem.reason == "bad-crc"


def test_render_works_on_imported_scenes(tmp_path):
    pytest.importorskip("sim.render", reason="sim/render.py has not landed yet")
    out = tmp_path / "store"
    import_scenarios([WOMD / "motion_data_one_scenario.tfrecord",
                      NOCTURNE / "example_scenario.json"], out)
    for sid in ("637f20cafde22ff8", "example_scenario"):
        png = tmp_path / f"{sid}.png"
        proc = spiced("data", "render", out, "--scenario", sid, "--out", png)
        assert proc.returncode == 0, proc.stderr
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_killed_import_leaves_no_half_store(tmp_path):
    out = tmp_path / "killed"
    command = [sys.executable, "-m", "spiced_cli", "data", "import", str(GPUDRIVE), str(NOCTURNE),
               str(out), "--min-steps", "2"]
    proc = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    # Kill it once the store's first Parquet file is being written beside the target.
    while not list(tmp_path.glob(".killed.tmp-*/*.parquet")):
        assert proc.poll() is None, "the import finished before it could be killed"
        assert time.monotonic() < deadline
        time.sleep(0.01)
    proc.kill()
    proc.wait()
    assert not out.exists()
    summary = import_scenarios([NOCTURNE], out)
    assert summary.scenarios_written == 4 and out.exists()
    assert not list(tmp_path.glob(".killed.tmp-*"))  # the dead import's leftovers are gone


def test_nothing_importable_is_an_error_naming_the_first_problem(tmp_path):
    folder = tmp_path / "in"
    folder.mkdir()
    (folder / "a.json").write_text("[1, 2")
    with pytest.raises(ImportFailedError, match=r"nothing written; first: .*a.json: not valid"):
        import_scenarios([folder], tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_a_store_inside_a_source_folder_is_not_read_back(tmp_path):
    folder = tmp_path / "in"
    shutil.copytree(NOCTURNE, folder)
    assert import_scenarios([folder], folder / "store").scenarios_written == 4
    again = import_scenarios([folder], folder / "store", overwrite=True)
    assert again.files == 4 and again.problems == []
