"""Experiment specs: frozen pydantic models, every field described, loadable from TOML or YAML.

A run stores its resolved spec (`model_dump()`), so a spec plus a seed names what was run;
`spec_hash` gives a stable digest used to recognise finished sweep cells.

Presets:
- network presets for the RL policy: `paper` (DESIGN section 6, ~650k parameters) and `cpu`
  (narrower shared trunk and LSTM, for this 2-core CPU);
- PPO presets: `paper` (the paper's GPU hyperparameters: 20B steps, batch 524,288) and `cpu`
  (the same algorithm scaled down: batch 16,384, minibatch 4,096, named so in every run).
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from experiments.pipeline.limits import (
    AGENTS_MAX,
    COUNT_MAX,
    EPISODE_STEPS_MAX,
    HORIZON_MAX,
    LOSS_WEIGHT_MAX,
    ROLLOUTS_MAX,
    SEED_MAX,
    THREAD_POOL_MAX,
    TOTAL_STEPS_MAX,
    WIDTH_MAX,
)
from experiments.pipeline.vocabulary import (
    CoPlayers,
    Device,
    EvalMode,
    EventBehaviour,
    ExpertMode,
    NetworkPreset,
    PedestrianCyclistDriver,
    RealismConfig,
    RealismProtocol,
    SceneSampler,
    SceneSource,
    Split,
    Weighting,
)
from sim.errors import SpicedError

# Why training removes an agent at its first collision or off-road event (the spec's default):
# - it is what PufferDrive's current defaults do (`collision_behavior = 2`,
#   `offroad_behavior = 2`, remove), in the same version line whose goal rule (remove at the
#   goal) the paper and DESIGN section 4 describe; PufferDrive 2.0 (respawn at the goal) and
#   GPUDrive's PPO baseline used ignore, i.e. continue. The paper's own code is not published
#   ("code forthcoming"), so its setting cannot be read off; this is the closest evidence.
# - the return of an agent's episode is then +1 (goal), -1 (an event) or 0 (time out), the
#   same outcome the score metric counts, and an agent cannot pay one penalty and then drive
#   on through the grass or through other cars to its goal.
# Evaluation keeps its own definitions (the simulator's default: agents continue, every event
# of the episode is counted).


class SpecError(SpicedError):
    """A spec file is missing, unreadable, or has invalid or unknown fields."""


AdamBeta = Annotated[float, Field(ge=0, lt=1)]


class FrozenSpec(BaseModel):
    """Base of every spec: immutable, unknown fields rejected, every float finite (a NaN or
    infinite learning rate, lambda or budget would train on NaN or overflow a count); the
    bounds of the numbers come from experiments.pipeline.limits."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


# Marks a field added after stage keys were first recorded: at its default it is left out of a
# stage's key and a spec's hash (`key_values`), so the stages that seeded studies already hold
# keep their keys and stay done when a later feature adds a field; any other value is keyed.
KEY_NEUTRAL = {"key_neutral_default": True}


def made_scenes_need_a_count(source: str, count: int | None, field: str) -> None:
    """Made scenes (`SceneSource` other than the store) need a count: the family has no end."""
    if source != "store" and count is None:
        raise ValueError(f"{source} scenes need {field} (how many to make)")


def key_values(spec: FrozenSpec) -> dict:
    """The spec's dump (JSON mode) without the KEY_NEUTRAL fields that hold their default,
    nested specs included: what stage keys and spec hashes digest."""
    values = spec.model_dump(mode="json")
    for name, info in type(spec).model_fields.items():
        value = getattr(spec, name)
        extra = info.json_schema_extra
        if isinstance(extra, dict) and extra.get("key_neutral_default") and \
                value == info.default:
            del values[name]
        elif isinstance(value, FrozenSpec):
            values[name] = key_values(value)
    return values


