"""A report into MLflow: tables and figures as artifacts of each sweep's parent run, every table
value as a metric of that run.

The parent run is the one `experiments.pipeline.tracking.SweepTracker` opens for a sweep directory
(tags `spiced.sweep_dir` = the directory's absolute path, `spiced.role` = `sweep`, experiment
`sweeps`); a sweep run without tracking gets one made here with the same tags, so a later
tracked run of the sweep reuses it. Artifacts go under `report/`; metrics are named
`report/TABLE/ROW/COLUMN` (the mean, rates as fractions) with `.../ci95_low`, `.../ci95_high`,
`.../iqm` and `.../paper` beside it where the table has them, each part sanitised to the
characters MLflow allows in a metric name.
"""

from __future__ import annotations

import hashlib
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

from experiments.pipeline.tracking import (
    SWEEP_EXPERIMENT,
    TrackingError,
    _experiment_id,
    metric_items,
    open_client,
    opening_timeouts,
    resolve_tracking_uri,
)
from experiments.reports.render import FORMATS, RENDERERS, SUFFIX, Report

ARTIFACT_DIR = "report"
METRIC_PREFIX = "report"
MAX_METRIC_NAME = 250  # MLflow's SQL backends store keys of up to 250 characters
BATCH = 1000  # MLflow takes at most 1000 metrics per log_batch
SPELLED = {"λ": "lambda", "Δ": "delta", "−": "-", "–": "-", "·": "-", "×": "x", "±": "+-",
           "%": "pct", "≥": ">=", ">": "gt", "<": "lt"}


def metric_part(text: str) -> str:
    """One part of a metric name: the symbols the tables print spelled out, anything MLflow
    does not allow in a name (alphanumerics, _ - . space) as `_`, runs of those squeezed."""
    spelled = "".join(SPELLED.get(ch, ch) for ch in str(text))
    cleaned = re.sub(r"[^A-Za-z0-9_.\- ]+", "_", spelled)
    cleaned = re.sub(r"_+", "_", re.sub(r" +", " ", cleaned)).strip(" _")
    return cleaned if cleaned not in ("", ".", "..") else "_"


def metric_name(*parts: str) -> str:
    """`report/PART/PART...` within MLflow's length limit (a long name keeps a digest of the
    whole at its end, so distinct names stay distinct)."""
    name = "/".join([METRIC_PREFIX, *(metric_part(p) for p in parts)])
    if len(name) <= MAX_METRIC_NAME:
        return name
    digest = hashlib.sha256(name.encode()).hexdigest()[:10]
    return f"{name[:MAX_METRIC_NAME - 11]}~{digest}"


def report_metrics(report: Report) -> dict[str, float]:
    """Every value of the report's tables by metric name (module docstring)."""
    out: dict[str, float] = {}
    for table in report.tables:
        for row in table.rows:
            for col in table.columns:
                base = metric_name(table.key, row.label, col.key)
                value = row.values.get(col.key)
                est = value.estimate if value else None
                if est is not None:
                    out[base] = est.mean
                    if est.ci95 is not None:
                        out[f"{base}/ci95_low"], out[f"{base}/ci95_high"] = est.ci95
                    if est.iqm is not None:
                        out[f"{base}/iqm"] = est.iqm
                if (paper := row.paper.get(col.key)) is not None:
                    out[f"{base}/paper"] = paper.value
    return out


def sweep_identity(sweep_dir: Path | str) -> str:
    """What a sweep's parent run is tagged with: its directory, or its storage URI."""
    return str(sweep_dir) if "://" in str(sweep_dir) else str(Path(sweep_dir).resolve())


def find_parent(client, experiment_id: str, sweep_dir: Path | str) -> str | None:
    """The sweep's parent run id, or None when the sweep was never tracked at this URI."""
    path = sweep_identity(sweep_dir)
    found = client.search_runs([experiment_id], filter_string=(
        f"tags.`spiced.sweep_dir` = '{path}' and tags.`spiced.role` = 'sweep'"))
    return found[0].info.run_id if found else None


def _parent(client, experiment_id: str, sweep_dir: Path) -> tuple[str, bool]:
    """(run id, whether it was made here) of the sweep's parent run."""
    run_id = find_parent(client, experiment_id, sweep_dir)
    if run_id is not None:
        return run_id, False
    identity = sweep_identity(sweep_dir)
    run = client.create_run(experiment_id, run_name=identity.rstrip("/").rsplit("/")[-1], tags={
        "spiced.sweep_dir": identity, "spiced.role": "sweep"})
    client.set_terminated(run.info.run_id, status="FINISHED")
    return run.info.run_id, True


def log_to_sweeps(tracking_uri: str, sweep_dirs: Sequence[Path], artifacts: Sequence[Path],
                  metrics: Mapping[str, float]) -> list[dict]:
    """Log `artifacts` (under report/) and `metrics` into the parent run of each sweep; ->
    per sweep {sweep_dir, run_id, created}. Refused in one line when MLflow fails."""
    uri = resolve_tracking_uri(tracking_uri)
    client = open_client(uri)
    items = metric_items(metrics, 0)
    logged = []
    try:
        with opening_timeouts():
            experiment_id = _experiment_id(client, SWEEP_EXPERIMENT, uri)
            for sweep_dir in sweep_dirs:
                run_id, created = _parent(client, experiment_id, sweep_dir)
                for path in artifacts:
                    client.log_artifact(run_id, os.fspath(path), artifact_path=ARTIFACT_DIR)
                for start in range(0, len(items), BATCH):
                    client.log_batch(run_id, metrics=items[start:start + BATCH])
                logged.append({"sweep_dir": str(sweep_dir), "run_id": run_id,
                               "created": created})
    except TrackingError:
        raise
    except Exception as exc:  # mlflow raises many types; the user needs the URI and reason
        message = " ".join(str(exc).split())[:300] or type(exc).__name__
        raise TrackingError(f"cannot log the report to MLflow at {uri}: {message}") from exc
    return logged


def log_tables(tracking_uri: str, sweep_dirs: Sequence[Path], report: Report) -> list[dict]:
    """The report's tables as Markdown, LaTeX and CSV artifacts and its values as metrics of
    each sweep's parent run."""
    import tempfile


    with tempfile.TemporaryDirectory(prefix="spiced-report-") as folder:
        paths = []
        for fmt in FORMATS:
            path = Path(folder) / f"tables.{SUFFIX[fmt]}"
            path.write_text(RENDERERS[fmt](report))
            paths.append(path)
        return log_to_sweeps(tracking_uri, sweep_dirs, paths, report_metrics(report))


def log_figures(tracking_uri: str, sweep_dirs: Sequence[Path], paths: Sequence[Path]
                ) -> list[dict]:
    """The figure PNGs as artifacts of each sweep's parent run."""
    return log_to_sweeps(tracking_uri, sweep_dirs, paths, {})
