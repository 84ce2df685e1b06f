"""The paper's figures as matplotlib Figures (Agg): data scaling, map scaling, delta-v, curves.

Each builder returns a Figure, or None when the study holds nothing to draw; points pooled from
incomplete groups (a seed's stage missing or failed) are drawn hollow and their series says so.
"""

from __future__ import annotations

import math

import numpy as np

from experiments.reports.beyond_convention import convention_figure
from experiments.reports.layouts import (
    HEAD_NAMES,
    HR,
    SP,
    anchor_label,
    cell_label,
    cell_order,
    grid_groups,
    minutes_label,
)
from experiments.reports.records import CellRecord, Study
from experiments.reports.runs import across_runs
from experiments.reports.stats import MPH_MPS, clustered_mean, events, paired_gap, survival
from experiments.reports.tables import role_records, run_frames, seed_groups
from experiments.reports.training import gain_windows

SCALING_PANELS = ((SP, "collision", "self-play collision (%)"),
                  (SP, "offroad", "self-play off-road (%)"),
                  (SP, "route_progress", "self-play route progress (%)"),
                  (HR, "collision", "human-replay collision (%)"),
                  (HR, "at_fault_collision", "human-replay at-fault (%)"),
                  (HR, "route_progress", "human-replay route progress (%)"))


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _point(study: Study, cells: list[CellRecord], role: str, metric: str):
    """(mean %, 95 % half-width %, incomplete) of a metric over the cells' runs (as the
    tables: `experiments.reports.runs`), or None."""
    runs, missing = run_frames(study, cells, (role,))
    return _as_point(across_runs([clustered_mean(f[0], metric, study.weighting)
                                  for f in runs.values()]), missing)


def _as_point(est, missing: bool):
    # No bar where the interval is degenerate (the tables say why).
    if est is None:
        return None
    half = (est.ci95[1] - est.ci95[0]) / 2 if est.ci95 is not None else 0.0
    return 100 * est.mean, 100 * half, bool(missing)


def _draw_series(ax, xs, points, label: str, **style) -> None:
    keep = [(x, p) for x, p in zip(xs, points, strict=True) if p is not None]
    if not keep:
        return
    x = np.array([k[0] for k in keep], float)
    y, err = np.array([k[1][0] for k in keep]), np.array([k[1][1] for k in keep])
    hollow = [k[1][2] for k in keep]
    if any(hollow):
        label += " (incomplete)"
    bars = ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=label, **style)
    for xi, yi, h in zip(x, y, hollow, strict=True):
        if h:
            ax.plot([xi], [yi], "o", mfc="white", mec=bars[0].get_color(), zorder=3)


def _log_axis(ax, values: list[float]) -> None:
    """A log x axis ticked at the grid's own values, labelled as plain numbers (10, 30, 180),
    not matplotlib's 2x10^1 between decades."""
    from matplotlib.ticker import FixedLocator, NullLocator

    ax.set_xscale("log")
    ticks = sorted({v for v in values if v > 0 and math.isfinite(v)})
    if ticks:
        ax.xaxis.set_major_locator(FixedLocator(ticks))
        ax.xaxis.set_minor_locator(NullLocator())
        ax.set_xticklabels([f"{v:g}" for v in ticks])


def human_data_figure(study: Study):
    """Metric vs human-data minutes (semi-log x), one series per lambda > 0; lambda 0 as a
    horizontal line with its 95 % interval band."""
    cells = study.grid("human-data-scaling")
    if not cells:
        return None
    anchored = [c for c in cells if c.params.get("anchor_minutes") is not None]
    baseline = [c for c in cells if c.params.get("anchor_minutes") is None]
    plt = _pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(13, 7), constrained_layout=True)
    by_kl: dict[float, list] = {}
    for cell in anchored:
        by_kl.setdefault(float(cell.params.get("kl_coef") or 0.0), []).append(cell)
    for ax, (role, metric, title) in zip(axes.flat, SCALING_PANELS, strict=True):
        for kl, group in sorted(by_kl.items()):
            groups = seed_groups(group, cell_label, cell_order)
            xs = [float(g[1][0].params["anchor_minutes"]) for g in groups]
            _draw_series(ax, xs, [_point(study, g[1], role, metric) for g in groups],
                         f"λ={kl:g}")
        base = _point(study, baseline, role, metric) if baseline else None
        if base is not None:
            label = "λ=0 (no anchor)" + (" (incomplete)" if base[2] else "")
            ax.axhline(base[0], color="black", linestyle="--", label=label)
            ax.axhspan(base[0] - base[1], base[0] + base[1], color="black", alpha=0.1)
        _log_axis(ax, [float(c.params["anchor_minutes"]) for c in anchored])
        ax.set_xlabel("human data (minutes)")
        ax.set_ylabel(title)
        ax.legend(fontsize=8)
    fig.suptitle(f"Human-data scaling ({', '.join(study.scales)} scale)")
    return fig


