"""Assemble a report from a `Study` and write it (tables file, figure PNGs) atomically."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from experiments.reports.beyond import (
    BEYOND_ABSENT,
    BEYOND_FIGURES,
    BEYOND_PAPER_ABSENT,
    BEYOND_TABLES,
)
from experiments.reports.comparisons import comparison_tables
from experiments.reports.layouts import (
    ALL_TABLES,
    OWN_INTERVAL_NOTES,
    PAPER_ABSENT,
    weighting_note,
)
from experiments.reports.paper_rows import scale_note
from experiments.reports.records import Study
from experiments.reports.render import FORMATS, RENDERERS, SUFFIX, Report
from experiments.reports.tables import Table, clipped, interval_notes, stage_lines
from experiments.reports.verdicts import claim_verdicts, findings_lines
from sim.errors import SpicedError
from sim.files import atomic_path

ABSENT_BECAUSE = {"human-data": "no human-data-scaling cells",
                  "severity": "no human-data-scaling cells",
                  "displacement": "no human-data-scaling cells",
                  "map-scaling": "no map-scaling cells", "anchors": "no BC stages",
                  "interactive": "no eval/*/interactive stages",
                  "realism": "no eval/realism stages",
                  "single-vs-multi": "no single-vs-multi cells",
                  "idm": "no eval/idm stages", "kl-coef": "no kl-coef cells",
                  "human-data-comparisons": "no human-data-scaling rows to compare",
                  "map-scaling-comparisons": "no map-scaling rows to compare",
                  "kl-coef-comparisons": "no kl-coef rows to compare",
                  "training": "no PPO stages", **BEYOND_ABSENT}
PAPER_ABSENT_ALL = {**PAPER_ABSENT, **BEYOND_PAPER_ABSENT}


def build_tables(study: Study) -> list[Table]:
    """Every table of the report, in the paper's order, each saying its weighting, its
    intervals and the scales of ours and the paper's numbers."""
    comparisons = comparison_tables(study)
    tables = []
    for build in (*ALL_TABLES, *BEYOND_TABLES):
        tables.append(build(study))
        if tables[-1].key in comparisons:
            tables.append(comparisons[tables[-1].key])
    compared = frozenset(t.key for t in comparisons.values())
    return [finished_table(study, table, table.key not in compared) for table in tables]


def finished_table(study: Study, table: Table, values_line: bool = True) -> Table:
    """A table as the report shows it: led by its weighting, followed by what its intervals are
    (`values_line`: the generic line on values) and the scales of ours and the paper's
    numbers, every interval within its column's range."""
    note = weighting_note(table.key, study.weighting)
    head = (note,) if note else ()
    intervals = [] if table.key in OWN_INTERVAL_NOTES else interval_notes(table, values_line)
    tail = (*intervals, scale_note(study, table, PAPER_ABSENT_ALL.get(table.key, "")))
    return clipped(replace(table, notes=(*head, *table.notes, *tail)))


def build_report(study: Study, weighting: str = "agents") -> Report:
    """Every table with at least one row, its per-agent estimates under `weighting` (agents:
    pooled over agent episodes; scenes: mean of scene means); the others are named as absent."""
    from experiments.evaluation.eval_stats import check_weighting

    study = replace(study, weighting=check_weighting(weighting))
    tables = build_tables(study)
    shown = tuple(t for t in tables if t.rows)
    absent = tuple(f"{t.key} ({ABSENT_BECAUSE.get(t.key, 'no rows')})"
                   for t in tables if not t.rows)
    stages = {stage.key: stage.done for cell in study.cells for stage in cell.stages.values()}
    return Report(study.sources, tuple(study.scales), study.revisions(), shown, absent,
                  tuple(stage_lines(study.unfinished())),
                  (sum(stages.values()), len(stages)),
                  tuple(findings_lines(claim_verdicts(study))))


def check_format(fmt: str) -> None:
    if fmt not in FORMATS:
        raise SpicedError(f"unknown format {fmt!r} (choose from {', '.join(FORMATS)})")


def render_report(report: Report, fmt: str) -> str:
    check_format(fmt)
    return RENDERERS[fmt](report)


def tables_path(out_dir: Path, fmt: str) -> Path:
    return Path(out_dir) / f"tables.{SUFFIX[fmt]}"


def write_text_atomic(path: Path, text: str) -> None:
    """Write to a temporary name beside `path`, then rename over it."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            tmp.write_text(text)
    except OSError as exc:
        raise SpicedError(f"cannot write {path}: {exc.strerror or exc}") from None


def all_figures() -> dict:
    """The paper's figure builders by name, then those of the grids beyond it."""
    from experiments.reports.figures import FIGURES

    return {**FIGURES, **BEYOND_FIGURES}


def figure_paths(out_dir: Path) -> list[Path]:
    return [Path(out_dir) / f"{name}.png" for name in all_figures()]


def write_figure_atomic(fig, path: Path, dpi: int = 110) -> None:
    """Save a matplotlib figure as PNG under a temporary name, then rename; close it."""
    import matplotlib.pyplot as plt

    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", dpi=dpi)
    except OSError as exc:
        raise SpicedError(f"cannot write {path}: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)


def write_figures(study: Study, out_dir: Path, dpi: int = 110) -> tuple[list[Path], list[str]]:
    """Every figure the study has data for, as PNG; -> (written paths, names with no data)."""
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SpicedError(f"cannot write into {out_dir}: {exc.strerror or exc}") from None
    written, skipped = [], []
    for name, build in all_figures().items():
        fig = build(study)
        if fig is None:
            skipped.append(name)
            continue
        path = out_dir / f"{name}.png"
        write_figure_atomic(fig, path, dpi)
        written.append(path)
    return written, skipped
