"""The choices the layers share, as Literal types defined once: specs, stages, the evaluation
and realism entry points, the CLI's options and the sweeps import them from here.

Plain `typing` only (no torch, no pydantic), so the CLI imports it without slowing `--help`.
`sim/` cannot import this package; where the simulator has the same word (`sim.core.events.
EventBehaviour`), tests/experiments/pipeline/test_vocabulary.py checks that both list the same
choices.
"""

from __future__ import annotations

from typing import Literal, get_args

StageKind = Literal["demos", "bc", "ppo", "eval", "interactive", "realism"]  # sweep stages
# A sweep stage's status (sweeps.ledger.Ledger.state; the reports take it from there): done,
# stale (done.json unreadable, or an output missing or changed), failed, partial (outputs of an
# interrupted attempt) or missing (no output yet).
StageStatus = Literal["done", "missing", "stale", "failed", "partial"]
Split = Literal["train", "val", "test"]
Device = Literal["auto", "cpu", "cuda"]  # auto: CUDA when present, else CPU
ResolvedDevice = Literal["cpu", "cuda"]
NetworkPreset = Literal["cpu", "paper"]
CoPlayers = Literal["self-play", "human-replay"]
# How PPO draws its training scenes: uniform shuffled cycles through the pool, or a curriculum
# toward the scenes it fails on (experiments.training.curriculum).
SceneSampler = Literal["uniform", "failure"]
DemoAgents = Literal["sdc", "vehicles"]
# Where PPO's training scenes and an evaluation's scenes come from: the sweep's store, or scenes
# of the generator's either-way family made from the split's own seed
# (experiments.pipeline.scene_sources).
SceneSource = Literal["store", "either-way"]
# What happens to a policy agent at its first collision or off-road event.
EventBehaviour = Literal["continue", "stop", "remove"]

# Closed-loop evaluation: who the policy drives (DESIGN section 7) ...
EvalMode = Literal["self-play", "human-replay", "idm"]
# ... or the SDC's inferred actions replayed without a policy (DESIGN section 5).
ExpertMode = Literal["expert-discrete", "expert-continuous"]
AnyEvalMode = Literal[EvalMode, ExpertMode]
EVAL_MODES: tuple[str, ...] = get_args(EvalMode)
EXPERT_MODES: tuple[str, ...] = get_args(ExpertMode)
SDC_MODES: tuple[str, ...] = ("human-replay", "idm")  # the modes in which the policy drives the SDC
Weighting = Literal["agents", "scenes"]

# A policy given by a word instead of a checkpoint: uniform random bins, and the WOSAC realism
# baselines (the logged future; constant velocity from the current step).
RANDOM_POLICY = "random"
RealismBaseline = Literal["log", "constant-velocity"]
REALISM_BASELINES: tuple[str, ...] = get_args(RealismBaseline)

# WOSAC realism of a policy's own rollouts (experiments.evaluation.realism_rollouts).
RealismConfig = Literal["2024", "2025"]
RealismProtocol = Literal["stop-at-goal", "drive-on"]
PedestrianCyclistDriver = Literal["policy", "constant-velocity"]
REALISM_PROTOCOLS: tuple[str, ...] = get_args(RealismProtocol)
PEDESTRIAN_CYCLIST_DRIVERS: tuple[str, ...] = get_args(PedestrianCyclistDriver)

# The paper's grids (sweeps.paper builds their plans) and those beyond it (sweeps.beyond).
GridName = Literal["human-data-scaling", "map-scaling", "single-vs-multi", "kl-coef",
                   "curriculum", "anchor-coplayers", "convention-switch", "map-pilot"]
# The evaluation role of a policy on scenes it trained on: self-play on the first scenes of its
# own training set (sweeps.paper `Cells`), beside the held-out `eval/self-play`.
TRAIN_SCENES_ROLE = "eval/self-play/train"
