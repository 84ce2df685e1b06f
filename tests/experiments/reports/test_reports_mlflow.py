"""`spiced report tables|figures --tracking-uri`: the tables and figures land as
artifacts of the sweep's parent run on a real MLflow SQLite backend, every table value as a
metric of that run."""

from __future__ import annotations

import pytest

from experiments.pipeline.tracking import SweepTracker
from experiments.reports.report import build_report
from experiments.reports.tracking import MAX_METRIC_NAME, log_tables, metric_name, metric_part
from sweeps.results import load_study
from tests.cli_helpers import assert_clean_error, spiced
from tests.sweep_factory import write_tiny_sweep


def _client(db):
    import mlflow

    return mlflow.MlflowClient(f"sqlite:///{db}")


def _sweep_runs(db) -> list:
    client = _client(db)
    experiment = client.get_experiment_by_name("sweeps")
    return [r for r in client.search_runs([experiment.experiment_id])
            if r.data.tags.get("spiced.role") == "sweep"]


def _artifacts(db, run_id: str) -> list[str]:
    return sorted(a.path for a in _client(db).list_artifacts(run_id, "report"))


def test_metric_names_are_sanitised_for_mlflow():
    assert metric_name("human-data", "30 min · λ=0.075", "hr_score") == (
        "report/human-data/30 min - lambda_0.075/hr_score")
    assert metric_part("HR − SP at-fault (pp)") == "HR - SP at-fault _pp"
    assert metric_part("../") == "_" and metric_part("") == "_"
    long = metric_name("t", "x" * 400, "c")
    assert len(long) == MAX_METRIC_NAME and long != metric_name("t", "x" * 399 + "y", "c")


def test_report_logs_tables_and_figures_into_the_sweeps_parent_run(tmp_path):
    sweep = write_tiny_sweep(tmp_path / "sweep")
    db = tmp_path / "mlflow.db"
    # The parent run exactly as the sweep driver opens it (sweeps.driver.SweepTracking).
    tracker = SweepTracker(str(db), sweep, {"spiced.grids": "human-data-scaling"})
    tracker.close("FINISHED")
    out = tmp_path / "report"
    proc = spiced("report", "tables", sweep, "--out", out, "--tracking-uri", db)
    assert proc.returncode == 0, proc.stderr
    assert f"logged to MLflow run {tracker.parent_id}" in proc.stdout
    proc = spiced("report", "figures", sweep, "--out", out, "--tracking-uri", db)
    assert proc.returncode == 0, proc.stderr
    (parent,) = _sweep_runs(db)
    assert parent.info.run_id == tracker.parent_id
    assert _artifacts(db, parent.info.run_id) == [
        "report/anchor_curves.png", "report/delta_v.png", "report/human_data_scaling.png",
        "report/tables.csv", "report/tables.md", "report/tables.tex",
        "report/training_curves.png"]
    local = _client(db).download_artifacts(parent.info.run_id, "report/tables.md",
                                           str(tmp_path / "downloaded"))
    assert open(local).read() == (out / "tables.md").read_text()
    metrics = parent.data.metrics
    # tests/experiments/reports/test_reports.py works these out by hand: HR score 0.75 (30 min) and
    # 0.5 (lambda 0).
    assert metrics[metric_name("human-data", "30 min · λ=0.075", "hr_score")] == (
        pytest.approx(0.75))
    assert metrics[metric_name("human-data", "λ=0 (no anchor)", "hr_score")] == (
        pytest.approx(0.5))
    assert metrics[metric_name("human-data", "30 min · λ=0.075", "hr_score") + "/paper"] == (
        pytest.approx(0.968))
    comparison = metric_name("human-data-comparisons", "30 min · λ=0.075 − λ=0 (no anchor)",
                             "d_hr_score")
    assert metrics[comparison] == pytest.approx(0.25)
    assert sum(k.startswith("report/severity/") for k in metrics) >= 12


def test_an_untracked_sweep_gets_a_parent_run_and_a_bad_uri_is_refused_first(tmp_path):
    sweep = write_tiny_sweep(tmp_path / "sweep")
    db = tmp_path / "mlflow.db"
    (logged,) = log_tables(str(db), [sweep], build_report(load_study([sweep])))
    assert logged["created"]
    (parent,) = _sweep_runs(db)
    assert parent.info.run_id == logged["run_id"] and parent.info.status == "FINISHED"
    assert parent.data.tags["spiced.sweep_dir"] == str(sweep.resolve())
    assert _artifacts(db, parent.info.run_id) == ["report/tables.csv", "report/tables.md",
                                                  "report/tables.tex"]
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    out = tmp_path / "never"
    assert_clean_error(spiced("report", "tables", sweep, "--out", out, "--tracking-uri",
                              blocker / "mlflow.db"), "--tracking-uri")
    assert not out.exists()


@pytest.mark.slow
def test_report_into_a_real_sweeps_parent_run(finished_sweep, tmp_path):
    """The session's tiny sweep, run by the driver with tracking (a copy of its database)."""
    import shutil

    out, db, _ = finished_sweep
    shutil.copy(db, tmp_path / "mlflow.db")
    db = tmp_path / "mlflow.db"
    (before,) = _sweep_runs(db)
    report = tmp_path / "report"
    for command in ("tables", "figures"):
        proc = spiced("report", command, out, "--out", report, "--tracking-uri", db)
        assert proc.returncode == 0, proc.stderr
    (parent,) = _sweep_runs(db)
    assert parent.info.run_id == before.info.run_id
    names = _artifacts(db, parent.info.run_id)
    assert {"report/tables.md", "report/tables.tex", "report/tables.csv"} <= set(names)
    assert any(n.endswith(".png") for n in names)
    assert any(k.startswith("report/human-data/") for k in parent.data.metrics)
