"""Renderers: a report (tables + completeness) as Markdown, LaTeX or long-format CSV.

Cells show `mean ± s.e.`; the best complete value of each column is bold; a value that lacks
finished stages carries a dagger and the stages are named below the table; `—` means nothing
finished. Paper columns follow the column they belong to, labelled with their source and scale.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable
from dataclasses import dataclass

from experiments.reports.tables import Column, Table, best_rows, format_estimate, format_number

FORMATS = ("md", "latex", "csv")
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
        entries = [(row.label, False, False), (str(row.seeds) if row.seeds else "—", False, False)]
        for _, col, paper_of in header[2:]:
            if paper_of is not None:
                value = row.paper.get(paper_of)
                unit = next(c.unit for c in table.columns if c.key == paper_of)
                entries.append((format_number(value, unit) if value is not None else "—",
                                False, False))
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
           f"{', '.join(report.scales)}. Values: mean ± standard error clustered by scenario "
           "(each table's Weighting line says how episodes are pooled); rates in %. "
           "Bold: best complete value per column.",
           ""]
    if report.revisions:
        shown = ", ".join(f"{rev} ({n} stages)" for rev, n in report.revisions.items())
        out += [f"Finished stages ran at git revision {shown}.", ""]
    if report.absent:
        out += [f"Not in these sweeps: {', '.join(report.absent)}.", ""]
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
                 "<": r"$<$", "×": r"$\times$", "–": "--"}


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
           f"% scale: {', '.join(report.scales)}; mean $\\pm$ s.e. clustered by scenario", ""]
    if report.unfinished:
        out += [r"\paragraph{Completeness} Unfinished stages:", r"\begin{itemize}",
                *[rf"\item {latex_escape(line)}" for line in report.unfinished],
                r"\end{itemize}", ""]
    out += [latex_table(t) for t in report.tables]
    return "\n".join(out)


CSV_FIELDS = ("table", "row", "seeds", "column", "mean", "se", "n", "n_scenarios", "status",
              "best", "paper")


def csv_text(report: Report) -> str:
    """Long format: one line per (table, row, column), numbers unscaled (rates as fractions)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_FIELDS)
    for table in report.tables:
        best = best_rows(table)
        for i, row in enumerate(table.rows):
            for col in table.columns:
                value = row.values.get(col.key)
                est = value.estimate if value else None
                status = ("missing" if est is None else
                          "incomplete" if value.incomplete else "complete")
                writer.writerow([table.key, row.label, row.seeds, col.key,
                                 "" if est is None else repr(est.mean),
                                 "" if est is None or est.se is None else repr(est.se),
                                 "" if est is None else est.n,
                                 "" if est is None else est.n_scenarios, status,
                                 int(i in best.get(col.key, set())),
                                 row.paper.get(col.key, "")])
    for line in report.unfinished:
        writer.writerow(["completeness", line, "", "", "", "", "", "", "unfinished", "", ""])
    return buf.getvalue()


RENDERERS: dict[str, Callable[[Report], str]] = {"md": markdown, "latex": latex,
                                                 "csv": csv_text}
SUFFIX = {"md": "md", "latex": "tex", "csv": "csv"}
