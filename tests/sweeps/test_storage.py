"""Sweeps that outlive their machine: storage through pyarrow.fs (a folder, and a real S3 API
served by moto on 127.0.0.1), the ledger's records in storage with separate working copies,
inputs fetched and recomputed by digest, a retrained input making its dependents stale, the
lock's heartbeat, and --budget's parsing. The end-to-end runs on Ray are in
tests/sweeps/test_storage_sweeps.py."""

from __future__ import annotations

import gzip
import json
import socket
import time

import pytest
import typer

from experiments.pipeline.tracking import EXPERIMENT_KIND, EXPERIMENT_KIND_TAG
from sim.data.store import write_store
from spiced_cli.sweep import parse_duration
from sweeps.driver import SweepRequest, SweepTracking, plan_sweep
from sweeps.grids import StageNode
from sweeps.ledger import Ledger, SweepError, consumed_digest
from sweeps.lock import LOCK_STALE_S
from sweeps.paper import SCALES
from sweeps.plans import build_plan
from sweeps.results import storage_view
from sweeps.scheduler import working_store
from sweeps.storage import Storage, StorageError
from tests.sweeps.test_sweeps import TINY_SCALE, _scenes_with_crossings


def _plan():
    return build_plan("human-data-scaling", SCALES["smoke"], range(1), "/data/store", "d-0")


def _node(plan, kind: str) -> StageNode:
    return next(n for n in plan.stages.values() if n.kind == kind)


# ------------------------------------------------------------------------------- storage


def test_folder_storage_writes_whole_objects_and_lists_without_temporaries(tmp_path):
    storage = Storage(tmp_path / "bucket")
    storage.write_json("a/b.json", {"x": 1})
    storage.write_bytes("a/c.bin", b"123")
    (tmp_path / "bucket" / "a" / ".d.bin.tmp-1234").write_bytes(b"half")  # a killed write
    assert storage.read_json("a/b.json") == {"x": 1}
    assert storage.sizes("a") == {"b.json": len(b"{\n \"x\": 1\n}"), "c.bin": 3}
    assert storage.read_bytes("a/missing") is None and storage.info("a/missing") is None
    storage.delete("a/c.bin")
    storage.delete("a/c.bin")  # absent: nothing to do
    assert set(storage.sizes("a")) == {"b.json"}
    assert storage.uri == str((tmp_path / "bucket").resolve())


def test_a_failed_write_leaves_the_old_object_and_no_temporary(tmp_path):
    storage = Storage(tmp_path)
    storage.write_bytes("x.bin", b"old")

    def broken(stream) -> None:
        stream.write(b"ne")
        raise OSError(28, "No space left on device")

    with pytest.raises(StorageError, match="cannot write x.bin to storage"):
        storage._write("x.bin", broken)
    assert storage.read_bytes("x.bin") == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["x.bin"]


def test_unwritable_storage_is_one_line(tmp_path):
    locked = tmp_path / "ro"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if _can_write(locked):
            pytest.skip("running as a user that writes into read-only folders")
        with pytest.raises(StorageError, match="cannot write sweep.json to storage"):
            Storage(locked).write_json("sweep.json", {})
    finally:
        locked.chmod(0o700)


def _can_write(folder) -> bool:
    try:
        (folder / "probe").write_bytes(b"")
        (folder / "probe").unlink()
        return True
    except OSError:
        return False


def test_delete_tree_removes_a_link_not_its_target(tmp_path):
    target = tmp_path / "precious"
    target.mkdir()
    (target / "keep.txt").write_text("keep")
    storage = Storage(tmp_path / "s")
    storage.write_bytes("stages/k/out/a.bin", b"a")
    (tmp_path / "s" / "stages" / "k" / "link").symlink_to(target)
    storage.delete_tree("stages/k")
    assert not (tmp_path / "s" / "stages" / "k").exists()
    assert (target / "keep.txt").read_text() == "keep"


# ------------------------------------------------------------------------------- S3 (moto)


@pytest.fixture(scope="module")
def s3_server():
    """A real S3 API over HTTP on 127.0.0.1 (moto's server), one bucket."""
    moto_server = pytest.importorskip("moto.server", reason="moto[s3] is not installed")
    boto3 = pytest.importorskip("boto3")
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    endpoint = f"http://127.0.0.1:{port}"
    boto3.client("s3", endpoint_url=endpoint, region_name="us-east-1",
                 aws_access_key_id="test", aws_secret_access_key="test"
                 ).create_bucket(Bucket="sweeps")
    yield endpoint
    server.stop()


