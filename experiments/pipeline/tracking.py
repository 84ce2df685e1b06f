"""Experiment tracking: a small Logger protocol, a no-op logger, and an MLflow logger.

Trainers take a `Logger` and never import mlflow; this is the only module that does. MLflow runs
on a SQLite backend with an absolute URI (the file store is gone in MLflow 3); artifacts go to a
folder beside the database.

Opening fails fast and in one line: an HTTP server must first answer one request within a few
seconds (MLflow itself would retry for minutes), a SQLite database's folder is probed for writing
(SQLAlchemy would retry), and the first requests run with few retries and a short timeout.
"""

from __future__ import annotations

import contextlib
import math
import os
import shlex
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

from experiments.pipeline.checkpoints import git_state
from sim.errors import SpicedError
from sim.files import nearest_existing, probe_writable

DEFAULT_TRACKING_DB = Path("runs") / "mlflow.db"


class TrackingError(SpicedError):
    """The tracking backend cannot be opened or written."""


class Logger(Protocol):
    """What trainers and evaluators report to; implementations decide where it goes."""

    def log_params(self, params: Mapping[str, Any]) -> None: ...

    def log_metrics(self, metrics: Mapping[str, float], step: int) -> None: ...

    def log_artifact(self, path: str | Path) -> None: ...

    def log_json(self, name: str, payload: Any) -> None: ...

    def set_tags(self, tags: Mapping[str, str]) -> None: ...

    def close(self, status: str = "FINISHED") -> None: ...


class NoOpLogger:
    """Discards everything (the default for tests and quick runs)."""

    def log_params(self, params: Mapping[str, Any]) -> None:
        pass

    def log_metrics(self, metrics: Mapping[str, float], step: int) -> None:
        pass

    def log_artifact(self, path: str | Path) -> None:
        pass

    def log_json(self, name: str, payload: Any) -> None:
        pass

    def set_tags(self, tags: Mapping[str, str]) -> None:
        pass

    def close(self, status: str = "FINISHED") -> None:
        pass


def _import_mlflow():
    """mlflow, with its INFO chatter (database creation and migration) kept off the terminal."""
    import logging

    import mlflow

    logging.getLogger("mlflow").setLevel(logging.WARNING)
    return mlflow


def sqlite_uri(db_path: str | Path) -> str:
    """`sqlite:////abs/path.db` for a database file (its folder is made when the run opens)."""
    return f"sqlite:///{Path(db_path).expanduser().resolve()}"


def resolve_tracking_uri(uri: str | None) -> str:
    """A user's `--tracking-uri`: None -> runs/mlflow.db; a bare path -> its SQLite URI."""
    if uri is None:
        return sqlite_uri(DEFAULT_TRACKING_DB)
    if "://" in uri:
        return uri
    return sqlite_uri(uri)


CONNECT_TIMEOUT_S = 3.0
# MLflow's own defaults (7 retries with backoff, 120 s per request) make an unreachable or
# silent server look like a hang; opening a run uses these unless the user set them.
OPENING_HTTP_ENV = {"MLFLOW_HTTP_REQUEST_MAX_RETRIES": "1", "MLFLOW_HTTP_REQUEST_TIMEOUT": "10",
                    "MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR": "1"}


def check_reachable(uri: str) -> None:
    """Refuse, in one line and within seconds, a tracking URI that cannot work: an HTTP(S)
    server that does not accept a connection or does not answer, or a SQLite database whose
    folder cannot be made or written. Makes the database's folder when absent."""
    from urllib.parse import urlparse

    parsed = urlparse(uri)
    if parsed.scheme in ("http", "https"):
        _check_server_answers(uri)
    elif parsed.scheme == "sqlite" and uri.startswith("sqlite:///"):
        _check_database_folder(Path(uri.removeprefix("sqlite:///")))


