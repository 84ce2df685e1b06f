"""A full disk: refused before any work when it is full already (the write probe checks free
space); at the end of a command, one `error:` line naming the path, exit 1, and nothing left
there that a retry would refuse (no empty output folder, no half-made database, no temporary).
The disk is a real 1 MiB tmpfs, filled once; where this machine does not allow mounting one (it
needs root), the tests skip and say so."""

from __future__ import annotations

import errno
import shutil
import subprocess
from pathlib import Path

import pytest

from experiments.training.rl_run import _removed_unless_resumable
from sim.demos.extract import extract_from_store
from spiced_cli.app import run
from tests.eval_fixtures import untrained_bc
from tests.sim_fixtures import write_traffic_store


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("disk_full")
    write_traffic_store(root / "store", 2, "df")
    extract_from_store(root / "store", root / "demos", n_scenarios=2)
    return root


@pytest.fixture(scope="module")
def full(inputs) -> Path:
    """A mounted 1 MiB tmpfs whose every block is taken by one filler file."""
    mount = inputs / "full"
    mount.mkdir()
    if shutil.which("mount") is None:
        pytest.skip("cannot mount a tmpfs here: no mount command")
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mount)],
                          capture_output=True, text=True)
    if made.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {made.stderr.strip() or made.returncode}")
    try:
        with (mount / "filler").open("wb") as f:
            while True:
                f.write(b"\0" * 4096)
                f.flush()
    except OSError as exc:
        assert exc.errno == errno.ENOSPC
    yield mount
    subprocess.run(["umount", "-l", str(mount)], check=False)


def _one_error_line(capsys, argv) -> str:
    code = run([str(a) for a in argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


@pytest.mark.parametrize("argv, named", [
    (["eval", "random", "{i}/store", "--split", "train", "--rollouts", "1", "--limit", "1",
      "--out", "{f}/e"],
     "{f}/e/episodes.parquet"),
    (["eval", "realism", "--scenarios", "{i}/store", "--policy", "log", "--rollouts", "1",
      "--limit", "1", "--out", "{f}/r"], "{f}/r/submission.binproto"),
    (["eval", "random", "{i}/store", "--split", "train", "--rollouts", "1", "--limit", "1",
      "--tracking-uri", "{f}/ml.db"], "--tracking-uri {f}/ml.db"),
    (["train", "bc", "{i}/demos", "--max-epochs", "1", "--out", "{f}/bc.pt", "--json"],
     "{f}/bc.pt"),
], ids=["eval-out", "realism-out", "tracking-db", "train-bc"])
def test_a_full_disk_is_one_line_naming_the_path_and_leaves_nothing(inputs, full, capsys,
                                                                    monkeypatch, argv, named):
    """The disk fills only at the end: the start-up probe is told that no space is needed."""
    monkeypatch.setattr("sim.files.MIN_FREE_BYTES", 0)
    line = _one_error_line(capsys, [a.format(i=inputs, f=full) for a in argv])
    assert named.format(f=full) in line and ("space" in line or "full" in line), line
    assert [p.name for p in full.iterdir()] == ["filler"]


@pytest.mark.parametrize("argv, named", [
    (["train", "bc", "{i}/demos", "--out", "{f}/bc.pt"], "--out {f}/bc.pt"),
    (["train", "rl", "{i}/store", "--out", "{f}/run"], "--out {f}/run"),
    (["eval", "random", "{i}/store", "--out", "{f}/e"], "--out {f}/e"),
    (["data", "generate", "{f}/g"], "OUT {f}/g"),
    (["eval", "random", "{i}/store", "--tracking-uri", "{f}/ml.db"], "--tracking-uri {f}/ml.db"),
], ids=["train-bc", "train-rl", "eval-out", "generate", "tracking-db"])
def test_a_disk_already_full_is_refused_before_any_work(inputs, full, capsys, argv, named):
    line = _one_error_line(capsys, [a.format(i=inputs, f=full) for a in argv])
    assert named.format(f=full) in line and "bytes free" in line, line
    assert [p.name for p in full.iterdir()] == ["filler"]


def test_a_checkpoint_on_a_full_disk_names_its_file(full):
    with pytest.raises(OSError) as caught:
        untrained_bc(full / "anchor.pt")
    assert caught.value.filename == str(full / "anchor.pt")
    assert caught.value.errno == errno.ENOSPC
    assert [p.name for p in full.iterdir()] == ["filler"]


def test_a_run_folder_goes_again_unless_it_holds_a_checkpoint(tmp_path):
    """`train rl` failing before its first checkpoint (a full disk at the start or the end)
    leaves no folder; one that holds a checkpoint stays, to be resumed."""
    with pytest.raises(OSError), _removed_unless_resumable(tmp_path / "run"):
        (tmp_path / "run" / "spec.json").write_text("{}")
        raise OSError(errno.ENOSPC, "No space left on device")
    assert not (tmp_path / "run").exists()
    with pytest.raises(OSError), _removed_unless_resumable(tmp_path / "run"):
        (tmp_path / "run" / "latest.pt").write_bytes(b"a checkpoint")
        raise OSError(errno.ENOSPC, "No space left on device")
    assert (tmp_path / "run" / "latest.pt").exists()