@pytest.fixture
def s3_env(s3_server, monkeypatch):
    for name, value in {"AWS_ACCESS_KEY_ID": "test", "AWS_SECRET_ACCESS_KEY": "test",
                        "AWS_DEFAULT_REGION": "us-east-1", "AWS_REGION": "us-east-1",
                        "AWS_ENDPOINT_URL": s3_server}.items():
        monkeypatch.setenv(name, value)
    return s3_server


def test_s3_storage_through_pyarrow_with_the_endpoint_in_the_uri_or_the_environment(s3_env):
    explicit = Storage(f"s3://sweeps/a?endpoint_override={s3_env}&scheme=http"
                       f"&region=us-east-1")
    explicit.write_json("sweep.json", {"format": 1})
    from_env = Storage("s3://sweeps/a")  # AWS_ENDPOINT_URL, as MinIO/R2/Ceph users set it
    assert from_env.read_json("sweep.json") == {"format": 1}
    from_env.put_file(_file(s3_env, b"x" * 3000), "stages/k/out/w.bin")
    assert explicit.sizes("stages/k") == {"out/w.bin": 3000}
    assert explicit.digest("stages/k/out/w.bin") == Storage(_file(s3_env, b"x" * 3000).parent
                                                            ).digest("w.bin")
    from_env.check_writable()
    assert set(from_env.children("")) == {"sweep.json", "stages"}


_FILES: dict = {}


def _file(key, data: bytes):
    import tempfile
    from pathlib import Path

    if (key, data) not in _FILES:
        folder = Path(tempfile.mkdtemp())
        (folder / "w.bin").write_bytes(data)
        _FILES[(key, data)] = folder / "w.bin"
    return _FILES[(key, data)]


def test_ledger_in_s3_publishes_and_a_second_working_copy_fetches(s3_env, tmp_path):
    storage = Storage("s3://sweeps/ledger")
    plan = _plan()
    first = Ledger(tmp_path / "machine-a", storage)
    first.save_plan(plan)
    demos, bc = _node(plan, "demos"), _node(plan, "bc")
    out = first.prepare(demos)
    (out / "demos").mkdir()
    (out / "demos" / "demos.parquet").write_bytes(b"rows" * 100)
    first.mark_done(demos, {}, 1.0, {})
    out = first.prepare(bc)
    (out / "anchor.pt").write_bytes(b"weights")
    (out / "history.jsonl").write_text('{"epoch": 1}\n')
    first.mark_done(bc, {"val": 1.0}, 1.0, {})
    assert storage.sizes(f"stages/{demos.key}/out") == {}  # demonstrations: a digest only
    second = Ledger(tmp_path / "machine-b", Storage("s3://sweeps/ledger"))
    assert second.state(bc.key) == ("done", "") and second.status(demos.key) == "done"
    fetched = second.fetch_outputs(bc.key)
    assert (fetched / "anchor.pt").read_bytes() == b"weights"

    def recompute(scratch) -> None:
        (scratch / "demos").mkdir()
        (scratch / "demos" / "demos.parquet").write_bytes(b"rows" * 100)

    assert (second.fetch_outputs(demos.key, recompute) / "demos" / "demos.parquet").exists()

    def recompute_other(scratch) -> None:
        (scratch / "demos").mkdir()
        (scratch / "demos" / "demos.parquet").write_bytes(b"other")

    third = Ledger(tmp_path / "machine-c", Storage("s3://sweeps/ledger"))
    with pytest.raises(SweepError, match="gave other bytes than its record"):
        third.fetch_outputs(demos.key, recompute_other)
    storage.write_bytes(f"stages/{bc.key}/out/anchor.pt", b"weightz")  # damaged, same size
    with pytest.raises(SweepError, match="differs from its digest"):
        Ledger(tmp_path / "machine-d", storage).fetch_outputs(bc.key)


def test_the_lock_in_s3_refuses_a_second_driver_and_a_dead_heartbeat_is_taken_over(s3_env,
                                                                                     tmp_path):
    storage = Storage("s3://sweeps/lock")
    ledger = Ledger(tmp_path / "w", storage)
    with ledger.driver_lock("first"):
        with pytest.raises(SweepError, match="being run by another driver: pid"), \
                Ledger(tmp_path / "w2", storage).driver_lock("second"):
            pass
    assert storage.read_bytes("driver.lock") is None
    storage.write_json("driver.lock", {"pid": 1, "host": "gone-machine", "command": "x",
                                       "heartbeat_unix_s": time.time() - LOCK_STALE_S - 5})
    notes = []
    with Ledger(tmp_path / "w3", storage).driver_lock("third", notes.append):
        assert storage.read_json("driver.lock")["command"] == "third"
    assert "heartbeat stopped" in notes[0] and "gone-machine" in notes[0]


