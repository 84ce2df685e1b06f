"""The map-scaling pilot's page: the pilot table of each generator's sweep side by side, led by
their verdicts and the paper's numbers, with the command and git revision that wrote it."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

from experiments.reports.beyond_map_pilot import GRID, VERDICT_NOTE, pilot_table, verdict_lines
from experiments.reports.layouts import training
from experiments.reports.records import Study
from experiments.reports.render import markdown_table
from experiments.reports.report import finished_table

PAPER_LINE = ("Paper (map scaling, 10 to 50k training scenarios, anchors fixed, section \"The "
              "role of scenario metadata\"): unregularised at-fault 14 % at 10 scenarios → "
              "0.5–1 % at 50k, human-replay collision 25.2 % → 2 %; regularised (30-minute "
              "anchor) human-replay at-fault 14 % → 0.7 %. It reports no score on the "
              "training scenes, so no generalization gap of its own.")


def pilot_page(studies: Sequence[tuple[str, Study]], command: str, revision: str) -> str:
    """Markdown: per (label, study) its verdict lines, then its pilot table and the training
    table of its pilot cells (whether each run took off within its steps: a run still at the
    random policy's score has no gap to close)."""
    out = ["# Map-scaling pilot", "",
           f"Written by `{command}` at git revision {revision}.", "",
           "Do the generalization gap (self-play score on the policy's own training scenes "
           "minus on held-out test scenes) and the held-out human-replay at-fault rate fall as "
           "a policy trains on more scenes of a generator?", "", PAPER_LINE, "",
           "## Verdicts", "", VERDICT_NOTE, "", *verdict_lines(studies), ""]
    for label, study in studies:
        table = finished_table(study, pilot_table(study, with_verdicts=False))
        table = replace(table, title=f"{label}: {table.title}")
        revisions = ", ".join(f"{rev} ({n} stages)" for rev, n in study.revisions().items())
        pilot = replace(study, cells=tuple(study.grid(GRID)))
        runs = finished_table(pilot, training(pilot))
        out += [f"## {label}", "", f"Sweep: {', '.join(study.sources)}; scale "
                f"{', '.join(study.scales) or '?'}; finished stages ran at git revision "
                f"{revisions or 'none yet'}.", "", markdown_table(table),
                markdown_table(replace(runs, title=f"{label}: {runs.title}"))]
    return "\n".join(out)
