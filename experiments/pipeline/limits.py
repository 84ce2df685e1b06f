"""Bounds on the numbers a user gives: the CLI's options (spiced_cli.options) and the fields of
specs and scale files (experiments.pipeline.specs, experiments.stages, sweeps.paper) take them
from here, so a value that is not finite or does not fit the machine is refused in one line,
naming its flag or field, before anything is read or written, rather than overflowing numpy or
torch, exhausting memory, crashing torch's thread pool or training on NaN.

Each cap is far above any setting the paper or its scales use, and far below what would
overflow a 64-bit count or ask for more memory than a machine has. Plain Python (no pydantic):
the CLI imports it while it parses.
"""

from __future__ import annotations

import os

# numpy's SeedSequence takes any non-negative int, but torch's generators stop at 2**64 - 1
# and numpy's legacy global seed at 2**32 - 1; the rollout seeds add at most a few million
# (seed + 1000 k + scene index), which stays far inside both.
SEED_MAX = 2**32 - 1
# More torch threads than this only oversubscribe the cores; a pool of 100,000 crashes torch.
THREADS_MAX = 4 * (os.cpu_count() or 1)
# A spec's thread count travels with a stored run or plan to other machines, so its bound
# cannot depend on this one's cores; torch runs a pool of 1,024 anywhere.
THREAD_POOL_MAX = 1024
# Steps of one episode. Arrays of (steps + 1) x agents are recorded per scene; 10,000 steps is
# 110 WOMD logs (91 steps each) and 17 minutes of driving at 10 Hz.
EPISODE_STEPS_MAX = 10_000
# Rollouts of one scene (WOSAC: 32, the paper's evaluation: 10): a realism evaluation holds
# all of a scene's rollouts at once.
ROLLOUTS_MAX = 1000
# Controlled agents of one update, 8 x the paper's 16,384: the rollout buffer holds agents x
# horizon observations of ~1,100 float32 each, 19 GB at horizon 32.
AGENTS_MAX = 2**17
# Agent transitions of a training run: 500 x the paper's 20 billion.
TOTAL_STEPS_MAX = 10**13
# Rollout steps per update and passes over a batch, both held or repeated in memory.
HORIZON_MAX = 4096
# Counts that allocate nothing by themselves (scenarios, epochs, repeats, batch rows): a
# billion is far above any store, and far below a 64-bit overflow.
COUNT_MAX = 10**9
# Hidden widths of the BC network: a width x width layer of 16,384 is 1 GiB of float32.
WIDTH_MAX = 16_384
# Minutes of human driving: WOMD holds about 34,000; ten million is 19 years.
MINUTES_MAX = 10**7
# Loss weights (lambda, entropy, value): beyond this the weighted term overflows float32 long
# before it says anything about the policy.
LOSS_WEIGHT_MAX = 1e3
# Retries of a stage whose worker died: Ray counts them in a 32-bit int; a stage that dies
# a hundred times will not live the next time.
RETRIES_MAX = 100
# Seeds of one sweep cell: each is a full training run; a thousand plans in seconds.
SWEEP_SEEDS_MAX = 1000
# Collision-box scale: 10 x an agent's size already makes every agent of a scene collide.
BOX_SCALE_MAX = 10.0
# Seconds of a crossing window: longer than any log (WOMD: 9.1 s) means any two crossings.
WINDOW_S_MAX = 60.0
# Traffic density of generated scenes (a multiplier on the traffic placed): the generator's
# own range (sim.generator.DENSITY_MIN and DENSITY_MAX, which a test keeps equal to these).
# Sparser scenes too often hold no vehicle to be the SDC; denser ones could outgrow the WOMD
# shape of 128 agents a scene.
GENERATOR_DENSITY_MIN = 0.25
GENERATOR_DENSITY_MAX = 3.2
# The newest generator version (sim.generator.GENERATOR_VERSION, which a test keeps equal to
# this): `data generate --generator-version` makes any version from 1 to it, scene for scene.
GENERATOR_VERSION_MAX = 3