def _check_server_answers(uri: str) -> None:
    """One GET of the server's /health within CONNECT_TIMEOUT_S. Any HTTP answer passes (an
    auth proxy's 401 or a 404 included: the server is there, and MLflow reports what it
    says); refused are a server that cannot be reached and one that accepts but never answers,
    which MLflow's client would wait on for OPENING_HTTP_ENV's timeout per retry."""
    import ssl
    import urllib.error
    import urllib.request

    try:
        urllib.request.urlopen(uri.rstrip("/") + "/health", timeout=CONNECT_TIMEOUT_S).close()
    except urllib.error.HTTPError:
        return
    except (OSError, ValueError) as exc:
        # urllib wraps connection errors in URLError(reason=...); a read fails bare (and a bare
        # SSLError's `reason` is a string, not an exception).
        cause = exc.reason if isinstance(exc, urllib.error.URLError) else exc
        if isinstance(cause, ssl.SSLError):
            return  # it answered; MLflow's own TLS settings decide (MLFLOW_TRACKING_INSECURE_TLS)
        if isinstance(cause, TimeoutError):
            raise TrackingError(f"--tracking-uri {uri}: the MLflow server did not answer "
                                f"within {CONNECT_TIMEOUT_S:g} s") from exc
        reason = getattr(cause, "strerror", None) or str(cause) or type(cause).__name__
        raise TrackingError(f"--tracking-uri {uri}: cannot reach the MLflow server "
                            f"({reason})") from exc


def _check_database_folder(db: Path) -> None:
    if db.is_dir():
        raise TrackingError(f"--tracking-uri {db} is a directory, not a SQLite file")
    folder = nearest_existing(db.parent)
    if not folder.is_dir():
        raise TrackingError(f"--tracking-uri {db}: {folder} is not a directory")
    try:
        db.parent.mkdir(parents=True, exist_ok=True)
        probe_writable(db.parent)
    except OSError as exc:
        raise TrackingError(f"--tracking-uri {db}: cannot write in {db.parent} "
                            f"({exc.strerror or exc})") from exc


