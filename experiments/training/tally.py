"""Outcome tallies of training episodes: per-slot flags of the running episodes and the rates
of those that ended (score, goal, collision, off-road), over one update and a recent window.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass, field

import numpy as np


@dataclass
class EpisodeTally:
    """Per-slot outcome flags of the running episodes, and finished-episode totals.

    Totals cover the episodes that ended in the current update, and (the `_recent` rates) in
    the last `window` updates: episodes of all slots end together at the episode length, so
    one update's rates swing between a handful of early finishers and everyone.
    """

    n: int
    window: int = 8
    goal: np.ndarray = field(init=False)
    collision: np.ndarray = field(init=False)
    offroad: np.ndarray = field(init=False)
    finished: dict[str, float] = field(default_factory=dict)
    earlier: collections.deque = field(init=False)

    def __post_init__(self) -> None:
        self.goal = np.zeros(self.n, bool)
        self.collision = np.zeros(self.n, bool)
        self.offroad = np.zeros(self.n, bool)
        self.earlier = collections.deque(maxlen=self.window - 1)
        self.reset_totals()

    def reset_totals(self) -> None:
        """Close the current update's totals (kept for the recent window) and start anew."""
        if self.finished and self.window > 1:
            self.earlier.append(self.finished)
        self.finished = {"episodes": 0.0, "goal": 0.0, "collision": 0.0, "offroad": 0.0,
                         "score": 0.0}

    def record(self, info: dict, ended: np.ndarray, active: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        """Count the episodes ending at this step; -> ([N] the slots whose episode ended,
        [N] whether it succeeded: goal reached with no collision and no off-road)."""
        self.goal |= info["goal_reached"] & active
        self.collision |= info["collision"] & active
        self.offroad |= info["offroad"] & active
        ended = ended & (active | self.goal | self.collision | self.offroad)
        # Episodes the env flags `unscored` are trained on but not counted (see
        # experiments/training/envs.py: the score must not lean toward short episodes).
        unscored = info.get("unscored")
        scored = ended if unscored is None else ended & ~np.asarray(unscored, bool)
        if scored.any():
            f = self.finished
            f["episodes"] += scored.sum()
            f["goal"] += self.goal[scored].sum()
            f["collision"] += self.collision[scored].sum()
            f["offroad"] += self.offroad[scored].sum()
            f["score"] += (self.goal & ~self.collision & ~self.offroad)[scored].sum()
        success = self.goal & ~self.collision & ~self.offroad
        if ended.any():
            self.goal[ended] = self.collision[ended] = self.offroad[ended] = False
        return ended, success

    def rates(self) -> dict[str, float]:
        recent = {k: sum(t[k] for t in self.earlier) + v for k, v in self.finished.items()}
        return _rates(self.finished, "") | _rates(recent, "_recent")

    def state_dict(self) -> dict:
        return {"flags": np.stack([self.goal, self.collision, self.offroad]),
                "finished": dict(self.finished), "earlier": list(self.earlier)}

    def load_state_dict(self, state: dict) -> None:
        self.goal[:], self.collision[:], self.offroad[:] = np.asarray(state["flags"])
        self.finished = {k: float(v) for k, v in state["finished"].items()}
        self.earlier.clear()
        self.earlier.extend({k: float(v) for k, v in t.items()} for t in state["earlier"])


def _rates(totals: dict[str, float], suffix: str) -> dict[str, float]:
    """Totals -> score, goal/collision/off-road rates and the episode count (none if 0)."""
    n = totals["episodes"]
    if n == 0:
        return {}
    return {(f"{k}_rate" if k != "score" else "score") + suffix: v / n
            for k, v in totals.items() if k != "episodes"} | {f"episodes{suffix}": n}
