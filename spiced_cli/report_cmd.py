"""`spiced report tables|figures|map-pilot SWEEP_DIR...`: the paper's tables and figures, and
the map-scaling pilot's page, from sweeps."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import typer

from experiments.pipeline import limits
from experiments.pipeline.checkpoints import git_revision
from experiments.pipeline.tracking import check_reachable, resolve_tracking_uri
from sim.errors import SpicedError
from spiced_cli.options import (
    WEIGHTING_HELP,
    JsonFlag,
    Overwrite,
    check_output,
    plural,
    print_json,
)
from spiced_cli.progress import status

report_app = typer.Typer(help="Reports: the paper's tables and figures from sweep directories.",
                         no_args_is_help=True)
SweepDirs = Annotated[list[Path] | None, typer.Argument(
    help="Sweep directories (each holds sweep.json and stages/).")]
StorageUris = Annotated[list[str] | None, typer.Option(
    "--storage", metavar="URI",
    help="A sweep's storage (sweep --storage) to report on, instead of or beside sweep "
         "directories (repeatable); what the reports read is fetched into "
         "runs/storage-cache/.")]
TrackingUri = Annotated[str | None, typer.Option(
    "--tracking-uri", help="MLflow tracking URI or SQLite file: also log the report into each "
    "sweep's parent run (artifacts under report/, every table value as a metric).")]


def _sources(sweep_dirs: list[Path] | None, storage: list[str] | None
             ) -> tuple[list[Path], list[str]]:
    """(local sweep directories to read, the names the report gives them): each storage URI
    is read through a local view of it (sweeps.results.storage_view)."""
    if not sweep_dirs and not storage:
        raise typer.BadParameter("give sweep directories or --storage URI")
    from sweeps.results import storage_view
    from sweeps.storage import storage_cache

    dirs, names = list(sweep_dirs or []), [str(d) for d in sweep_dirs or []]
    for uri in storage or []:
        with status(f"fetching what the reports read from {uri}"):
            dirs.append(storage_view(uri, storage_cache(uri)))
        names.append(uri)
    return dirs, names


def _study(sweep_dirs: list[Path], names: list[str] | None = None):
    from sweeps.results import finished_evaluations, load_study

    study = load_study(sweep_dirs, names)
    if finished_evaluations(study) == 0:
        raise SpicedError(f"no finished evaluation in {', '.join(map(str, sweep_dirs))}")
    return study


def _check_outputs(paths: list[Path], overwrite: bool, sweep_dirs: list[Path]) -> None:
    """The output rule for each file a report writes into --out, before the sweeps are read
    (the sweep directories' own records are inputs, never replaced)."""
    inputs = [d / name for d in sweep_dirs for name in ("sweep.json", "stages")]
    for path in paths:
        check_output(path, overwrite=overwrite, flag="--out", inputs=inputs)


@report_app.command("tables")
def tables(
    sweep_dirs: SweepDirs = None,
    fmt: Annotated[Literal["md", "latex", "csv"], typer.Option(
        "--format", help="Markdown, LaTeX or CSV.")] = "md",
    out: Annotated[Path | None, typer.Option(
        "--out", help="Directory to write tables.md|tex|csv into (default: print).")] = None,
    weighting: Annotated[Literal["agents", "scenes"], typer.Option(
        "--weighting", help=WEIGHTING_HELP)] = "agents",
    overwrite: Overwrite = False,
    tracking_uri: TrackingUri = None,
    storage: StorageUris = None,
    json_output: JsonFlag = False,
) -> None:
    """The paper's tables from the sweeps' per-episode evaluation records.

    The mean over runs with its 95 % interval (each table says its weighting and intervals),
    paired comparisons, the best per column in bold, the paper's numbers beside ours, every
    unfinished stage named. With --tracking-uri, all three formats and every value go to MLflow.
    """
    from experiments.reports.report import (
        build_report,
        check_format,
        render_report,
        tables_path,
        write_text_atomic,
    )

    check_format(fmt)
    _check_tracking(tracking_uri)
    sweep_dirs, names = _sources(sweep_dirs, storage)
    if out is not None:
        _check_outputs([tables_path(out, fmt)], overwrite, sweep_dirs)
    with status("reading the sweeps' records", quiet=json_output):
        report = build_report(_study(sweep_dirs, names), weighting)
    text = render_report(report, fmt)
    path = None if out is None else tables_path(out, fmt)
    if path is not None:
        write_text_atomic(path, text)
    logged = _log(tracking_uri, _tracked(sweep_dirs, names, storage), report=report,
                  quiet=json_output)
    if json_output:
        print_json({"out": None if path is None else str(path), "format": fmt,
                    "tables": len(report.tables), "unfinished": len(report.unfinished),
                    "mlflow": logged, **({"text": text} if path is None else {})})
    elif path is None:
        print(text, end="")
    else:
        print(f"wrote {path} ({plural(len(report.tables), 'table')}, "
              f"{plural(len(report.unfinished), 'unfinished stage')})")
    if not json_output:
        _print_logged(logged)


def _tracked(sweep_dirs: list[Path], names: list[str], storage: list[str] | None) -> list:
    """What each sweep's parent run is known by: its directory, or its storage URI."""
    stored = set(storage or [])
    return [name if name in stored else d for d, name in zip(sweep_dirs, names, strict=True)]


def _check_tracking(tracking_uri: str | None) -> None:
    """Refuse an unusable tracking URI before any work
    (experiments.pipeline.tracking.check_reachable)."""
    if tracking_uri is not None:
        check_reachable(resolve_tracking_uri(tracking_uri))


def _log(tracking_uri: str | None, sweep_dirs: list[Path], report=None, figures=None,
         quiet: bool = False) -> list[dict]:
    """Log the report's tables or the figures into MLflow when a tracking URI is given."""
    if tracking_uri is None:
        return []
    from experiments.reports.tracking import log_figures, log_tables

    with status("logging the report to MLflow", quiet=quiet):
        if report is not None:
            return log_tables(tracking_uri, sweep_dirs, report)
        return log_figures(tracking_uri, sweep_dirs, figures or [])


def _print_logged(logged: list[dict]) -> None:
    for entry in logged:
        made = " (made: the sweep was not tracked there)" if entry["created"] else ""
        print(f"logged to MLflow run {entry['run_id']} of {entry['sweep_dir']}{made}")


@report_app.command("figures")
def figures(
    sweep_dirs: SweepDirs = None,
    out: Annotated[Path | None, typer.Option(
        "--out", help="Directory for the PNGs (default: FIRST_SWEEP_DIR/report).")] = None,
    overwrite: Overwrite = False,
    tracking_uri: TrackingUri = None,
    storage: StorageUris = None,
    json_output: JsonFlag = False,
) -> None:
    """The paper's figures as PNG files.

    Human-data and map scaling, delta-v ECDF and survival, anchor and PPO training curves.
    """
    from experiments.reports.report import figure_paths, write_figures

    _check_tracking(tracking_uri)
    sweep_dirs, names = _sources(sweep_dirs, storage)
    out = out if out is not None else sweep_dirs[0] / "report"
    _check_outputs(figure_paths(out), overwrite, sweep_dirs)
    with status("reading the sweeps' records", quiet=json_output):
        study = _study(sweep_dirs, names)
    with status("drawing figures", quiet=json_output):
        written, skipped = write_figures(study, out)
    unfinished = study.unfinished()
    logged = _log(tracking_uri, _tracked(sweep_dirs, names, storage), figures=written,
                  quiet=json_output)
    if json_output:
        print_json({"out": str(out), "written": [str(p) for p in written], "no_data": skipped,
                    "unfinished": len(unfinished), "mlflow": logged})
        return
    _print_logged(logged)
    for path in written:
        print(f"wrote {path}")
    if skipped:
        print(f"no data for: {', '.join(skipped)}")
    if unfinished:
        print(f"{len(unfinished)} stages unfinished (named in `spiced report tables`); "
              "their cells are drawn from finished stages only and marked incomplete")


@report_app.command("map-pilot")
def map_pilot(
    sweep_dirs: SweepDirs = None,
    out: Annotated[Path, typer.Option(
        "--out", help="Directory to write index.md into (e.g. docs/results/map-pilot).")
    ] = Path("docs/results/map-pilot"),
    overwrite: Overwrite = False,
    storage: StorageUris = None,
    json_output: JsonFlag = False,
) -> None:
    """The map-scaling pilot's page: the map-pilot table of each sweep (one sweep per
    generator's store, each labelled by its store's generator version) and their verdicts."""
    import shlex
    import sys

    from experiments.reports.map_pilot_report import pilot_page
    from experiments.reports.report import write_text_atomic
    from sweeps.results import store_label

    sweep_dirs, names = _sources(sweep_dirs, storage)
    path = out / "index.md"
    _check_outputs([path], overwrite, sweep_dirs)
    with status("reading the sweeps' records", quiet=json_output):
        studies = [(store_label(d), _study([d], [name]))
                   for d, name in zip(sweep_dirs, names, strict=True)]
        text = pilot_page(studies, shlex.join(["spiced", *sys.argv[1:]]), git_revision())
    write_text_atomic(path, text)
    if json_output:
        print_json({"out": str(path), "sweeps": [label for label, _ in studies]})
    else:
        print(f"wrote {path} ({', '.join(label for label, _ in studies)})")


@report_app.command("kinematics")
def kinematics(
    stores: Annotated[list[Path], typer.Argument(
        help="Scenario stores (generated, real or both).")],
    out: Annotated[Path, typer.Option("--out", help="PNG to write.")],
    limit: Annotated[int | None, typer.Option(
        "--limit", min=1, max=limits.COUNT_MAX,
        help="At most this many scenes a store (default: all).")] = None,
    overwrite: Overwrite = False,
    json_output: JsonFlag = False,
) -> None:
    """Logged vehicle speed, acceleration and time headway per generator family beside real
    scenes: a figure of their distributions and a summary (median, 5th and 95th percentiles)."""
    from experiments.reports.kinematics import kinematics_figure, store_samples, summary
    from experiments.reports.report import write_figure_atomic

    if out.exists() and not overwrite:
        raise SpicedError(f"{out} exists (give --overwrite to replace it)")
    with status("reading the stores", quiet=json_output):
        samples = store_samples(stores, limit)
    if not samples:
        raise SpicedError("the stores hold no scenes")
    names = ", ".join(p.name for p in stores)
    write_figure_atomic(kinematics_figure(samples, f"Logged vehicle kinematics ({names})"), out)
    table = summary(samples)
    if json_output:
        print_json({"out": str(out), "groups": table})
        return
    for group, quantities in table.items():
        parts = [f"{k} {q['median']:.2f} [{q['p5']:.2f}, {q['p95']:.2f}]"
                 for k, q in quantities.items() if q.get("n")]
        print(f"{group}: " + "; ".join(parts))
    print(f"wrote {out}")
