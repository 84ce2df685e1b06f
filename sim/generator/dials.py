"""Traffic dials (version 3 on): how dense a scene's traffic is and which agents make it up.

The population draws every count from a few fixed numbers (queue lengths at junction approaches,
vehicles leaving on exits, the spacing of lane traffic, pedestrians on the sidewalks, the chance
that a kerb-lane agent is a cyclist). The dials scale those numbers and nothing else:

- `density` (> 0, default 1) multiplies the expected number of agents placed: the spacing of
  lane traffic is divided by it, the binomial queue and exit counts keep their success chance
  and take `density` times as many trials (fractional trials by a lower chance), the
  pedestrian count is multiplied by it. Room still limits a queue (a lane holds what fits), so
  the counts grow less than `density` on short approaches. The cap on agents per scene
  (`agent_cap`) grows with it, up to the WOMD shape (`WOMD_MAX_AGENTS`).
- `agent_mix` (`AGENT_MIXES`) scales the chance of a cyclist in a kerb lane and the pedestrian
  count: `mixed` is the population as drawn without dials, `vehicles` has neither cyclists nor
  pedestrians, `vru_heavy` three times the cyclists and two and a half times the pedestrians.

At the defaults every scaling is a multiplication or division by exactly 1.0 and the same random
draws happen in the same order, so the scenes are bit for bit those generated without dials.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

AgentMix = Literal["mixed", "vehicles", "vru_heavy"]
AGENT_MIX_NAMES: tuple[str, ...] = get_args(AgentMix)
# (cyclist scale, pedestrian scale) of each mix.
AGENT_MIXES: dict[str, tuple[float, float]] = {"mixed": (1.0, 1.0), "vehicles": (0.0, 0.0),
                                               "vru_heavy": (3.0, 2.5)}
DEFAULT_DENSITY = 1.0
DEFAULT_MIX = "mixed"
# A WOMD scenario (its tf.Example form) holds at most 128 agents: the shape every generated
# scene keeps, so the densest dial is the one whose agent cap reaches it.
WOMD_MAX_AGENTS = 128
# Below this a scene too often holds no vehicle that stays in view for the whole log.
DENSITY_MIN = 0.25


@dataclass(frozen=True)
class TrafficDials:
    """A scene's traffic dials: density (> 0) and agent mix (`AGENT_MIXES`)."""

    density: float = DEFAULT_DENSITY
    agent_mix: str = DEFAULT_MIX

    @property
    def cyclist_scale(self) -> float:
        return AGENT_MIXES[self.agent_mix][0]

    @property
    def pedestrian_scale(self) -> float:
        return AGENT_MIXES[self.agent_mix][1]

    def is_default(self) -> bool:
        return self.density == DEFAULT_DENSITY and self.agent_mix == DEFAULT_MIX

    def agent_cap(self, base: int) -> int:
        """Agents a scene may keep: `base` (the cap without dials), `density` times it when
        denser."""
        return base if self.density <= 1.0 else math.ceil(base * self.density)

    def count(self, rng: np.random.Generator, trials: int, p: float) -> int:
        """A binomial count of `trials` draws at chance `p`, with `density` times the mean:
        ceil(trials * density) draws at the chance that gives it (exactly `trials` draws at
        `p` at density 1)."""
        n = math.ceil(trials * self.density)
        return int(rng.binomial(n, min(1.0, p * (trials * self.density / n))))

    def spacing(self, spacing_m: float) -> float:
        """Mean spacing (m) of lane traffic: divided by the density."""
        return spacing_m / self.density

    def pedestrians(self, count: int) -> int:
        """Pedestrians to place for `count` drawn without dials."""
        return int(round(count * self.density * self.pedestrian_scale))


DEFAULT_DIALS = TrafficDials()