@contextlib.contextmanager
def opening_timeouts() -> Iterator[None]:
    """Few retries and a short timeout for MLflow's HTTP requests within (see OPENING_HTTP_ENV);
    a value the user set in the environment is kept."""
    added = {k: v for k, v in OPENING_HTTP_ENV.items() if k not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for key in added:
            os.environ.pop(key, None)


def open_client(uri: str):
    """An MlflowClient for a resolved URI, after `check_reachable`."""
    check_reachable(uri)
    return _import_mlflow().MlflowClient(tracking_uri=uri)


def run_tags(argv: Sequence[str] | None = None) -> dict[str, str]:
    """Tags every tracked command sets: the code's git revision, whether its tracked files had
    changes (`git_dirty` true/false) and the command line (`spiced ...`)."""
    rev, dirty = git_state()
    args = list(sys.argv[1:] if argv is None else argv)
    return {"git_revision": rev, "git_dirty": str(dirty).lower(),
            "command": shlex.join(["spiced", *args])}


def flatten_params(params: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """Nested dicts -> {"a.b": "value"} strings, as MLflow params want."""
    flat: dict[str, str] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten_params(value, prefix=f"{name}."))
        else:
            flat[name] = str(value)
    return flat


def metric_items(metrics: Mapping[str, float | None], step: int) -> list:
    """MLflow Metric entities of the finite values of `metrics` at `step`, stamped now (missing
    and non-finite values are left out: MLflow refuses NaN)."""
    from mlflow.entities import Metric

    now = int(time.time() * 1000)
    return [Metric(k, float(v), now, int(step)) for k, v in metrics.items()
            if v is not None and math.isfinite(float(v))]


class RunLogger:
    """Logs into one existing MLflow run: params (flattened), metrics per step, tags,
    artifacts."""

    def __init__(self, client, run_id: str, tracking_uri: str):
        self._client = client
        self.run_id = run_id
        self.tracking_uri = tracking_uri
        self.closed = False

    def log_params(self, params: Mapping[str, Any]) -> None:
        from mlflow.entities import Param

        flat = flatten_params(params)
        items = [Param(k, v[:6000]) for k, v in flat.items()]
        for start in range(0, len(items), 100):
            self._client.log_batch(self.run_id, params=items[start : start + 100])

    def log_metrics(self, metrics: Mapping[str, float], step: int) -> None:
        items = metric_items(metrics, step)
        if items:
            self._client.log_batch(self.run_id, metrics=items)

    def log_artifact(self, path: str | Path) -> None:
        path = Path(path)
        if path.is_dir():
            self._client.log_artifacts(self.run_id, os.fspath(path), artifact_path=path.name)
        else:
            self._client.log_artifact(self.run_id, os.fspath(path))

    def log_json(self, name: str, payload: Any) -> None:
        """`payload` as the JSON artifact `name` (e.g. "summary.json")."""
        import json

        with tempfile.TemporaryDirectory(prefix="spiced-artifact-") as folder:
            path = Path(folder) / name
            path.write_text(json.dumps(payload, indent=2, default=str))
            self._client.log_artifact(self.run_id, os.fspath(path))

    def set_tags(self, tags: Mapping[str, str]) -> None:
        for key, value in tags.items():
            self._client.set_tag(self.run_id, key, str(value))

    def close(self, status: str = "FINISHED") -> None:
        """End the run with `status` (FINISHED, FAILED, KILLED); later calls do nothing."""
        if not self.closed:
            self._client.set_terminated(self.run_id, status=status)
            self.closed = True


class MLflowLogger(RunLogger):
    """A new MLflow run in an experiment (created with the experiment when absent), or with
    `run_id` an existing run continued (marked RUNNING again), as a resumed training does."""

    def __init__(self, tracking_uri: str | None, experiment: str, run_name: str | None = None,
                 tags: Mapping[str, str] | None = None, run_id: str | None = None):
        uri = resolve_tracking_uri(tracking_uri)
        client = open_client(uri)
        try:
            with opening_timeouts():
                if run_id is not None:
                    client.update_run(run_id, status="RUNNING")
                    for key, value in (tags or {}).items():
                        client.set_tag(run_id, key, str(value))
                else:
                    experiment_id = _experiment_id(client, experiment, uri)
                    run_id = client.create_run(experiment_id, run_name=run_name,
                                               tags={k: str(v) for k, v in
                                                     (tags or {}).items()}).info.run_id
        except Exception as exc:  # mlflow raises many types; the user needs the URI and reason
            raise TrackingError(f"cannot open MLflow tracking at {uri}: "
                                f"{_short(exc)}") from exc
        super().__init__(client, run_id, uri)


SWEEP_EXPERIMENT = "sweeps"
SUPERSEDED = "spiced.superseded"  # "true" on a stage's child run of an earlier attempt
ATTEMPT = "spiced.attempt"  # which attempt of its stage a child run logged
# MLflow 3 tells model training from GenAI work by this experiment tag; its UI opens a
# training experiment on the runs table.
EXPERIMENT_KIND_TAG = "mlflow.experimentKind"
EXPERIMENT_KIND = "custom_model_development"


def _attempt_text(attempt: tuple[str, float]) -> str:
    return f"{attempt[0]} ({attempt[1]:g} s)"


def _of_attempt(run, attempt: tuple[str, float]) -> bool:
    """Whether a finished child run logged this attempt: by its tag, or for a child logged
    before the tag existed, by having been created after the attempt finished."""
    import calendar
    import time

    tagged = run.data.tags.get(ATTEMPT)
    if tagged is not None:
        return tagged == _attempt_text(attempt)
    try:
        finished_s = calendar.timegm(time.strptime(attempt[0], "%Y-%m-%dT%H:%M:%SZ"))
    except ValueError:
        return True
    return run.info.start_time >= finished_s * 1000


class SweepTracker:
    """The MLflow side of a sweep: one parent run per sweep directory, reopened when the sweep
    resumes (never a second one), and one child run per finished stage, logged at most once.

    Only the sweep's driver process uses it (SQLite does not take many writers). A child run
    left unfinished by a killed driver is deleted and logged again, and a stage that ran
    again gets a new child (the earlier one tagged `spiced.superseded=true`), so every stage
    ends with exactly one finished child run that is not superseded: its latest attempt's.
    """

    def __init__(self, tracking_uri: str | None, sweep_dir: Path | str,
                 tags: Mapping[str, str]):
        """`sweep_dir`: what the parent run stands for, a sweep directory or (a sweep in
        storage) its storage URI."""
        self.uri = resolve_tracking_uri(tracking_uri)
        self.sweep_dir = (str(sweep_dir) if "://" in str(sweep_dir)
                          else str(Path(sweep_dir).resolve()))
        self._client = open_client(self.uri)
        try:
            with opening_timeouts():
                self._experiment = _experiment_id(self._client, SWEEP_EXPERIMENT, self.uri)
                self.parent_id = self._open_parent(
                    tags.get("spiced.parent_name") or self.sweep_dir.rstrip("/").rsplit("/")[-1],
                    tags)
                self._client.update_run(self.parent_id, status="RUNNING")
        except TrackingError:
            raise
        except Exception as exc:  # mlflow raises many types; the user needs the URI and reason
            raise TrackingError(f"cannot open MLflow tracking at {self.uri}: "
                                f"{_short(exc)}") from exc

    def _open_parent(self, name: str, tags: Mapping[str, str]) -> str:
        found = self._client.search_runs(
            [self._experiment],
            filter_string=f"tags.`spiced.sweep_dir` = '{self.sweep_dir}' and "
                          f"tags.`spiced.role` = 'sweep'")
        if found:
            run_id = found[0].info.run_id
            self.set_tags(tags, run_id)
            if found[0].info.run_name != name:
                self._client.update_run(run_id, name=name)
            return run_id
        run = self._client.create_run(self._experiment, run_name=name, tags={
            **{k: str(v) for k, v in tags.items()}, "spiced.sweep_dir": self.sweep_dir,
            "spiced.role": "sweep"})
        return run.info.run_id

    def set_tags(self, tags: Mapping[str, str], run_id: str | None = None) -> None:
        for key, value in tags.items():
            self._client.set_tag(run_id or self.parent_id, key, str(value))

    def stage_runs(self) -> dict[str, list]:
        """Child runs of the sweep by stage key (active ones only)."""
        runs = self._client.search_runs(
            [self._experiment], filter_string=f"tags.mlflow.parentRunId = '{self.parent_id}'",
            max_results=50000)
        by_key: dict[str, list] = {}
        for run in runs:
            by_key.setdefault(run.data.tags.get("spiced.stage_key", ""), []).append(run)
        return by_key

    def log_stage(self, key: str, params: Mapping[str, Any], tags: Mapping[str, str],
                  curve: list[tuple[int, Mapping[str, float]]], final: Mapping[str, float],
                  artifacts: list[Path], existing: list | None = None,
                  attempt: tuple[str, float] = ("", 0.0)) -> bool:
        """One finished child run for a stage's attempt (`attempt`: its done record's
        finished_at and duration_s) unless it has one; -> whether it logged. Finished children
        of earlier attempts are tagged `spiced.superseded=true`."""
        existing = existing if existing is not None else self.stage_runs().get(key, [])
        live = [run for run in existing if run.data.tags.get(SUPERSEDED) != "true"]
        finished = [run for run in live if run.info.status == "FINISHED"]
        if any(_of_attempt(run, attempt) for run in finished):
            return False
        for run in finished:
            self._client.set_tag(run.info.run_id, SUPERSEDED, "true")
        for run in live:  # half-logged by a driver that was killed
            if run.info.status != "FINISHED":
                self._client.delete_run(run.info.run_id)
        # A name unique within the parent after any reruns: later attempts are numbered.
        name = tags.get("spiced.stage", key)
        attempts = len([r for r in existing if r.info.status == "FINISHED"]) + 1
        run = self._client.create_run(self._experiment,
                                      run_name=name if attempts == 1 else
                                      f"{name} (attempt {attempts})",
                                      tags={**{k: str(v) for k, v in tags.items()},
                                            "mlflow.parentRunId": self.parent_id,
                                            "spiced.stage_key": key,
                                            ATTEMPT: _attempt_text(attempt)})
        child = RunLogger(self._client, run.info.run_id, self.uri)
        child.log_params(params)
        for step, row in curve:
            child.log_metrics(row, step)
        child.log_metrics(final, step=curve[-1][0] if curve else 0)
        for path in artifacts:
            if path.exists():
                child.log_artifact(path)
        child.close()
        return True

    def close(self, status: str = "FINISHED") -> None:
        self._client.set_terminated(self.parent_id, status=status)


def _short(exc: Exception) -> str:
    """An exception's message on one line, cut to 300 characters (MLflow's are pages long)."""
    return " ".join(str(exc).split())[:300] or type(exc).__name__


def _experiment_id(client, name: str, uri: str) -> str:
    """The experiment's id (made when absent), tagged as model training (MLflow 3's
    experiment kind), so that MLflow's UI opens on its runs table, not on GenAI traces."""
    found = client.get_experiment_by_name(name)
    if found is not None:
        if found.tags.get(EXPERIMENT_KIND_TAG) != EXPERIMENT_KIND:
            client.set_experiment_tag(found.experiment_id, EXPERIMENT_KIND_TAG, EXPERIMENT_KIND)
        return found.experiment_id
    location = None
    if uri.startswith("sqlite:///"):
        db = Path(uri.removeprefix("sqlite:///"))
        location = db.with_name(db.stem + "-artifacts").as_uri()
    return client.create_experiment(name, artifact_location=location,
                                    tags={EXPERIMENT_KIND_TAG: EXPERIMENT_KIND})