class BCSpec(FrozenSpec):
    """Behavioural cloning of SDC demonstrations (DESIGN section 5)."""

    seed: int = Field(0, ge=0, le=SEED_MAX,
                      description="Seed of initialisation, the validation split and batching.")
    width: int = Field(128, ge=8, le=WIDTH_MAX,
                       description="Hidden width of each per-stream encoder MLP.")
    hidden: int = Field(512, ge=8, le=WIDTH_MAX,
                        description="Width of the two shared layers after pooling.")
    learning_rate: float = Field(1e-4, gt=0, le=1, description="Adam learning rate.")
    batch_size: int = Field(2048, ge=1, le=COUNT_MAX, description="Samples per gradient step.")
    max_epochs: int = Field(200, ge=1, le=COUNT_MAX,
                            description="Upper bound on passes over the training part.")
    patience: int = Field(10, ge=1, le=COUNT_MAX,
                          description="Epochs without validation improvement to stop.")
    val_fraction: float = Field(0.1, gt=0, lt=1,
                                description="Share of demonstration scenarios held out for "
                                            "validation (split by scenario, not by step).")
    device: Device = Field("auto", description="auto = CUDA when present, else CPU.")


# The refusal of co-players without an anchor (the trainer, `run_rl` and a sweep's cells).
CO_PLAYERS_NEED_ANCHOR = ("anchor_co_player_share > 0 needs an anchor checkpoint (--anchor): the "
                          "anchor drives the co-players, also at kl_coef 0")


