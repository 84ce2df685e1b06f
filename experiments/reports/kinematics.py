"""Logged vehicle kinematics per generator family beside real scenes (`sim.data.kinematics`):
speed, acceleration and time-headway distributions of one or more stores, as a figure and a
summary (`spiced report kinematics`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from sim.data.kinematics import family_of, scene_kinematics
from sim.data.store import ScenarioStore

QUANTITIES = (("speed_mps", "speed (m/s)"), ("accel_mps2", "acceleration (m/s²)"),
              ("headway_s", "time headway (s)"))
SPLITS = ("train", "val", "test")


def store_samples(paths: Sequence[Path], limit: int | None = None
                  ) -> dict[str, dict[str, np.ndarray]]:
    """Per group ('real' or a family) the pooled samples of each quantity over the stores'
    scenes (at most `limit` scenes a store)."""
    pooled: dict[str, dict[str, list]] = {}
    for path in paths:
        store, seen = ScenarioStore(path), 0
        for split in SPLITS:
            for scene in store.iter_split(split):
                if limit is not None and seen >= limit:
                    break
                seen += 1
                group = pooled.setdefault(family_of(scene), {k: [] for k, _ in QUANTITIES})
                for key, values in scene_kinematics(scene).items():
                    group[key].append(values)
    return {g: {k: np.concatenate(v) if v else np.zeros(0) for k, v in q.items()}
            for g, q in sorted(pooled.items(), key=lambda item: (item[0] != "real", item[0]))}


def summary(samples: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, dict]]:
    """Per group and quantity: samples, median and the 5th and 95th percentiles."""
    out: dict[str, dict[str, dict]] = {}
    for group, quantities in samples.items():
        out[group] = {}
        for key, values in quantities.items():
            if values.size == 0:
                out[group][key] = {"n": 0}
                continue
            p5, p50, p95 = np.percentile(values, [5, 50, 95])
            out[group][key] = {"n": int(values.size), "median": float(p50), "p5": float(p5),
                               "p95": float(p95)}
    return out


def kinematics_figure(samples: dict[str, dict[str, np.ndarray]], title: str):
    """Three panels (speed, acceleration, headway), a box per group: the box the quartiles,
    whiskers the 5th-95th percentiles, the line the median; real scenes first."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = list(samples)
    fig, axes = plt.subplots(1, 3, figsize=(14, 0.45 * len(groups) + 2.2),
                             constrained_layout=True)
    for ax, (key, label) in zip(axes, QUANTITIES, strict=True):
        data = [samples[g][key] if samples[g][key].size else np.array([np.nan]) for g in groups]
        boxes = ax.boxplot(data, vert=False, whis=(5, 95), showfliers=False,
                           patch_artist=True, tick_labels=groups)
        for patch, group in zip(boxes["boxes"], groups, strict=True):
            patch.set_facecolor("0.75" if group == "real" else "tab:blue")
            patch.set_alpha(0.6)
        ax.set_xlabel(label)
        ax.invert_yaxis()
    fig.suptitle(title)
    return fig
