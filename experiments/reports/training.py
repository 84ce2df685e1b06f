"""Whether a PPO run plateaued: its final training score and its gain over the last quarter of
training, from the run's history (one row per update, `experiments.training.ppo` logs `global_step`,
`score` and `episodes`).

  final score   the episode-weighted training score of the updates in the last 10 % of the
                run's steps, (0.9 T, T] with T the run's last `global_step`
  gain          final score minus the score of the window a quarter of the run earlier,
                (0.65 T, 0.75 T]: near zero once the run has plateaued; still rising, it is
                what another quarter of training might have added

The training score is a noisy per-update rate (a few hundred episodes per update at the small
scale), so each window averages tens of updates; an update in which no episode ended logs no
score and weighs nothing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

FINAL_SHARE = 0.10
GAIN_LAG = 0.25


@dataclass(frozen=True)
class Plateau:
    """One run's training summary: steps trained, final score, gain over the last quarter
    (None where a window holds no scored update)."""

    steps: int
    final_score: float | None
    gain: float | None


def gain_windows(end_step: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """The (start, end] step windows a run of `end_step` steps compares: the one a quarter of
    the run before its end, then the final one."""
    earlier_end = (1.0 - GAIN_LAG) * end_step
    return ((earlier_end - FINAL_SHARE * end_step, earlier_end),
            ((1.0 - FINAL_SHARE) * end_step, end_step))


def window_score(rows: Sequence[dict], start_step: float, end_step: float) -> float | None:
    """The episode-weighted mean training score of the updates with start < global_step <= end
    (an update without `episodes` weighs one); None when none of them has a score."""
    total, weight = 0.0, 0.0
    for row in rows:
        step, score = row.get("global_step"), row.get("score")
        if step is None or score is None or not start_step < step <= end_step:
            continue
        if not math.isfinite(float(score)):
            continue
        w = float(row.get("episodes", 1.0) or 0.0)
        total += w * float(score)
        weight += w
    return total / weight if weight > 0 else None


def plateau(rows: Sequence[dict]) -> Plateau | None:
    """A run's `Plateau` from its history rows; None for an empty history."""
    steps = [int(r["global_step"]) for r in rows if r.get("global_step") is not None]
    if not steps:
        return None
    end = max(steps)
    earlier, final = (window_score(rows, low, high) for low, high in gain_windows(end))
    gain = final - earlier if final is not None and earlier is not None else None
    return Plateau(end, final, gain)