class PPOSpec(FrozenSpec):
    """Self-play PPO with a KL penalty toward a frozen BC anchor (DESIGN section 6)."""

    network: NetworkPreset = Field("cpu", description="RL network preset (see policy.py).")
    total_steps: int = Field(2_000_000, ge=1, le=TOTAL_STEPS_MAX,
                             description="Agent transitions to train on (every controlled agent "
                                         "counts once per environment step).")
    num_agents: int = Field(512, ge=1, le=AGENTS_MAX,
                            description="Target number of controlled agents across worlds.")
    horizon: int = Field(32, ge=1, le=HORIZON_MAX,
                         description="Rollout steps per update (BPTT length).")
    minibatch_size: int = Field(4096, ge=1, le=COUNT_MAX,
                                description="Transitions per minibatch.")
    update_epochs: int = Field(1, ge=1, le=HORIZON_MAX,
                               description="Passes over each rollout batch.")
    learning_rate: float = Field(4.26e-3, gt=0, le=1,
                                 description="Adam learning rate at the start.")
    anneal_lr: bool = Field(True, description="Anneal the learning rate linearly to zero.")
    adam_betas: tuple[AdamBeta, AdamBeta] = Field((0.9, 0.999), description="Adam betas.")
    adam_eps: float = Field(1e-8, gt=0, le=1, description="Adam epsilon.")
    clip_coef: float = Field(0.2, gt=0, description="PPO ratio clip epsilon.")
    value_clip: float = Field(0.2, gt=0, description="Value-function clip around old values.")
    entropy_coef: float = Field(0.001, ge=0, le=LOSS_WEIGHT_MAX,
                                description="Entropy bonus weight c_H.")
    value_coef: float = Field(2.0, ge=0, le=LOSS_WEIGHT_MAX, description="Value loss weight c_v.")
    kl_coef: float = Field(0.0, ge=0, le=LOSS_WEIGHT_MAX,
                           description="lambda, weight of KL(anchor || policy); 0.075 in the "
                                       "paper, 0 = unregularised self-play.")
    kl_sample_fraction: float = Field(
        1.0, gt=0, le=1,
        description="Share of each minibatch's counted transitions on which the anchor is run "
                    "for the KL term, drawn uniformly: an unbiased estimate of the mean KL at "
                    "that share of the anchor's cost; 1 = every transition.")
    gamma: float = Field(0.99, gt=0, le=1, description="Discount factor.")
    gae_lambda: float = Field(0.95, ge=0, le=1, description="GAE lambda.")
    max_grad_norm: float = Field(1.0, gt=0, description="Global gradient-norm clip.")
    episode_steps: int = Field(90, ge=1, le=EPISODE_STEPS_MAX,
                               description="Self-play episode length in transitions (90 = the "
                                           "whole 91-step log; longer episodes drop logged "
                                           "co-players at the log's end).")
    collision_behaviour: EventBehaviour = Field(
        "remove", description="After a collision: continue (drive on), stop (done, frozen in "
                              "place as an obstacle) or remove (done, out of the scene); "
                              "PufferDrive's ignore / stop / remove. The penalty is paid once "
                              "per event. Default remove: see the note at EventBehaviour.")
    offroad_behaviour: EventBehaviour = Field(
        "remove", description="After crossing a road edge: continue, stop or remove, as for "
                              "collisions; the penalty is paid once per event.")
    episode_phases: int = Field(
        4, ge=1, le=AGENTS_MAX,
        description="Groups of worlds whose episodes run at evenly spread phases (the "
                    "first episode of group g is cut short by g/phases of its "
                    "length), so each rollout mixes early and late steps; 1 = "
                    "lock-step, every world resets at once (as runs before this "
                    "field did). At most one group per agent.")
    world_restarts: bool = Field(
        True, description="A world none of whose controlled agents is live starts its next "
                          "episode at once (same scenario), so its slots keep learning; the "
                          "score counts only the episodes drawn at group resets. False: its "
                          "slots idle until the group's next episode (runs before this field).")
    co_players: CoPlayers = Field("self-play",
                                  description="self-play: the policy drives every controllable "
                                              "agent; human-replay: the SDC only, others logged.")
    anchor_co_player_share: float = Field(
        0.0, ge=0, lt=1, json_schema_extra=KEY_NEUTRAL,
        description="Share of each self-play world's other controlled agents (all but one: "
                    "the SDC, or the world's first agent without one) driven by the frozen BC "
                    "anchor, sampling its action distribution, instead of the learner; their "
                    "transitions are not trained on nor in the training score (reported apart "
                    "as anchor_*). Drawn per world at each pool draw from the group's seed "
                    "(experiments.training.co_players). Needs an anchor, also at kl_coef 0; "
                    "0 = every agent is the learner's.")
    train_scenarios: int | None = Field(None, ge=1, le=COUNT_MAX,
                                        description="Use only the first N training scenarios "
                                                    "(map-scaling); None = all.")
    scene_sampler: SceneSampler = Field(
        "uniform", json_schema_extra=KEY_NEUTRAL,
        description="How worlds draw their training scenes: uniform (shuffled cycles through "
                    "the pool) or failure (a curriculum: each scene in proportion to the "
                    "policy's smoothed failure rate on it, with a floor; "
                    "experiments.training.curriculum).")
    sampler_smoothing: float = Field(
        0.25, gt=0, le=1, json_schema_extra=KEY_NEUTRAL,
        description="failure sampler: weight of each rollout's failure rate in a scene's "
                    "moving average (1: the last rollout alone).")
    sampler_floor: float = Field(
        0.3, ge=0, le=1, json_schema_extra=KEY_NEUTRAL,
        description="failure sampler: share of the draw kept uniform, so every scene keeps "
                    "at least floor / N of it (1: the uniform draw, 0: failure alone).")
    training_scenes: SceneSource = Field(
        "store", json_schema_extra=KEY_NEUTRAL,
        description="store: the store's training split; either-way: train_scenarios scenes of "
                    "the generator's either-way family (no side forced), made from the "
                    "training seed (experiments.pipeline.scene_sources), the store unread.")
    checkpoint_every: int = Field(50, ge=1, le=COUNT_MAX,
                                  description="Updates between checkpoints.")
    seed: int = Field(0, ge=0, le=SEED_MAX,
                      description="Seed of initialisation, scenario sampling and actions.")
    device: Device = Field("auto", description="auto = CUDA when present, else CPU.")
    torch_threads: int | None = Field(
        None, ge=1, le=THREAD_POOL_MAX,
        description="CPU threads for torch (None: torch's default, one per core). "
                    "On a CPU shared with other jobs 1 can beat 2: idle threads "
                    "of a busy core stall every matmul.")

    @model_validator(mode="after")
    def _co_players_need_self_play(self) -> PPOSpec:
        if self.anchor_co_player_share > 0 and self.co_players != "self-play":
            raise ValueError("anchor_co_player_share > 0 needs co_players self-play (in "
                             "human-replay the learner drives the SDC alone)")
        return self

    @model_validator(mode="after")
    def _counted_scenes(self) -> PPOSpec:
        made_scenes_need_a_count(self.training_scenes, self.train_scenarios, "train_scenarios")
        return self

    @property
    def batch_size(self) -> int:
        """Transitions per update: agents x horizon."""
        return self.num_agents * self.horizon


