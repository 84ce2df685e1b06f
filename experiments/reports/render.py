"""Renderers: a report (tables + completeness) as Markdown, LaTeX or long-format CSV.

Cells show `mean [95 % interval]` (`experiments.reports.runs`); the best complete value of each
column is bold; a value that lacks finished stages carries a dagger and the stages are named
below the table; `—` means nothing finished. Paper columns follow the column they belong to;
each table's notes name their source and the scales of both.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable
from dataclasses import dataclass

from experiments.reports.tables import (
    Column,
    Table,
    best_rows,
    count_text,
    format_estimate,
    format_paper,
)

FORMATS = ("md", "latex", "csv")
FINDINGS_NOTE = ("Each of the paper's claims, from paired differences across seeds (second row "
                 "minus first over the same test scenes, 95 % interval across seeds on the "
                 "logit scale of ±100 pp): established where the interval excludes 0 on the "
                 "claimed side, contradicted where it excludes 0 on the other, otherwise not "
                 "established (also below 2 paired seeds).")
DAGGER_NOTE = "† incomplete, from the finished stages only; missing or failed:"


@dataclass(frozen=True)
class Report:
    """What a report holds: its tables, where the records came from, what did not finish."""

    sources: tuple[str, ...]
    scales: tuple[str, ...]
    revisions: dict[str, int]
    tables: tuple[Table, ...]
    absent: tuple[str, ...]
    unfinished: tuple[str, ...]
    stages_done: tuple[int, int] = (0, 0)  # (done, all) of the distinct stages the cells use
    findings: tuple[str, ...] = ()  # the paper's claims' verdict lines (reports.verdicts)


def partial_line(report: Report) -> str:
    """'partial: k of n stages done ...' while a study is unfinished, else ''."""
    done, total = report.stages_done
    if not total or done == total:
        return ""
    return (f"partial: {done} of {total} stages done; each table shows what has finished, and "
            f"the Completeness section names the rest.")


def _cells(table: Table) -> tuple[list[tuple[str, Column | None, str | None]], list[list]]:
    """Header entries (text, column, paper-of key) and per row (text, bold, dagger) entries."""
    paper = table.paper_columns()
    header: list[tuple[str, Column | None, str | None]] = [("", None, None),
                                                         (table.count_header, None, None)]
    for col in table.columns:
        header.append((col.header, col, None))
        if col.key in paper:
            header.append((f"{col.header}, {table.paper_label}", None, col.key))
    best = best_rows(table)
    rows = []
    for i, row in enumerate(table.rows):
        entries = [(row.label, False, False), (count_text(row), False, False)]
        for _, col, paper_of in header[2:]:
            if paper_of is not None:
                unit = next(c.unit for c in table.columns if c.key == paper_of)
                entries.append((format_paper(row.paper.get(paper_of), unit), False, False))
                continue
            value = row.values.get(col.key)
            shown = format_estimate(value.estimate if value else None, col.unit)
            entries.append((shown or "—", i in best.get(col.key, set()),
                            bool(value and value.incomplete)))
        rows.append(entries)
    return header, rows


def _missing_lines(table: Table) -> list[str]:
    return [f"{row.label}: {line}" for row in table.rows for line in row.missing]


def markdown_table(table: Table) -> str:
    header, rows = _cells(table)
    out = [f"### {table.title}", "", "| " + " | ".join(h[0] for h in header) + " |",
           "|" + "|".join(":---" if i == 0 else "---:" for i in range(len(header))) + "|"]
    for entries in rows:
        shown = [(f"**{t}**" if bold else t) + ("†" if dagger else "")
                 for t, bold, dagger in entries]
        out.append("| " + " | ".join(s.replace("|", "\\|") for s in shown) + " |")
    out.append("")
    out.append("\n\n".join(table.notes))
    missing = _missing_lines(table)
    if missing:
        out += ["", DAGGER_NOTE, *[f"- {line}" for line in missing]]
    return "\n".join(out) + "\n"


def markdown(report: Report) -> str:
    out = ["# spiced report", "", f"Sweeps: {', '.join(report.sources)}; scale: "
           f"{', '.join(report.scales)}. Values: the mean over runs (seeds) of each run's "
           "estimate (each table's Weighting line says how a run's episodes are pooled) with "
           "its 95 % interval [low, high] across runs; rates in %. Bold: best complete value "
           "per column. Paper columns: the paper's numbers as printed (mean ± s.e.).",
           ""]
    if partial_line(report):
        out += [f"**{partial_line(report)}**", ""]
    if report.revisions:
        shown = ", ".join(f"{rev} ({n} stages)" for rev, n in report.revisions.items())
        out += [f"Finished stages ran at git revision {shown}.", ""]
    if report.absent:
        out += [f"Not in these sweeps: {', '.join(report.absent)}.", ""]
    if report.findings:
        out += ["## Findings", "", FINDINGS_NOTE, "", *report.findings, ""]
    out += ["## Completeness", ""]
    out += ([f"- {line}" for line in report.unfinished] if report.unfinished
            else ["Every planned stage finished."])
    out.append("")
    for table in report.tables:
        out += ["", markdown_table(table)]
    return "\n".join(out)


LATEX_ESCAPES = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
                 "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}",
                 "^": r"\textasciicircum{}", "±": r"$\pm$", "λ": r"$\lambda$", "Δ": r"$\Delta$",
                 "·": r"$\cdot$", "—": "--", "−": "$-$", "†": r"$^\dagger$", ">": r"$>$",
                 "<": r"$<$", "×": r"$\times$", "–": "--", "‡": r"$^\ddagger$"}


def latex_escape(text: str) -> str:
    """Text safe inside a LaTeX tabular (specials escaped, the few symbols we print mapped)."""
    return "".join(LATEX_ESCAPES.get(ch, ch) for ch in text)


def latex_table(table: Table) -> str:
    header, rows = _cells(table)
    spec = "l" + "r" * (len(header) - 1)
    out = [r"\begin{table}[ht]", r"\centering", r"\small",
           rf"\caption{{{latex_escape(table.title)}}}", rf"\begin{{tabular}}{{{spec}}}",
           r"\hline", " & ".join(latex_escape(h[0]) for h in header) + r" \\", r"\hline"]
    for entries in rows:
        shown = [(rf"\textbf{{{latex_escape(t)}}}" if bold else latex_escape(t))
                 + (r"$^\dagger$" if dagger else "") for t, bold, dagger in entries]
        out.append(" & ".join(shown) + r" \\")
    out += [r"\hline", r"\end{tabular}"]
    notes = list(table.notes)
    missing = _missing_lines(table)
    if missing:
        notes += [DAGGER_NOTE, *missing]
    if notes:
        out += [r"\par\smallskip\footnotesize", *[latex_escape(n) + r"\par" for n in notes]]
    out.append(r"\end{table}")
    return "\n".join(out) + "\n"


def latex(report: Report) -> str:
    out = [f"% spiced report from {latex_escape(', '.join(report.sources))}",
           f"% scale: {', '.join(report.scales)}; mean over runs [95 % interval]", ""]
    if partial_line(report):
        out += [f"% {partial_line(report)}", ""]
    if report.unfinished:
        out += [r"\paragraph{Completeness} Unfinished stages:", r"\begin{itemize}",
                *[rf"\item {latex_escape(line)}" for line in report.unfinished],
                r"\end{itemize}", ""]
    out += [latex_table(t) for t in report.tables]
    return "\n".join(out)


CSV_FIELDS = ("table", "row", "seeds", "column", "mean", "se", "ci95_low", "ci95_high", "runs",
              "interval", "degenerate", "iqm", "n", "n_scenarios", "status", "best", "paper",
              "paper_se", "paper_text", "paper_source", "paper_scale")


def _csv_number(x: float | None) -> str:
    return "" if x is None else repr(float(x))


def csv_row(table: Table, i: int, col: Column, best: set[int]) -> list:
    """One (table, row, column) line of the long format."""
    row = table.rows[i]
    value = row.values.get(col.key)
    est = value.estimate if value else None
    status = "missing" if est is None else "incomplete" if value.incomplete else "complete"
    ours = (["", "", "", "", "", "", "", "", "", ""] if est is None else
            [_csv_number(est.mean), _csv_number(est.se),
             _csv_number(est.ci95[0] if est.ci95 else None),
             _csv_number(est.ci95[1] if est.ci95 else None), est.runs, est.interval or "",
             est.degenerate or "", _csv_number(est.iqm), est.n, est.n_scenarios])
    paper = row.paper.get(col.key)
    theirs = (["", "", "", "", ""] if paper is None else
              [_csv_number(paper.value), _csv_number(paper.se), paper.text or "", paper.source,
               paper.scale])
    return [table.key, row.label, row.seeds, col.key, *ours, status, int(i in best), *theirs]


def csv_text(report: Report) -> str:
    """Long format: one line per (table, row, column), numbers unscaled (rates as fractions)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_FIELDS)
    for table in report.tables:
        best = best_rows(table)
        for i in range(len(table.rows)):
            for col in table.columns:
                writer.writerow(csv_row(table, i, col, best.get(col.key, set())))
    for line in report.unfinished:
        blank = [""] * len(CSV_FIELDS)
        blank[0], blank[1], blank[CSV_FIELDS.index("status")] = "completeness", line, "unfinished"
        writer.writerow(blank)
    return buf.getvalue()


RENDERERS: dict[str, Callable[[Report], str]] = {"md": markdown, "latex": latex,
                                                 "csv": csv_text}
SUFFIX = {"md": "md", "latex": "tex", "csv": "csv"}