# ------------------------------------------------------------------------------- the ledger


def test_a_retrained_input_makes_its_dependents_stale(tmp_path):
    plan = _plan()
    ledger = Ledger(tmp_path / "sweep")
    ledger.save_plan(plan)
    demos, bc = _node(plan, "demos"), _node(plan, "bc")
    ppo = next(n for n in plan.stages.values() if n.kind == "ppo" and n.inputs)

    def finish(node, files: dict) -> None:
        out = ledger.prepare(node)
        for rel, data in files.items():
            (out / rel).parent.mkdir(parents=True, exist_ok=True)
            (out / rel).write_bytes(data)
        ledger.mark_done(node, {}, 1.0, {})

    finish(demos, {"demos/demos.parquet": b"demos-1"})
    finish(bc, {"anchor.pt": b"anchor-1", "history.jsonl": b"{}\n"})
    finish(ppo, {"run/latest.pt": b"policy-1"})
    assert {ledger.status(n.key) for n in (demos, bc, ppo)} == {"done"}
    record = ledger.done_record(ppo.key)
    assert record["inputs"]["anchor"] == {"key": bc.key, "read": {"anchor.pt": _sha(b"anchor-1")}}
    finish(bc, {"anchor.pt": b"anchor-1", "history.jsonl": b"{}\n{}\n"})  # what PPO reads: same
    assert ledger.state(ppo.key) == ("done", "")
    finish(bc, {"anchor.pt": b"anchor-2", "history.jsonl": b"{}\n"})  # the anchor trained again
    state, why = ledger.state(ppo.key)
    assert state == "stale" and why == f"input {bc.key} (anchor) changed"
    assert ledger.status(bc.key) == "done"
    out = ledger.prepare(ppo)  # an input retrained: nothing of the old run is resumed
    assert list(out.iterdir()) == []


def test_records_of_inputs_from_before_read_digests_are_checked_by_everything_held(tmp_path):
    plan = _plan()
    ledger = Ledger(tmp_path / "sweep")
    demos, bc = _node(plan, "demos"), _node(plan, "bc")
    (ledger.prepare(demos) / "a.bin").write_bytes(b"1")
    ledger.mark_done(demos, {}, 1.0, {})
    (ledger.prepare(bc) / "anchor.pt").write_bytes(b"w")
    record = ledger.mark_done(bc, {}, 1.0, {})
    legacy = {**record, "inputs": {"demos": {"key": demos.key, "held": consumed_digest(
        ledger.done_record(demos.key))}}}
    (tmp_path / "sweep" / "stages" / bc.key / "done.json").write_text(json.dumps(legacy))
    assert ledger.status(bc.key) == "done"
    (ledger.prepare(demos) / "a.bin").write_bytes(b"2")
    ledger.mark_done(demos, {}, 1.0, {})
    assert ledger.state(bc.key)[1] == f"input {demos.key} (demos) changed"


def _sha(data: bytes) -> str:
    import hashlib

    return hashlib.sha256(data).hexdigest()


def test_storage_keeps_histories_compressed_and_checks_their_plain_digest(tmp_path):
    plan = _plan()
    ledger = Ledger(tmp_path / "work", Storage(tmp_path / "storage"))
    bc = _node(plan, "bc")
    out = ledger.prepare(bc)
    rows = "".join(json.dumps({"epoch": e, "val_loss": 1.0 / e}) + "\n" for e in range(1, 200))
    (out / "history.jsonl").write_text(rows)
    (out / "anchor.pt").write_bytes(b"w" * 100)
    ledger.mark_done(bc, {}, 1.0, {})
    stored = tmp_path / "storage" / "stages" / bc.key / "out"
    assert sorted(p.name for p in stored.iterdir()) == ["anchor.pt", "history.jsonl.gz"]
    assert (stored / "history.jsonl.gz").stat().st_size < len(rows) / 3
    assert ledger.status(bc.key) == "done"
    copy = Ledger(tmp_path / "other", Storage(tmp_path / "storage")).fetch_outputs(bc.key)
    assert (copy / "history.jsonl").read_text() == rows
    (stored / "history.jsonl.gz").write_bytes(gzip.compress(rows.replace("1.0", "2.0").encode()))
    assert ledger.state(bc.key)[0] == "stale"


def test_a_plan_of_the_wrong_shape_is_one_line(tmp_path):
    ledger = Ledger(tmp_path)
    for payload in ("[]", "null", json.dumps({"format": 1, "stages": 5})):
        (tmp_path / "sweep.json").write_text(payload)
        with pytest.raises(SweepError, match="is not a readable sweep plan"):
            ledger.load_plan()


# ------------------------------------------------------------------------------- --budget


