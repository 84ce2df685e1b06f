"""Checkpoints (atomic, layout/grid checks) and the MLflow logger on a SQLite backend."""

from __future__ import annotations

import pytest
import torch

import experiments.pipeline.tracking as tracking
from experiments.pipeline.checkpoints import CheckpointError, load_checkpoint, save_checkpoint
from experiments.pipeline.tracking import (
    Logger,
    MLflowLogger,
    NoOpLogger,
    flatten_params,
    resolve_tracking_uri,
)

LAYOUT = {"version": 1, "ego": [0, 11], "partners": [11, 228], "roads": [228, 1124]}
GRID = {"bins": [51, 51, 127], "low": [-3.5, -0.1, -0.5236], "high": [3.5, 0.1, 0.5236]}


def _save(path, **overrides):
    kwargs = dict(kind="bc", state_dict={"w": torch.arange(6.0)}, spec={"lr": 1e-4},
                  obs_layout=LAYOUT, action_grid=GRID)
    kwargs.update(overrides)
    return save_checkpoint(path, **kwargs)


def test_checkpoint_round_trip(tmp_path):
    path = _save(tmp_path / "a" / "ckpt.pt", extra={"epoch": 3})
    ckpt = load_checkpoint(path, kind="bc", obs_layout=LAYOUT, action_grid=GRID)
    torch.testing.assert_close(ckpt.state_dict["w"], torch.arange(6.0))
    assert ckpt.spec == {"lr": 1e-4} and ckpt.extra == {"epoch": 3}
    assert "torch" in ckpt.versions and "git_revision" in ckpt.versions
    assert [p.name for p in path.parent.iterdir()] == ["ckpt.pt"]


def test_checkpoint_mismatches_are_clear(tmp_path):
    path = _save(tmp_path / "c.pt")
    with pytest.raises(CheckpointError, match="observation layout differs.*roads"):
        load_checkpoint(path, obs_layout={**LAYOUT, "roads": [228, 900]})
    with pytest.raises(CheckpointError, match="action grid differs.*bins"):
        load_checkpoint(path, action_grid={**GRID, "bins": [21, 21, 31]})
    with pytest.raises(CheckpointError, match="'bc' checkpoint, expected 'ppo'"):
        load_checkpoint(path, kind="ppo")
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="cannot read checkpoint"):
        load_checkpoint(tmp_path / "junk.pt")


def test_failed_save_keeps_the_old_checkpoint(tmp_path):
    path = _save(tmp_path / "c.pt")
    before = path.read_bytes()
    with pytest.raises(TypeError):
        _save(path, state_dict=None)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["c.pt"]


def test_tracking_uri_resolution(tmp_path):
    assert resolve_tracking_uri(str(tmp_path / "t.db")) == f"sqlite:///{tmp_path / 't.db'}"
    assert resolve_tracking_uri("http://host:5000") == "http://host:5000"
    assert flatten_params({"a": {"b": 1, "c": {"d": "x"}}, "e": 2.5}) == {
        "a.b": "1", "a.c.d": "x", "e": "2.5"}


def test_mlflow_logger_on_sqlite(tmp_path):
    import mlflow

    db = tmp_path / "mlflow.db"
    logger = MLflowLogger(str(db), experiment="unit", run_name="r1", tags={"cell": "a"})
    logger.log_params({"ppo": {"lr": 0.001, "clip": 0.2}})
    for step in range(3):
        logger.log_metrics({"score": step / 10, "nan_is_dropped": float("nan")}, step=step)
    artifact = tmp_path / "table.md"
    artifact.write_text("| a |\n")
    logger.log_artifact(artifact)
    logger.close()
    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{db}")
    run = client.get_run(logger.run_id)
    assert run.info.status == "FINISHED"
    assert run.data.params["ppo.lr"] == "0.001" and run.data.tags["cell"] == "a"
    history = client.get_metric_history(logger.run_id, "score")
    assert [(m.step, m.value) for m in history] == [(0, 0.0), (1, 0.1), (2, 0.2)]
    assert "nan_is_dropped" not in run.data.metrics
    assert [a.path for a in client.list_artifacts(logger.run_id)] == ["table.md"]


def test_both_loggers_have_the_protocol_s_methods_and_the_noop_one_writes_nothing(
        tmp_path, monkeypatch):
    import inspect

    wanted = {name: inspect.signature(getattr(Logger, name)) for name in dir(Logger)
              if not name.startswith("_")}
    assert set(wanted) == {"log_params", "log_metrics", "log_artifact", "log_json", "set_tags",
                           "close"}
    for cls in (NoOpLogger, MLflowLogger):
        got = {name: inspect.signature(getattr(cls, name)) for name in wanted}
        assert got == wanted, cls.__name__
    artifact = tmp_path / "table.md"
    artifact.write_text("| a |\n")
    monkeypatch.chdir(tmp_path)
    logger = NoOpLogger()
    results = [logger.log_params({"a": 1}), logger.log_metrics({"b": 2.0}, step=0),
               logger.set_tags({"c": "d"}), logger.log_artifact(artifact),
               logger.log_json("x.json", {"e": 1}), logger.close()]
    assert results == [None] * 6
    assert list(tmp_path.iterdir()) == [artifact] and artifact.read_text() == "| a |\n"


@pytest.fixture
def listening_socket():
    """A TCP port that accepts connections (the kernel's backlog does) and never answers."""
    import socket

    with socket.create_server(("127.0.0.1", 0)) as server:
        yield f"http://127.0.0.1:{server.getsockname()[1]}"


@pytest.mark.timeout(120)  # a hang guard, not a speed check: the message names the limit
def test_tracking_server_that_never_answers_is_refused_in_seconds(listening_socket, monkeypatch):
    monkeypatch.setattr(tracking, "CONNECT_TIMEOUT_S", 0.5)
    with pytest.raises(tracking.TrackingError, match="did not answer within 0.5 s"):
        tracking.check_reachable(listening_socket)


def test_tracking_server_answering_any_status_passes_and_a_closed_port_is_refused():
    import http.server
    import socket
    import threading


    class NotFound(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            self.send_error(404)

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), NotFound)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        tracking.check_reachable(f"http://127.0.0.1:{server.server_address[1]}/")
    finally:
        server.shutdown()
        server.server_close()
    with socket.create_server(("127.0.0.1", 0)) as probe:
        closed = probe.getsockname()[1]
    with pytest.raises(tracking.TrackingError, match=r"cannot reach the MLflow server \(Conn"):
        tracking.check_reachable(f"http://127.0.0.1:{closed}")


def test_unreadable_checkpoints_are_named_for_what_they_are(tmp_path):
    """A text file is named as no checkpoint (not passed on with torch's advice to load it with
    weights_only=False), and a directory as a directory (not as missing)."""
    import pickle

    text = tmp_path / "notes.txt"
    text.write_text("hello\n")
    pickled = tmp_path / "obj.pkl"
    pickled.write_bytes(pickle.dumps({"a": 1}))
    good = tmp_path / "z.pt"
    torch.save({"a": torch.zeros(100)}, good)
    cut = tmp_path / "cut.pt"
    cut.write_bytes(good.read_bytes()[:300])
    for path, reason in ((text, "not a checkpoint"), (pickled, "not a checkpoint"),
                         (cut, "damaged"), (tmp_path, "is a directory")):
        with pytest.raises(CheckpointError, match=reason) as caught:
            load_checkpoint(path)
        assert "weights_only" not in str(caught.value)
        assert "does not exist" not in str(caught.value)
