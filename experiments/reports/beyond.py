"""Tables and figures of the grids beyond the paper (sweeps.beyond), each from its own module;
experiments.reports.report shows them after the paper's."""

from __future__ import annotations

from experiments.reports import beyond_coplayers
from experiments.reports.beyond_curriculum import curriculum_figure, curriculum_table

BEYOND_TABLES = (curriculum_table, *beyond_coplayers.TABLES)
BEYOND_FIGURES = {"curriculum": curriculum_figure, **beyond_coplayers.FIGURES}
BEYOND_ABSENT = {"curriculum": "no curriculum cells", **beyond_coplayers.ABSENT_BECAUSE}
BEYOND_PAPER_ABSENT = {"curriculum": "the paper trains on a uniform draw of scenes only",
                       **beyond_coplayers.PAPER_ABSENT}