PPO_PRESETS: dict[str, dict] = {
    # Both keep torch_threads at its default, one per core: on an idle 2-core CPU two threads
    # train the cpu preset ~1.3x faster than one. Runs that share the CPU with other jobs (e.g.
    # two at once) should pass 1 each (`--threads 1`).
    "cpu": {"network": "cpu", "num_agents": 512, "horizon": 32, "minibatch_size": 4096},
    # The paper's batch of 524,288 transitions at horizon 32 means 16,384 agents per update.
    "paper": {"network": "paper", "total_steps": 20_000_000_000, "num_agents": 16384,
              "horizon": 32, "minibatch_size": 32768},
}


def ppo_preset(name: str, flags: Mapping[str, str] | None = None, **overrides) -> PPOSpec:
    """A PPO spec from a named preset with field overrides (validated; `flags` as in
    `build_spec`)."""
    if name not in PPO_PRESETS:
        raise SpecError(f"unknown PPO preset {name!r}; choose one of {', '.join(PPO_PRESETS)}")
    return build_spec(PPOSpec, {**PPO_PRESETS[name], **overrides}, flags)


class EvalSpec(FrozenSpec):
    """What a closed-loop evaluation of a policy computes (DESIGN section 7): the scenes, the
    rollouts and the rules; `experiments.evaluation.evaluate.evaluate_checkpoint` takes it, `spiced
    eval` builds it from its options and an eval stage from its fields (the paper's defaults)."""

    mode: EvalMode = Field("human-replay", description="Who the policy drives: every "
                           "controllable agent (self-play), or the SDC among logged agents "
                           "(human-replay) or IDM-driven ones (idm).")
    split: Split = Field("test", description="Split of the store evaluated on.")
    limit: int | None = Field(None, ge=1, le=COUNT_MAX,
                              description="First N scenarios of the split; None = all.")
    rollouts: int = Field(1, ge=1, le=ROLLOUTS_MAX, description="Rollouts per scenario.")
    seed: int = Field(0, ge=0, le=SEED_MAX,
                      description="Seed of the rollouts: batch b of rollout k uses seed + 1000 k "
                                  "+ the index of b's first scenario.")
    deterministic: bool = Field(False, description="Most likely bins instead of sampling.")
    episode_steps: int | None = Field(None, ge=1, le=EPISODE_STEPS_MAX,
                                      description="Steps per episode; None = to the log's end.")
    weighting: Weighting = Field("agents", description="agents: every metric pooled over agent "
                                 "episodes (the paper's); scenes: mean of scene means.")
    collision: EventBehaviour = Field("remove", description="A policy agent at its first "
                                      "collision: removed (one event per at-fault collision "
                                      "episode), stopped, or driving on.")
    offroad: EventBehaviour = Field("remove", description="A policy agent at its first "
                                    "off-road event, as for collisions.")
    sdc_scenes_only: bool = Field(False, description="In the modes that drive the SDC, evaluate "
                                  "only the scenarios whose SDC is valid at the start, counting "
                                  "the others in skipped_without_sdc, instead of refusing.")
    scenes: SceneSource = Field("store", json_schema_extra=KEY_NEUTRAL,
                                description="store: the store's split; either-way: `limit` "
                                            "scenes of the either-way family made from the "
                                            "split's seed, with the driving-side measure.")

    @model_validator(mode="after")
    def _counted_scenes(self) -> EvalSpec:
        made_scenes_need_a_count(self.scenes, self.limit, "limit")
        return self


class ExpertEvalSpec(FrozenSpec):
    """What an evaluation of the inferred expert computes (the demonstration-quality table):
    the SDC of each scene driven by its inferred actions, every other agent replaying its log;
    `experiments.evaluation.evaluate.evaluate_expert` takes it, an expert eval stage builds it."""

    mode: ExpertMode = Field("expert-discrete", description="The SDC's inferred actions "
                             "snapped to the action bins (discrete) or as inferred (continuous).")
    split: Split = Field("test", description="Split of the store evaluated on.")
    limit: int | None = Field(None, ge=1, le=COUNT_MAX,
                              description="First N scenarios of the split; None = all.")
    weighting: Weighting = Field("agents", description="agents: every metric pooled over agent "
                                 "episodes (the paper's); scenes: mean of scene means.")