MAP_PANELS = ((SP, "collision", "self-play collision (%)"),
              (SP, "at_fault_collision", "self-play at-fault (%)"))


def _gap_point(study: Study, cells: list[CellRecord]):
    runs, missing = run_frames(study, cells, (SP, HR))
    return _as_point(across_runs([paired_gap(sp, hr, "at_fault_collision", study.weighting)
                                  for sp, hr in runs.values()]), missing)


def map_scaling_figure(study: Study):
    """Three panels over training scenes (log x): self-play collision, self-play at-fault and
    the human-replay minus self-play at-fault gap; one series per anchor setting."""
    cells = study.grid("map-scaling")
    if not any(_point(study, [c], SP, "collision") is not None for c in cells):
        return None  # no finished self-play evaluation: an empty figure says nothing
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13, 4), constrained_layout=True)
    settings: dict[str, list] = {}
    for cell in cells:
        settings.setdefault(anchor_label(cell.params), []).append(cell)
    for label, group in sorted(settings.items()):
        groups = seed_groups(group, cell_label, cell_order)
        xs = [float(g[1][0].params.get("train_scenarios") or math.nan) for g in groups]
        for ax, (role, metric, _) in zip(axes[:2], MAP_PANELS, strict=True):
            _draw_series(ax, xs, [_point(study, g[1], role, metric) for g in groups], label)
        _draw_series(axes[2], xs, [_gap_point(study, g[1]) for g in groups], label)
    titles = [t for _, _, t in MAP_PANELS] + ["human-replay − self-play at-fault (pp)"]
    scenes = [float(c.params["train_scenarios"]) for c in cells
              if c.params.get("train_scenarios") is not None]
    for ax, title in zip(axes, titles, strict=True):
        _log_axis(ax, scenes)
        ax.set_xlabel("training scenes")
        ax.set_ylabel(title)
        ax.legend(fontsize=8)
    fig.suptitle(f"Map scaling ({', '.join(study.scales)} scale)")
    return fig


def delta_v_figure(study: Study):
    """ECDF and survival curve of at-fault delta-v in human-replay, one series per row."""
    cells = study.grid("human-data-scaling") or list(study.cells)
    series = []
    for label, group in seed_groups(cells, cell_label, cell_order):
        frame, missing = role_records(study, group, HR)
        if frame is None:
            continue
        dv = events(frame)["delta_v_mps"].to_numpy()
        if dv.size:
            series.append((label + (" (incomplete)" if missing else ""), dv))
    if not series:
        return None
    plt = _pyplot()
    fig, (ecdf_ax, surv_ax) = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    for label, dv in series:
        x, above = survival(dv)
        ecdf_ax.step(x, np.arange(1, x.size + 1) / x.size, where="post", label=label)
        surv_ax.step(x, above, where="post", label=label)
    for ax in (ecdf_ax, surv_ax):
        for mph in (1, 5, 15):
            ax.axvline(mph * MPH_MPS, color="grey", linestyle=":", linewidth=1)
        ax.set_xlabel("at-fault Δv (m/s)")
        ax.legend(fontsize=8)
    ecdf_ax.set_ylabel("share of events ≤ Δv (ECDF)")
    surv_ax.set_ylabel("share of events > Δv (survival)")
    fig.suptitle("Collision severity (human-replay); dotted: 1, 5, 15 mph")
    return fig


def _within5_keys(rows: list[dict]) -> list[str]:
    per_head = [f"val_within5_{h}" for h in range(len(HEAD_NAMES))]
    if rows and all(k in rows[0] for k in per_head):
        return per_head
    return ["val_within5"]


def anchor_curves_figure(study: Study):
    """Validation within-5-bin accuracy per action head over BC epochs, one series per anchor
    (the mean over heads when the history has no per-head values)."""
    curves = [(a, study.reader.history(a.stage)) for a in study.anchors if a.stage.done]
    curves = [(a, rows) for a, rows in curves if rows]
    if not curves:
        return None
    keys = _within5_keys(curves[0][1])
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.8), squeeze=False,
                             constrained_layout=True)
    for ax, key in zip(axes[0], keys, strict=True):
        for anchor, rows in curves:
            label = "—" if anchor.minutes is None else minutes_label(float(anchor.minutes))
            epochs = [r.get("epoch", i + 1) for i, r in enumerate(rows)]
            ax.plot(epochs, [100 * float(r.get(key, math.nan)) for r in rows], marker=".",
                    label=f"{label} ({anchor.stage.key[:8]})")
        head = key.removeprefix("val_within5").lstrip("_")
        ax.set_title(f"head {HEAD_NAMES[int(head)]}" if head else "mean over heads")
        ax.set_xlabel("epoch")
        ax.set_ylabel("validation within-5 (%)")
        ax.legend(fontsize=8)
    fig.suptitle("BC anchors: within-5-bin accuracy")
    return fig


