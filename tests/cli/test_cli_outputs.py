"""Outputs never harm inputs: `--overwrite` replaces only what the command wrote before (never a
source tree), no output goes inside, onto or around an input or a scenario store, and a damaged
store is refused by every reader, in one line naming the file, instead of passed on.

Every case is refused before any heavy work, so the commands run in-process (about a second
each in all)."""

from __future__ import annotations

from pathlib import Path

import pytest

from sim.data.gpudrive_export import EXPORT_MARKER, export_store
from sim.data.store import ScenarioStore, write_store
from sim.demos.extract import extract_from_store
from spiced_cli.app import run
from tests.cli_helpers import tree_digest
from tests.scenario_factory import random_scenarios
from tests.sim.data.test_store import _flip_middle
from tests.sim_fixtures import write_traffic_store


def _error(capsys, *argv) -> str:
    """Run `spiced ARGV` in-process; -> its one error line (exit 1, no traceback)."""
    code = run([str(a) for a in argv])
    err = capsys.readouterr().err.strip()
    assert code == 1, err
    assert len(err.splitlines()) == 1 and err.startswith("error: "), err
    return err


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    """A store, a GPUDrive JSON source tree it could have been imported from (no export
    marker: a foreign tree), and a demonstration set."""
    root = tmp_path_factory.mktemp("outputs")
    write_traffic_store(root / "store", 3, "ov")
    export_store(root / "store", root / "rawjson")
    (root / "rawjson" / EXPORT_MARKER).unlink()
    extract_from_store(root / "store", root / "demos", n_scenarios=2)
    return root


def test_export_overwrite_never_replaces_a_source_tree(world, capsys):
    before = tree_digest(world)
    err = _error(capsys, "data", "export", world / "store", world / "rawjson", "--limit", "1",
                 "--overwrite")
    assert str(world / "rawjson") in err and "not a GPUDrive JSON export" in err
    assert tree_digest(world) == before
    assert len(list((world / "rawjson").glob("*.json"))) == 3


def test_export_overwrite_replaces_its_own_export(world, tmp_path, capsys):
    out = tmp_path / "mine"
    assert run(["data", "export", str(world / "store"), str(out)]) == 0
    assert run(["data", "export", str(world / "store"), str(out), "--limit", "1",
                "--overwrite"]) == 0
    capsys.readouterr()
    assert len(list(out.glob("*.json"))) == 1 and (out / EXPORT_MARKER).is_file()


def test_demos_overwrite_never_replaces_another_folder(world, tmp_path, capsys):
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "keep.txt").write_text("mine")
    err = _error(capsys, "demos", "extract", world / "store", notes, "--limit", "1",
                 "--overwrite")
    assert str(notes) in err and "not a demonstration set" in err
    assert (notes / "keep.txt").read_text() == "mine"


# (case id, argv with {w} for the world folder; the output and the input the line names)
OVERLAPS = [
    ("export-inside-store", ["data", "export", "{w}/store", "{w}/store/sub"], "store/sub",
     "store"),
    ("demos-inside-store", ["demos", "extract", "{w}/store", "{w}/store/d", "--limit", "1"],
     "store/d", "store"),
    ("render-inside-store", ["data", "render", "{w}/store", "--index", "0", "--out",
                             "{w}/store/x.png"], "store/x.png", "store"),
    ("generate-inside-store", ["data", "generate", "{w}/store/inner", "--n", "1"],
     "store/inner", "store"),
    ("filter-inside-store", ["data", "filter-interactive", "{w}/store", "{w}/store/f"],
     "store/f", "store"),
    ("filter-holding-store", ["data", "filter-interactive", "{w}/store", "{w}", "--overwrite"],
     "", "store"),
    ("import-inside-source", ["data", "import", "{w}/rawjson", "{w}/rawjson/st"], "rawjson/st",
     "rawjson"),
    ("import-holding-source", ["data", "import", "{w}/rawjson", "{w}", "--overwrite"], "",
     "rawjson"),
    ("bc-inside-demos", ["train", "bc", "{w}/demos", "--out", "{w}/demos/a.pt"], "demos/a.pt",
     "demos"),
    ("rl-inside-store", ["train", "rl", "{w}/store", "--out", "{w}/store/run"], "store/run",
     "store"),
    ("eval-inside-store", ["eval", "random", "{w}/store", "--out", "{w}/store/e"], "store/e",
     "store"),
    ("realism-inside-store", ["eval", "realism", "--scenarios", "{w}/store", "--policy", "log",
                              "--out", "{w}/store/r"], "store/r", "store"),
]


@pytest.mark.parametrize("argv, output, source", [c[1:] for c in OVERLAPS],
                         ids=[c[0] for c in OVERLAPS])
def test_an_output_never_overlaps_an_input_or_a_store(world, capsys, argv, output, source):
    before = tree_digest(world)
    err = _error(capsys, *(a.format(w=world) for a in argv))
    assert f" {world / output} " in err and f" {world / source}" in err, err
    assert tree_digest(world) == before
    assert len(ScenarioStore(world / "store")) == 3


@pytest.fixture(scope="module")
def damaged(tmp_path_factory) -> Path:
    """A store of one Parquet file, one row group, with 32 bytes flipped inside a data page."""
    root = tmp_path_factory.mktemp("damaged")
    write_store(random_scenarios(10, seed=9), root / "store", fractions=(1.0, 0.0, 0.0))
    _flip_middle(root / "store" / "train-00000.parquet")
    return root


@pytest.mark.parametrize("argv", [
    ["data", "export", "{s}", "{o}/x"],
    ["data", "render", "{s}", "--index", "0", "--out", "{o}/x.png"],
    ["data", "filter-interactive", "{s}", "{o}/f"],
    ["demos", "extract", "{s}", "{o}/d", "--limit", "2"],
    ["eval", "random", "{s}", "--split", "train", "--rollouts", "1", "--out", "{o}/e"],
    ["train", "rl", "{s}", "--agents", "8", "--steps", "64", "--out", "{o}/run"],
], ids=["export", "render", "filter-interactive", "demos", "eval", "train-rl"])
def test_every_reader_refuses_a_damaged_store(damaged, tmp_path, capsys, argv):
    err = _error(capsys, *(a.format(s=damaged / "store", o=tmp_path) for a in argv))
    assert "train-00000.parquet" in err, err
    assert not any(tmp_path.iterdir())


def test_training_refuses_damaged_demonstrations(world, tmp_path, capsys):
    demos = tmp_path / "demos"
    extract_from_store(world / "store", demos, n_scenarios=3)
    # One bit a tenth into the file: inside a compressed page whose zstd block still decodes,
    # to other numbers, when page checksums are not verified.
    data = bytearray((demos / "demos.parquet").read_bytes())
    data[len(data) // 10] ^= 0x01
    (demos / "demos.parquet").write_bytes(bytes(data))
    err = _error(capsys, "train", "bc", demos, "--out", tmp_path / "bc.pt", "--max-epochs", "1")
    assert "demos.parquet" in err, err
    assert not (tmp_path / "bc.pt").exists()