class RealismSpec(FrozenSpec):
    """What a WOSAC realism evaluation of a policy's own rollouts computes
    (`experiments.evaluation.realism_rollouts.realism_of_policy`; `spiced eval realism --policy` and
    the realism stage build it)."""

    split: Split | None = Field(None, description="Only the scenes of this split of a store; "
                                "None = every scene of the source (a TFRecord has no splits).")
    limit: int | None = Field(None, ge=1, le=COUNT_MAX, description="First N scenes; None = all.")
    rollouts: int = Field(32, ge=1, le=ROLLOUTS_MAX,
                          description="Rollouts per scene (the challenge: 32).")
    config: RealismConfig = Field("2025", description="Challenge config.")
    seed: int = Field(0, ge=0, le=SEED_MAX,
                      description="Seed of the first scene's rollouts (scene k: seed + k).")
    deterministic: bool = Field(False, description="Most likely bins instead of sampling (all "
                                                   "rollouts equal).")
    protocol: RealismProtocol = Field("stop-at-goal", description="At goals: hold the agent "
                                      "there (one that starts there is parked), or drive on.")
    pedestrians_cyclists: PedestrianCyclistDriver = Field(
        "policy", description="Who moves pedestrians and cyclists: the policy or constant "
                              "velocity from the current step.")
    skip_without_targets: bool = Field(False, description="Leave out the scenes with no SDC and "
                                       "no tracks_to_predict, which the metric cannot score, "
                                       "counting them in skipped_without_targets, instead of "
                                       "refusing.")


SpecT = TypeVar("SpecT", bound=FrozenSpec)


def build_spec(cls: type[SpecT], values: dict, flags: Mapping[str, str] | None = None) -> SpecT:
    """Validate a dict into a spec; pydantic errors become one clear line. `flags` maps fields
    to the command-line flags that set them, so a rejected value is named by its flag
    (`--lr 0: Input should be greater than 0`) rather than by the spec's field."""
    try:
        return cls(**values)
    except ValidationError as exc:
        first = exc.errors()[0]
        field = str(first["loc"][0]) if first["loc"] else ""
        if flags and field in flags:
            raise SpecError(f"{flags[field]} {values.get(field)}: {first['msg']}") from exc
        if not first["loc"]:  # a rule across fields (a model validator) names them itself
            raise SpecError(f"{cls.__name__}: {first['msg'].removeprefix('Value error, ')}"
                            ) from exc
        where = ".".join(str(p) for p in first["loc"])
        raise SpecError(f"{cls.__name__}: {where}: {first['msg']}") from exc


def load_spec(path: str | Path, cls: type[SpecT]) -> SpecT:
    """Read a spec from a .toml, .yaml/.yml or .json file."""
    path = Path(path)
    if not path.is_file():
        raise SpecError(f"spec file {path} does not exist")
    try:
        text = path.read_text()
        if path.suffix == ".toml":
            values = tomllib.loads(text)
        elif path.suffix in (".yaml", ".yml"):
            import yaml

            values = yaml.safe_load(text) or {}
        elif path.suffix == ".json":
            values = json.loads(text)
        else:
            raise SpecError(f"{path}: spec files are .toml, .yaml, .yml or .json")
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise SpecError(f"cannot parse spec {path}: {exc}") from exc
    except Exception as exc:  # yaml's errors do not share a base with ValueError
        if type(exc).__module__.startswith("yaml"):
            raise SpecError(f"cannot parse spec {path}: {' '.join(str(exc).split())}") from exc
        raise
    if not isinstance(values, dict):
        raise SpecError(f"{path}: a spec file holds a table of fields")
    return build_spec(cls, values)


def spec_hash(spec: FrozenSpec) -> str:
    """Stable 16-hex digest of a spec's resolved fields (key order does not matter)."""
    payload = json.dumps(key_values(spec), sort_keys=True)
    return hashlib.sha256(f"{type(spec).__name__}:{payload}".encode()).hexdigest()[:16]


def resolved_values(spec: FrozenSpec) -> dict:
    """The spec's fields as a run used them: the device it ran on ('auto' resolved) and, for
    specs with `torch_threads`, the thread count (None resolved to torch's current setting)."""
    import torch

    values = spec.model_dump(mode="json")
    if "device" in values:
        values["device"] = resolve_device(values["device"])
    if "torch_threads" in values and values["torch_threads"] is None:
        values["torch_threads"] = torch.get_num_threads()
    return values


def resolve_device(device: Device) -> str:
    """'auto' -> 'cuda' when available, else 'cpu'; asking for CUDA without one is an error."""
    import torch

    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise SpecError("device 'cuda' requested but CUDA is not available")
    return device
