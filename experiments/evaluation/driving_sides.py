"""The driving-side measure over an evaluation's episodes (the convention-switch grid).

Each episode (one scene, one rollout) gives the right and left distance its policy agents
drove while passing oncoming traffic (`sim.core.driving_side`: signed offset from the yellow
centre line, seen along the heading), and its right-side share. The summary is the mean share
over the episodes where it is defined, with a 95 % interval (normal, mean +- 1.96 s.e. over
episodes, clipped to [0, 1]), beside the share pooled over all distance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sim.core.driving_side import centre_segments, right_share, side_distances

Z_95 = 1.96


@dataclass
class DrivingSides:
    """Accumulates per-episode right/left distances from an evaluation's batch rollouts."""

    rows: list[dict] = field(default_factory=list)

    def add(self, out, scenarios: list, rollout: int) -> None:
        """One batch (`out`: experiments.evaluation.evaluate.BatchRollout) of `scenarios`."""
        r = out.rollout
        for w, scenario in enumerate(scenarios):
            agents = np.flatnonzero(r.world_of == w)
            measured = out.policy[agents] & r.present[0, agents]
            right, left = side_distances(r.x[:, agents], r.y[:, agents], r.heading[:, agents],
                                         r.present[:, agents], centre_segments(scenario),
                                         measured)
            self.rows.append({"scenario_id": scenario.scenario_id, "rollout": rollout,
                              "right_m": right, "left_m": left,
                              "share": right_share(right, left)})

    def summary(self) -> dict:
        return summarise_shares([row["share"] for row in self.rows],
                                sum(row["right_m"] for row in self.rows),
                                sum(row["left_m"] for row in self.rows))


def summarise_shares(shares: list[float], right_m: float, left_m: float) -> dict:
    """Mean right-side share over the episodes where it is defined, its s.e. and 95 % interval,
    the pooled share, and the per-episode shares (None where undefined)."""
    defined = np.array([s for s in shares if not math.isnan(s)], np.float64)
    n = int(defined.size)
    mean = float(defined.mean()) if n else None
    se = float(defined.std(ddof=1) / math.sqrt(n)) if n > 1 else None
    lo = hi = None
    if se is not None:
        lo, hi = max(0.0, mean - Z_95 * se), min(1.0, mean + Z_95 * se)
    return {"share_mean": mean, "share_se": se, "share_lo": lo, "share_hi": hi,
            "episodes": n, "undefined_episodes": len(shares) - n,
            "pooled_share": right_share(right_m, left_m) if right_m + left_m > 0 else None,
            "right_m": right_m, "left_m": left_m,
            "shares": [None if math.isnan(s) else float(s) for s in shares]}
