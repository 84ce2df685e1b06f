"""Top-down matplotlib pictures of scenarios (and, later, rollouts).

Pictures are written atomically (temporary name, then rename) so a failed render never leaves a
half-written file in place of an older good one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim.data.scenario import AgentType, RoadType, Scenario
from sim.errors import SpicedError
from sim.files import atomic_path
from sim.geometry import box_corners

_ROAD_STYLE = {
    RoadType.ROAD_EDGE: {"color": "black", "lw": 1.4, "label": "road edge"},
    RoadType.ROAD_LINE: {"color": "goldenrod", "lw": 0.8, "ls": "--", "label": "road line"},
    RoadType.LANE: {"color": "silver", "lw": 0.6, "ls": ":", "label": "lane centre"},
    RoadType.CROSSWALK: {"color": "tab:purple", "lw": 0.8, "label": "crosswalk"},
    RoadType.SPEED_BUMP: {"color": "tab:orange", "lw": 0.8, "label": "speed bump"},
    RoadType.DRIVEWAY: {"color": "tab:brown", "lw": 0.8, "label": "driveway"},
}
_AGENT_COLOR = {
    AgentType.VEHICLE: "tab:blue",
    AgentType.PEDESTRIAN: "tab:green",
    AgentType.CYCLIST: "tab:orange",
}
SDC_COLOR = "tab:red"


def render_scenario(scenario: Scenario, out: str | Path, step: int | None = None,
                    dpi: int = 150) -> Path:
    """Draw roads, every agent's logged path and its box at `step`, SDC highlighted; save PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    if out.suffix.lower() != ".png":
        raise SpicedError(f"{out}: pictures are written as .png")
    if not out.parent.exists():
        raise SpicedError(f"directory {out.parent} does not exist")
    step = scenario.current_time_index if step is None else step
    if not 0 <= step < scenario.num_steps:
        raise SpicedError(f"step {step} outside [0, {scenario.num_steps})")
    fig, ax = plt.subplots(figsize=(9, 9))
    _draw_roads(ax, scenario)
    _draw_agents(ax, scenario, step)
    _finish_axes(ax, scenario, step)
    try:
        with atomic_path(out, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=dpi, bbox_inches="tight")
    finally:
        plt.close(fig)
    return out


def _draw_roads(ax, s: Scenario) -> None:
    for road_type, style in _ROAD_STYLE.items():
        style = dict(style)
        label = style.pop("label")
        for i, line in enumerate(s.roads_of_type(road_type)):
            ax.plot(line[:, 0], line[:, 1], zorder=1, label=label if i == 0 else None, **style)
    stops = s.roads_of_type(RoadType.STOP_SIGN)
    if stops:
        pts = np.concatenate(stops)
        ax.scatter(pts[:, 0], pts[:, 1], marker="8", color="red", s=30, zorder=2,
                   label="stop sign")


def _draw_agents(ax, s: Scenario, step: int) -> None:
    from matplotlib.patches import Polygon

    labelled: set[str] = set()
    for a in range(s.num_agents):
        color = SDC_COLOR if a == s.sdc_index else _AGENT_COLOR[AgentType(int(s.agent_type[a]))]
        valid = s.valid[a]
        path = np.where(valid[:, None], np.stack([s.x[a], s.y[a]], axis=1), np.nan)
        ax.plot(path[:, 0], path[:, 1], color=color, lw=0.8, alpha=0.5, zorder=3)
        if not valid[step]:
            continue
        name = "SDC" if a == s.sdc_index else AgentType(int(s.agent_type[a])).name.lower()
        corners = box_corners(s.x[a, step], s.y[a, step], s.heading[a, step], s.length[a],
                              s.width[a])
        ax.add_patch(Polygon(corners, closed=True, facecolor=color, edgecolor="black", lw=0.5,
                             alpha=0.9 if a == s.sdc_index else 0.7, zorder=5 if
                             a == s.sdc_index else 4, label=None if name in labelled else name))
        labelled.add(name)


def _finish_axes(ax, s: Scenario, step: int) -> None:
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    valid_xy = np.stack([s.x[s.valid], s.y[s.valid]], axis=1)
    centre = valid_xy.mean(axis=0)
    span = max(np.ptp(valid_xy, axis=0).max() / 2 + 10, 30)
    ax.set_xlim(centre[0] - span, centre[0] + span)
    ax.set_ylim(centre[1] - span, centre[1] + span)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{s.scenario_id} ({s.source}) at t = {step * s.dt_s:.1f} s, "
                 f"{s.num_agents} agents")
    bar_m = _nice_length(span / 3)
    ax.add_artist(AnchoredSizeBar(ax.transData, bar_m, f"{bar_m:g} m", "lower left", pad=0.5,
                                  frameon=True, size_vertical=span / 150))
    ax.legend(loc="upper right", fontsize=8, framealpha=0.9)


def _nice_length(target_m: float) -> float:
    """The largest of 1, 2, 5 x 10^k metres not above `target_m` (a readable scale bar)."""
    exponent = np.floor(np.log10(max(target_m, 1e-3)))
    for mantissa in (5, 2, 1):
        if mantissa * 10**exponent <= target_m:
            return float(mantissa * 10**exponent)
    return float(10**exponent)
