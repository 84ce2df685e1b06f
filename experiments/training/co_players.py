"""Which training agents the frozen BC anchor drives instead of the learner (PPOSpec's
`anchor_co_player_share`).

The unit is a world of a training pool. In a world of n controlled agents one always stays
with the learner (its SDC when the SDC is controlled, else its first controlled agent), so
every world trains the learner among whatever co-players it has; of the other m = n - 1, the
anchor drives k = floor(p m) + [u < p m - floor(p m)] with u uniform (stochastic rounding:
E[k] = p m exactly, which plain rounding would not give for the few-agent worlds where p m
is below one half), chosen uniformly among the m. All draws come from one generator seeded by
the pool's own seed, so the assignment is a function of the run's seed and is redrawn with
every pool (experiments.training.envs: each group's pool of scenes at its resets), never
stored: a resumed run recomputes it.

Why per world and pool, not per slot: training slots are handed from world to world as
agents finish (sim.core.slots), so a slot is no agent's identity; a role per agent of a drawn
world keeps who drives whom fixed for the episodes of that world, changes only where an
episode starts (so the learner's recurrent state never spans both roles), and the learner
meets each scene with different anchor-driven neighbours from pool to pool.
"""

from __future__ import annotations

import numpy as np

# The stream of a pool's seed the assignment draws from (sim.core.slots uses 1 for its
# world queue), so it leaves the pool's other draws as they were without co-players.
CO_PLAYER_STREAM = 2


def co_player_rows(world_of: np.ndarray, is_sdc: np.ndarray, share: float,
                   rng: np.random.Generator) -> np.ndarray:
    """bool [K]: the controlled agents (rows, `world_of` [K] their worlds' ids, `is_sdc` [K])
    the anchor drives, by the rule in the module docstring; all False at share 0."""
    world_of = np.asarray(world_of)
    k = world_of.size
    if share <= 0 or k == 0:
        return np.zeros(k, bool)
    worlds, local = np.unique(world_of, return_inverse=True)
    keeper = _keepers(local, np.asarray(is_sdc, bool), worlds.size)
    others = np.bincount(local, minlength=worlds.size) - 1
    exact = share * others
    count = np.floor(exact).astype(np.int64)
    count += rng.random(worlds.size) < exact - count
    key = rng.random(k)
    key[keeper] = np.inf  # the keeper sorts last in its world and is never among the first k
    order = np.lexsort((key, local))
    first = np.searchsorted(local[order], np.arange(worlds.size))
    rank = np.empty(k, np.int64)
    rank[order] = np.arange(k) - first[local[order]]
    return rank < count[local]


def _keepers(local: np.ndarray, is_sdc: np.ndarray, num_worlds: int) -> np.ndarray:
    """bool [K]: per world, its SDC row, or its first row when it has no SDC row."""
    keeper = np.zeros(local.size, bool)
    rows = np.arange(local.size)
    first = np.full(num_worlds, local.size, np.int64)
    np.minimum.at(first, local, rows)
    sdc_row = np.full(num_worlds, local.size, np.int64)
    np.minimum.at(sdc_row, local[is_sdc], rows[is_sdc])
    keeper[np.where(sdc_row < local.size, sdc_row, first)] = True
    return keeper
