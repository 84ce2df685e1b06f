"""The paper's number for each of our rows (`paper_numbers`), and the note saying both scales.

A row matches a paper row by its parameters: lambda 0 is the paper's unregularised row; lambda
0.075 (the paper's) with an anchor of a budget the paper ran (10 min, 30 min, 3 h, 30 h) its
regularised row of that budget; map counts and co-players likewise. Rows at other parameters
(e.g. the smoke scale's 1-8 minute anchors) show `—` in the paper columns.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace

from experiments.reports import paper_numbers as paper
from experiments.reports.paper_numbers import PaperValue
from experiments.reports.records import CellRecord, Study
from experiments.reports.tables import Table

NO_MATCH = object()
PaperLookup = Callable[[dict], dict[str, PaperValue]]


def paper_key(params: dict):
    """None for lambda 0 (the paper's unregularised row), the anchor minutes for the paper's
    lambda with an anchor, else NO_MATCH."""
    kl, minutes = params.get("kl_coef") or 0.0, params.get("anchor_minutes")
    if kl == 0.0:
        return None
    if minutes is not None and abs(kl - paper.PAPER_KL_COEF) < 1e-12:
        return float(minutes)
    return NO_MATCH


def _keyed(table: dict) -> PaperLookup:
    def lookup(params: dict) -> dict[str, PaperValue]:
        key = paper_key(params)
        return dict(table.get(key, {})) if key is not NO_MATCH else {}
    return lookup


def _keyed_with(table: dict, extra: dict, column: str) -> PaperLookup:
    """`_keyed(table)` plus the `extra` value of the same row as `column`."""
    def lookup(params: dict) -> dict[str, PaperValue]:
        key = paper_key(params)
        if key is NO_MATCH:
            return {}
        out = dict(table.get(key, {}))
        if key in extra:
            out[column] = extra[key]
        return out
    return lookup


human_data = _keyed_with(paper.TABLE1, paper.HERO, "hr_safe_completion")
displacement = _keyed_with(paper.TABLE2, paper.EPISODE_LENGTH, "episode_length")


def _by_maps(table: dict) -> PaperLookup:
    def lookup(params: dict) -> dict[str, PaperValue]:
        key, maps = paper_key(params), params.get("train_scenarios")
        if key is NO_MATCH or maps is None:
            return {}
        return dict(table.get((int(maps), key), {}))
    return lookup


def single_vs_multi(params: dict) -> dict[str, PaperValue]:
    return dict(paper.SINGLE_VS_MULTI.get(str(params.get("co_players")), {}))


LOOKUPS: dict[str, PaperLookup] = {
    "human-data": human_data, "kl-coef": human_data, "severity": _keyed(paper.SEVERITY),
    "displacement": displacement, "map-scaling": _by_maps(paper.MAP_SCALING),
    "map-pilot": _by_maps(paper.MAP_SCALING),
    "interactive": _by_maps(paper.INTERACTIVE), "realism": _keyed(paper.REALISM),
    "single-vs-multi": single_vs_multi,
}


def with_paper(table: Table, groups: Sequence[tuple[str, list[CellRecord]]]) -> Table:
    """`table` whose rows (built from `groups`, in order) carry the paper's numbers."""
    lookup = LOOKUPS.get(table.key)
    if lookup is None:
        return table
    rows = []
    for row, (_, cells) in zip(table.rows, groups, strict=True):
        shown = {k: v for k, v in lookup(cells[0].params).items()
                 if any(c.key == k for c in table.columns)}
        rows.append(replace(row, paper=shown))
    return replace(table, rows=tuple(rows))


def scale_note(study: Study, table: Table, absent: str = "") -> str:
    """`Scale: ours `small` (the sweep's scale preset); paper: Table 1 (20B steps, ...).`, or
    what the paper lacks for this table's rows."""
    ours = ", ".join(f"`{s}`" for s in study.scales) or "?"
    sources = dict.fromkeys((v.source, v.scale) for row in table.rows for v in row.paper.values())
    if not sources:
        why = absent or "no row of these sweeps matches a row the paper reports"
        return f"Scale: ours {ours} (the sweep's scale preset); paper: no number ({why})."
    shown = "; ".join(f"{source} ({scale})" for source, scale in sources)
    return (f"Scale: ours {ours} (the sweep's scale preset); paper: {shown}. Paper columns "
            "show its mean ± s.e. as printed (ranges and bounds from its text as written).")
