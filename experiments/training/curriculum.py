"""A scenario curriculum for PPO: training scenes drawn in proportion to the policy's recent
failure on them, with a floor on every scene's probability.

Per scene s of a pool of N, after each rollout:
  failure rate  r_s = failed / finished agent-episodes of s that ended in the rollout, where an
                episode *failed* unless it reached its goal with no collision and no off-road
                (1 - the training score's success): the sampler chases the same quantity the
                training score measures, and a timeout, a crash or leaving the road all count.
                Every finished episode counts, scored or not: the rate is a ratio within one
                scene, so the episodes a fast-failing world adds weigh on that scene alone.
  smoothed      f_s <- (1 - a) f_s + a r_s for the scenes with an episode in the rollout
                (a = `smoothing`); the others keep f_s. Every f_s starts at FAILURE_PRIOR = 1:
                a scene never seen counts as failing, so the sampler draws it early.
  probability   p_s = floor / N + (1 - floor) f_s / sum_t f_t: a mixture of the uniform draw
                (weight `floor`) and the failure-proportional one, so every scene keeps at
                least floor / N, the p_s sum to 1, floor = 1 is the uniform draw, floor = 0
                pure failure sampling. When every f_s is 0 (nothing fails) p is uniform.

Pure functions of arrays, and `SceneCurriculum`, the state a trainer carries and checkpoints.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from experiments.pipeline.specs import PPOSpec, SpecError
from sim.errors import SpicedError

FAILURE_PRIOR = 1.0


def smoothed_failure(failure: np.ndarray, episodes: np.ndarray, failures: np.ndarray,
                     smoothing: float) -> np.ndarray:
    """The exponential moving average f [N] after one rollout of `episodes` [N] finished
    episodes per scene of which `failures` [N] failed (module docstring)."""
    seen = episodes > 0
    rate = np.divide(failures, episodes, out=np.zeros(len(failure)), where=seen)
    return np.where(seen, (1.0 - smoothing) * failure + smoothing * rate, failure)


def scene_probabilities(failure: np.ndarray, floor: float) -> np.ndarray:
    """p [N]: floor / N + (1 - floor) f / sum(f), uniform when sum(f) is 0."""
    n = len(failure)
    total = float(np.sum(failure))
    share = failure / total if total > 0 else np.full(n, 1.0 / n)
    return floor / n + (1.0 - floor) * share


def entropy_bits(p: np.ndarray) -> float:
    """Shannon entropy of a distribution in bits (log2 N for the uniform draw over N)."""
    nonzero = p[p > 0]
    return float(-(nonzero * np.log2(nonzero)).sum())


@dataclass
class SceneCurriculum:
    """The smoothed failure f [N] of a pool's scenes and this rollout's episode counts."""

    num_scenes: int
    smoothing: float
    floor: float
    failure: np.ndarray = field(init=False)
    episodes: np.ndarray = field(init=False)
    failures: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        if self.num_scenes < 1:
            raise SpicedError("a scene curriculum needs at least one scene")
        self.failure = np.full(self.num_scenes, FAILURE_PRIOR)
        self.episodes = np.zeros(self.num_scenes)
        self.failures = np.zeros(self.num_scenes)

    def record(self, scenes: np.ndarray, failed: np.ndarray) -> None:
        """Count finished episodes: `scenes` [E] pool indices, `failed` [E] bool."""
        scenes = np.asarray(scenes, np.int64)
        if scenes.size and (scenes.min() < 0 or scenes.max() >= self.num_scenes):
            raise SpicedError(f"an episode's scene index is outside the pool of "
                              f"{self.num_scenes} scenes")
        np.add.at(self.episodes, scenes, 1.0)
        np.add.at(self.failures, scenes, np.asarray(failed, np.float64))

    def probabilities(self) -> np.ndarray:
        return scene_probabilities(self.failure, self.floor)

    def end_rollout(self) -> np.ndarray:
        """Fold this rollout's counts into f, clear them; -> the new probabilities."""
        self.failure = smoothed_failure(self.failure, self.episodes, self.failures,
                                        self.smoothing)
        self.episodes[:] = 0.0
        self.failures[:] = 0.0
        return self.probabilities()

    def summary(self) -> dict[str, float]:
        """What the training history logs: the draw's entropy (bits; uniform: log2 N), its
        largest and smallest scene probability, and the mean smoothed failure."""
        p = self.probabilities()
        return {"sampler_entropy_bits": entropy_bits(p), "sampler_max_p": float(p.max()),
                "sampler_min_p": float(p.min()), "sampler_mean_failure":
                float(self.failure.mean())}

    def state_dict(self) -> dict:
        """JSON-able: the smoothed failure and the counts of the rollout in progress."""
        return {"failure": self.failure.tolist(), "episodes": self.episodes.tolist(),
                "failures": self.failures.tolist()}

    def load_state_dict(self, state: dict) -> None:
        failure = np.asarray(state["failure"], np.float64)
        if failure.shape != (self.num_scenes,):
            raise SpicedError(f"the saved curriculum covers {failure.size} scenes, this run "
                              f"{self.num_scenes}")
        self.failure = failure
        self.episodes = np.asarray(state["episodes"], np.float64)
        self.failures = np.asarray(state["failures"], np.float64)


def scene_curriculum(env, spec: PPOSpec) -> SceneCurriculum | None:
    """The curriculum of a failure-sampler run, its first probabilities (uniform: every scene
    at the prior) set on `env` before its first reset; None for the uniform sampler."""
    if spec.scene_sampler == "uniform":
        return None
    if not hasattr(env, "set_scene_weights"):
        raise SpecError(f"scene_sampler {spec.scene_sampler!r} needs an environment that draws "
                        "scenes from a pool (experiments.training.envs.TrainingEnv)")
    curriculum = SceneCurriculum(env.num_scenes, spec.sampler_smoothing, spec.sampler_floor)
    env.set_scene_weights(curriculum.probabilities())
    return curriculum