@pytest.mark.parametrize(("text", "seconds"), [("2h30m", 9000), ("45m", 2700), ("90s", 90),
                                               ("1.5h", 5400), ("1h 5m 3s", 3903)])
def test_budget_durations(text, seconds):
    assert parse_duration(text, "--budget") == seconds


@pytest.mark.parametrize("text", ["", "2x", "0m", "-5m", "h", "400d"])
def test_bad_budget_durations_are_refused(text):
    with pytest.raises(typer.BadParameter):
        parse_duration(text, "--budget")


def test_the_tracking_experiment_is_model_training_and_the_parent_says_what_it_holds(tmp_path):
    """MLflow 3's experiment kind (the UI opens on the runs table) and a parent run named by
    its grids, scale and storage."""
    import mlflow


    ledger = Ledger(tmp_path / "work", Storage(tmp_path / "storage"))
    plan = _plan()
    ledger.save_plan(plan)
    SweepTracking(str(tmp_path / "ml.db"), plan, ledger).close("FINISHED")
    client = mlflow.MlflowClient(f"sqlite:///{tmp_path / 'ml.db'}")
    experiment = client.get_experiment_by_name("sweeps")
    assert experiment.tags[EXPERIMENT_KIND_TAG] == EXPERIMENT_KIND
    (parent,) = client.search_runs([experiment.experiment_id])
    assert parent.info.run_name == (f"human-data-scaling @ smoke: "
                                    f"{(tmp_path / 'storage').resolve()}")


def test_a_local_view_of_storage_holds_its_done_stages_as_done(tmp_path):
    """What the reports read (`report --storage`): records and outputs in a local sweep
    directory, compressed histories plain again, every done stage still done there."""

    plan = _plan()
    ledger = Ledger(tmp_path / "work", Storage(tmp_path / "storage"))
    ledger.save_plan(plan)
    bc = _node(plan, "bc")
    out = ledger.prepare(bc)
    (out / "history.jsonl").write_text('{"epoch": 1}\n' * 50)
    (out / "anchor.pt").write_bytes(b"w")
    ledger.mark_done(bc, {}, 1.0, {})
    view = storage_view(str(tmp_path / "storage"), tmp_path / "view")
    assert Ledger(view).state(bc.key, ("history.jsonl",)) == ("done", "")
    assert (view / "stages" / bc.key / "out" / "history.jsonl").read_text().count("\n") == 50
    assert Ledger(view).status(_node(plan, "demos").key) == "missing"


def test_a_store_given_as_a_uri_is_copied_into_the_working_copy_and_checked(tmp_path):
    """A cluster needs no shared disk: the plan records the store's URI, planning and each
    worker copy it into their working copy, and a copy whose content is not the plan's is
    refused."""

    fractions = (0.67, 0.0, 0.33)
    write_store(_scenes_with_crossings(fractions), tmp_path / "store", fractions=fractions)
    (tmp_path / "tiny.toml").write_text(TINY_SCALE)
    uri = (tmp_path / "store").as_uri()
    plan, ledger, _ = plan_sweep(SweepRequest("human-data-scaling", uri, str(tmp_path /
                                              "tiny.toml"), 1, tmp_path / "work",
                                              storage=str(tmp_path / "storage")))
    assert plan.store == uri
    worker = Ledger(tmp_path / "node", Storage(tmp_path / "storage"))
    local = working_store(plan, worker)
    assert local.is_relative_to(tmp_path / "node") and (local / "_manifest.json").exists()
    other = type(plan)(plan.grids, plan.scale, plan.store, "f" * 64, plan.scale_spec,
                       plan.cells, plan.stages)
    with pytest.raises(SweepError, match="content digest"):
        working_store(other, Ledger(tmp_path / "node-2", Storage(tmp_path / "storage")))


def test_storage_lost_while_a_stage_publishes_is_one_line(tmp_path):
    """Storage gone in the middle (here its folder replaced by a file, as an unmounted or
    revoked bucket): the publish fails with one line naming the object, nothing is marked
    done."""
    import shutil

    plan = _plan()
    storage_root = tmp_path / "storage"
    ledger = Ledger(tmp_path / "work", Storage(storage_root))
    ledger.save_plan(plan)
    bc = _node(plan, "bc")
    (ledger.prepare(bc) / "anchor.pt").write_bytes(b"w")
    shutil.rmtree(storage_root)
    storage_root.write_text("gone")
    with pytest.raises(StorageError, match=f"cannot write stages/{bc.key}/out/anchor.pt"):
        ledger.mark_done(bc, {}, 1.0, {})
    storage_root.unlink()
    assert ledger.done_record(bc.key) is None  # nothing was marked done