def _kl(row: dict) -> float:
    value = row.get("kl", row.get("kl_to_anchor"))
    return math.nan if value is None else float(value)


def _plot_finite(ax, xs: list[float], ys: list[float], label: str, color=None,
                 **style) -> None:
    # Updates in which no episode ended log no score: plot the updates that have one, joined,
    # instead of a line broken at every gap.
    keep = [(x, y) for x, y in zip(xs, ys, strict=True) if math.isfinite(x) and math.isfinite(y)]
    if keep:
        ax.plot([k[0] for k in keep], [k[1] for k in keep], label=label, color=color, **style)


def training_curves_figure(study: Study):
    """Training score (solid) and KL to the anchor (dashed, right axis) against agent steps:
    one panel per PPO configuration (the cells of a grid that differ only by seed), one line
    per seed, a seed's colour the same in every panel."""
    configs = []
    cells = [c for c in study.cells if c.stage("ppo") is not None]
    for label, group in grid_groups(cells):
        runs = [(cell.params.get("seed"), study.reader.history(cell.stage("ppo")))
                for cell in group if cell.stage("ppo").done]
        if runs := [(seed, rows) for seed, rows in runs if rows]:
            configs.append((label, runs))
    if not configs:
        return None
    plt = _pyplot()
    columns = min(3, len(configs))
    rows_n = math.ceil(len(configs) / columns)
    fig, axes = plt.subplots(rows_n, columns, figsize=(4.6 * columns, 3.2 * rows_n + 0.6),
                             squeeze=False, constrained_layout=True)
    seeds = sorted({seed for _, runs in configs for seed, _ in runs}, key=str)
    palette = plt.get_cmap("tab10").colors
    colors = {seed: palette[i % len(palette)] for i, seed in enumerate(seeds)}
    panels = list(axes.flat)
    for ax, (label, runs) in zip(panels[:len(configs)], configs, strict=True):
        _training_panel(ax, label, runs, colors)
    for ax in panels[len(configs):]:
        ax.set_visible(False)
    handles = [plt.Line2D([], [], color=colors[s]) for s in seeds]
    fig.legend(handles, [f"seed {s}" for s in seeds], loc="outside lower center",
               ncol=min(len(seeds), 6), fontsize=8)
    fig.suptitle("PPO training curves (solid: training score; dashed: KL to the anchor; "
                 "shaded: the windows of the training table's gain)")
    return fig


def _training_panel(ax, label: str, runs: list[tuple[object, list[dict]]], colors) -> None:
    kl_ax = None
    for seed, rows in runs:
        steps = [float(r.get("global_step", math.nan)) for r in rows]
        _plot_finite(ax, steps, [float(r.get("score", math.nan)) for r in rows],
                     f"seed {seed}", colors[seed])
        kls = [_kl(r) for r in rows]
        if any(math.isfinite(k) for k in kls):
            kl_ax = kl_ax or ax.twinx()
            _plot_finite(kl_ax, steps, kls, f"seed {seed}", colors[seed], linestyle="--",
                         linewidth=0.8, alpha=0.6)
    # The windows the training table compares (experiments.reports.training), shaded.
    end = max(float(r.get("global_step", 0.0)) for _, rows in runs for r in rows)
    for low, high in gain_windows(end):
        ax.axvspan(low, high, color="0.9", zorder=0)
    ax.set_title(label, fontsize=8)
    ax.set_xlabel("agent steps", fontsize=8)
    ax.set_ylabel("training score", fontsize=8)
    if kl_ax is not None:
        kl_ax.set_ylabel("KL(anchor || policy)", fontsize=8)
        # The scores in front of the KL: the twin axis is drawn after its host by default.
        ax.set_zorder(kl_ax.get_zorder() + 1)
        ax.patch.set_visible(False)


FIGURES = {"human_data_scaling": human_data_figure, "map_scaling": map_scaling_figure,
           "delta_v": delta_v_figure, "anchor_curves": anchor_curves_figure,
           "training_curves": training_curves_figure,
           "convention_switch": convention_figure}
