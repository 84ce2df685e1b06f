"""Tables and figures of the grids beyond the paper (sweeps.beyond), each from its own module;
experiments.reports.report shows them after the paper's."""

from __future__ import annotations

from experiments.reports.beyond_curriculum import curriculum_figure, curriculum_table

BEYOND_TABLES = (curriculum_table,)
BEYOND_FIGURES = {"curriculum": curriculum_figure}
BEYOND_ABSENT = {"curriculum": "no curriculum cells"}
BEYOND_PAPER_ABSENT = {"curriculum": "the paper trains on a uniform draw of scenes only"}
