"""Tables and figures of the grids beyond the paper (sweeps.beyond), each from its own module;
experiments.reports.report shows them after the paper's."""

from __future__ import annotations

from experiments.reports import beyond_coplayers, beyond_map_pilot
from experiments.reports.beyond_convention import convention_figure, convention_table
from experiments.reports.beyond_curriculum import curriculum_figure, curriculum_table

BEYOND_TABLES = (convention_table, curriculum_table, *beyond_coplayers.TABLES,
                 *beyond_map_pilot.TABLES)
BEYOND_FIGURES = {"convention_switch": convention_figure, "curriculum": curriculum_figure,
                  **beyond_coplayers.FIGURES}
BEYOND_ABSENT = {"convention-switch": "no convention-switch cells",
                 "curriculum": "no curriculum cells", **beyond_coplayers.ABSENT_BECAUSE,
                 **beyond_map_pilot.ABSENT_BECAUSE}
BEYOND_PAPER_ABSENT = {"curriculum": "the paper trains on a uniform draw of scenes only",
                       **beyond_coplayers.PAPER_ABSENT, **beyond_map_pilot.PAPER_ABSENT}
