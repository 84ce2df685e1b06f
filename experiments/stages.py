"""Pipeline stages as frozen specs with content keys, and the function that runs one stage.

A sweep is a graph of stages: demonstrations -> BC anchor -> PPO -> evaluations. Each stage is a
frozen spec of what it computes; its **key** digests that spec (with its kind's `code_version`),
the keys of its inputs and the content digest of the scenario store it reads (what the scenes
mean, not the store's bytes or path), so the same key means the same work. The key leaves out
the git revision on purpose (a stage done at an older commit stays done unless the commit bumped
its kind's code version, see CODE_VERSIONS; the revision is recorded beside it in the ledger)
and leaves out where the work runs (threads, device).

`run_stage` computes one stage into an output folder, given the output folders of its inputs
(the folder's layout by kind: experiments.pipeline.directories). This module is also the spec side
of a sweep (plans and keys, read without running anything), so the runners import what pulls in
torch, numba or pyarrow inside themselves.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, TypeAdapter, model_validator

from experiments.pipeline import directories as dirs
from experiments.pipeline import limits
from experiments.pipeline.specs import (
    KEY_NEUTRAL,
    BCSpec,
    EvalSpec,
    ExpertEvalSpec,
    FrozenSpec,
    PPOSpec,
    RealismSpec,
    SpecError,
    key_values,
    made_scenes_need_a_count,
)
from experiments.pipeline.vocabulary import (
    AnyEvalMode,
    DemoAgents,
    EventBehaviour,
    PedestrianCyclistDriver,
    RealismConfig,
    RealismProtocol,
    ResolvedDevice,
    SceneSource,
    Split,
)
from sim.files import JsonLines

Progress = Callable[[dict], None]

# The version of the code behind the numbers of each stage kind, part of every stage's key.
# The rule: a commit that changes the numbers a kind produces for the same spec and inputs (a
# fixed bug, a new default that the spec does not hold, a changed kernel or metric) bumps that
# kind's entry, so every sweep keys those stages anew and reruns them, and with them everything
# downstream (their keys are inputs of their dependents' keys). What each kind's numbers come
# from: demos sim.demos (teleporting the SDC, observations) and sim.core; bc
# experiments.training.bc, policy, losses; ppo experiments.training.ppo, rl_run, envs, policy,
# losses and sim.core; eval experiments.evaluation.evaluate and sim.core (events, metrics, control);
# interactive sim.data.interactive; realism experiments.evaluation.realism_rollouts and sim.realism.
# A change to the store's content needs no bump (the store's content digest is in the keys), nor
# does one that changes only speed, logging or messages.
CODE_VERSIONS: dict[str, int] = {"demos": 1, "bc": 1, "ppo": 1, "eval": 1, "interactive": 1,
                                 "realism": 1}


def code_version_field(kind: str):
    """The `code_version` field of a kind's spec: the current version (CODE_VERSIONS) unless
    the spec (a stored plan) says which version its stage was planned at."""
    return Field(default_factory=lambda: CODE_VERSIONS[kind], ge=1,
                 description=f"Version of the code behind {kind} stages' numbers "
                             f"(experiments.stages.CODE_VERSIONS; part of the key).")


class DemosStage(FrozenSpec):
    """Human demonstrations extracted from a store's split (DESIGN section 5)."""

    kind: Literal["demos"] = Field("demos", description="Stage kind (discriminator).")
    code_version: int = code_version_field("demos")
    split: Split = Field("train", description="Split of the store the demonstrations come from.")
    agents: DemoAgents = Field(
        "sdc", description="sdc: one trajectory per scene; vehicles: every fully valid moving "
                           "vehicle (for stores with too few SDC logs).")
    minutes: float | None = Field(None, gt=0, le=limits.MINUTES_MAX,
                                  description="Budget in minutes of driving.")
    scenarios: int | None = Field(None, ge=1, le=limits.COUNT_MAX,
                                  description="Budget as a number of scenarios (when no minutes).")


class BCStage(FrozenSpec):
    """The BC anchor fitted to a demonstrations stage's output."""

    kind: Literal["bc"] = Field("bc", description="Stage kind (discriminator).")
    code_version: int = code_version_field("bc")
    bc: BCSpec = Field(description="The BC trainer's spec.")


class PPOStage(FrozenSpec):
    """Self-play PPO on the store's training split, with the KL to an anchor stage when given."""

    kind: Literal["ppo"] = Field("ppo", description="Stage kind (discriminator).")
    code_version: int = code_version_field("ppo")
    ppo: PPOSpec = Field(description="The PPO trainer's spec.")


class EvalStage(FrozenSpec):
    """Closed-loop evaluation of a policy stage's checkpoint (DESIGN section 7). In the modes
    that drive the SDC (human-replay, IDM), scenes without an SDC valid at the start are
    skipped and counted (`skipped_without_sdc`): a store of real scenes mixes WOMD scenes with
    GPUDrive/Nocturne JSON ones that flag none (the importer gives most of them a stand-in ego,
    `sim.data.stand_in`). The expert modes take no policy: they replay the SDC's inferred
    actions (`experiments.evaluation.evaluate.evaluate_expert`, the demonstration-quality table),
    one per store."""

    kind: Literal["eval"] = Field("eval", description="Stage kind (discriminator).")
    code_version: int = code_version_field("eval")
    mode: AnyEvalMode = Field(description="Who the policy drives.")
    split: Split = Field("test", description="Split of the store evaluated on.")
    limit: int | None = Field(None, ge=1, le=limits.COUNT_MAX,
                              description="First N scenarios of the split; None = all.")
    rollouts: int = Field(1, ge=1, le=limits.ROLLOUTS_MAX, description="Rollouts per scenario.")
    episode_steps: int | None = Field(None, ge=1, le=limits.EPISODE_STEPS_MAX,
                                      description="Steps per episode; None = to the log's end.")
    seed: int = Field(0, ge=0, le=limits.SEED_MAX, description="Seed of the first rollout batch.")
    deterministic: bool = Field(False, description="Most likely bins instead of sampling.")
    collision: EventBehaviour = Field(
        "remove", description="A policy agent at its first collision: removed (one event per "
                              "at-fault collision episode), stopped, or driving on.")
    offroad: EventBehaviour = Field(
        "remove", description="A policy agent at its first off-road event, as above.")
    scenes: SceneSource = Field(
        "store", json_schema_extra=KEY_NEUTRAL,
        description="store: the store's split (or the store input's); either-way: `limit` "
                    "scenes of the either-way family made from the split's seed, adding the "
                    "driving-side measure (experiments.evaluation.driving_sides).")

    @model_validator(mode="after")
    def _counted_scenes(self) -> EvalStage:
        made_scenes_need_a_count(self.scenes, self.limit, "limit")
        return self

    def eval_spec(self) -> EvalSpec:
        """The evaluation this stage runs (a policy mode): scenes without an SDC valid at the
        start are skipped and counted in the modes that drive it."""
        return EvalSpec(mode=self.mode, split=self.split, limit=self.limit,
                        rollouts=self.rollouts, seed=self.seed, deterministic=self.deterministic,
                        episode_steps=self.episode_steps, collision=self.collision,
                        offroad=self.offroad, sdc_scenes_only=True, scenes=self.scenes)

    def expert_spec(self) -> ExpertEvalSpec:
        """The evaluation this stage runs (an expert mode)."""
        return ExpertEvalSpec(mode=self.mode, split=self.split, limit=self.limit)


class InteractiveStage(FrozenSpec):
    """The interactive subset: a store of the store's most interactive scenes (every split
    keeps its scenes; `sim.data.interactive` has the rule and where it comes from)."""

    kind: Literal["interactive"] = Field("interactive", description="Stage kind (discriminator).")
    code_version: int = code_version_field("interactive")
    top: int = Field(ge=1, le=limits.COUNT_MAX,
                     description="Scenes kept, the most interactive first (all splits).")
    window_s: float = Field(3.0, ge=0, le=limits.WINDOW_S_MAX,
                            description="Time window of a crossing or merge (s).")
    min_angle_deg: float = Field(0.0, ge=0, le=90,
                                 description="Smallest crossing angle that counts (degrees).")


class RealismStage(FrozenSpec):
    """WOSAC realism of a policy's own rollouts on a split
    (experiments.evaluation.realism_rollouts); scenes with no SDC and no tracks_to_predict, which
    the metric cannot score, are skipped and counted."""

    kind: Literal["realism"] = Field("realism", description="Stage kind (discriminator).")
    code_version: int = code_version_field("realism")
    split: Split = Field("test", description="Split whose scenes are rolled out.")
    limit: int | None = Field(None, ge=1, le=limits.COUNT_MAX,
                              description="First N scenes of the split; None = all.")
    rollouts: int = Field(32, ge=1, le=limits.ROLLOUTS_MAX,
                          description="Rollouts per scene (the challenge: 32).")
    config: RealismConfig = Field("2025", description="Challenge config.")
    seed: int = Field(0, ge=0, le=limits.SEED_MAX,
                      description="Seed of the first scene's rollouts.")
    protocol: RealismProtocol = Field(
        "stop-at-goal", description="At goals: hold the agent there (one that starts there is "
                                    "parked), or drive on "
                                    "(experiments.evaluation.realism_rollouts).")
    pedestrians_cyclists: PedestrianCyclistDriver = Field(
        "policy", description="Who moves pedestrians and cyclists: the policy or constant "
                              "velocity from the current step.")

    def realism_spec(self) -> RealismSpec:
        """The realism evaluation this stage runs; scenes the metric cannot score are skipped
        and counted."""
        return RealismSpec(split=self.split, limit=self.limit, rollouts=self.rollouts,
                           config=self.config, seed=self.seed, protocol=self.protocol,
                           pedestrians_cyclists=self.pedestrians_cyclists,
                           skip_without_targets=True)


StageSpec = Annotated[DemosStage | BCStage | PPOStage | EvalStage | InteractiveStage
                      | RealismStage, Field(discriminator="kind")]
STAGE_ADAPTER: TypeAdapter = TypeAdapter(StageSpec)
READS_STORE = {"demos", "ppo", "eval", "interactive", "realism"}
# What each kind may take as inputs, by role: the role names the upstream stage's output
# ("store": evaluate on an interactive stage's store instead of the sweep's).
INPUT_ROLES = {"demos": set(), "bc": {"demos"}, "ppo": {"anchor"},
               "eval": {"policy", "anchor", "store"}, "interactive": set(),
               "realism": {"policy"}}


def parse_stage(payload: Mapping) -> DemosStage | BCStage | PPOStage | EvalStage:
    """A stage spec from its `model_dump()` (the plan on disk); invalid -> SpecError."""
    try:
        return STAGE_ADAPTER.validate_python(dict(payload))
    except ValueError as exc:
        raise SpecError(f"invalid stage spec: {' '.join(str(exc).split())[:300]}") from exc


def stage_key(spec: FrozenSpec, inputs: Mapping[str, str], store_digest: str | None) -> str:
    """16-hex content key of a stage: its spec, its inputs' keys by role, the store it reads."""
    kind = spec.kind  # type: ignore[attr-defined]
    unknown = sorted(set(inputs) - INPUT_ROLES[kind])
    if unknown:
        raise SpecError(f"{kind} stage cannot take inputs {unknown}")
    payload = {"spec": key_values(spec), "inputs": dict(sorted(inputs.items())),
               "store": store_digest if kind in READS_STORE else None}
    text = json.dumps(payload, sort_keys=True)
    return hashlib.sha256(f"spiced-stage:{text}".encode()).hexdigest()[:16]


def set_thread_counts(num_cpus: int) -> None:
    """Torch, numba and BLAS threads = the CPUs this stage was given (oversubscription on a
    shared CPU costs far more than it gains: 16.5k -> 4.2k steps/s beside one busy process)."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = str(num_cpus)
    import numba
    import torch

    torch.set_num_threads(num_cpus)
    numba.set_num_threads(min(num_cpus, numba.config.NUMBA_NUM_THREADS))


@dataclass(frozen=True)
class StageContext:
    """Where and with what one stage runs (not part of its key)."""

    store: Path
    inputs: Mapping[str, Path]
    out: Path
    num_cpus: int = 1
    device: ResolvedDevice = "cpu"
    progress: Progress = field(default=lambda row: None)
    # A sweep's budget and storage: a PPO stage stops (checkpointed) once `should_stop()`, and
    # `on_checkpoint()` follows each checkpoint it writes (the sweep publishes it).
    should_stop: Callable[[], bool] = field(default=lambda: False)
    on_checkpoint: Callable[[], None] = field(default=lambda: None)


def run_stage(spec, ctx: StageContext) -> dict:
    """Compute one stage into `ctx.out` (created); `ctx.inputs` maps roles to the inputs'
    output folders. Returns the stage's final metrics (JSON-able)."""
    ctx.out.mkdir(parents=True, exist_ok=True)
    runner = {"demos": _run_demos, "bc": _run_bc, "ppo": _run_ppo, "eval": _run_eval,
              "interactive": _run_interactive, "realism": _run_realism}[spec.kind]
    return runner(spec, ctx)


def _run_demos(spec: DemosStage, ctx: StageContext) -> dict:
    from sim.demos.extract import extract_from_store

    manifest = extract_from_store(ctx.store, ctx.out / dirs.DEMOS_DIR, minutes=spec.minutes,
                                  n_scenarios=spec.scenarios, split=spec.split,
                                  agents=spec.agents, overwrite=True)
    return {k: manifest[k] for k in ("rows", "scenarios_used", "budget_met", "minutes_covered")}


def _run_bc(spec: BCStage, ctx: StageContext) -> dict:
    from experiments.training.bc import fit_anchor

    history = JsonLines(ctx.out / dirs.HISTORY, fresh=True)

    def on_epoch(row: dict) -> None:
        history.append(row)
        ctx.progress({"done": row["epoch"], "total": spec.bc.max_epochs, "unit": "epochs",
                  "val_within5": row.get("val_within5")})

    bc = spec.bc.model_copy(update={"device": ctx.device})
    summary = fit_anchor(ctx.inputs["demos"] / dirs.DEMOS_DIR, ctx.out / dirs.ANCHOR, bc,
                         on_epoch=on_epoch)
    return _plain(summary)


def _run_ppo(spec: PPOStage, ctx: StageContext) -> dict:
    from experiments.training.ppo import RunControl
    from experiments.training.rl_run import run_rl

    run_dir = ctx.out / dirs.RUN_DIR
    anchor = _anchor_of(ctx)
    ppo = spec.ppo.model_copy(update={"torch_threads": ctx.num_cpus, "device": ctx.device})
    total = ppo.total_steps

    def on_update(row: dict) -> None:
        ctx.progress({"done": int(row["global_step"]), "total": total, "unit": "steps",
                  "score": row.get("score_recent"), "steps_per_s": row.get("steps_per_s")})

    # A stage resumes its own run; resumable state that cannot be read (a damaged checkpoint,
    # a cut history) would fail every rerun, so the run starts afresh once, saying so here
    # (the stage's log) and in its summary. Its key pins the store and anchor by content, so
    # a sweep directory that moved resumes too.
    summary = run_rl(ctx.store, run_dir, ppo, anchor_path=anchor,
                     resume=(run_dir / dirs.RUN_CHECKPOINT).exists(), on_update=on_update,
                     on_phase=_say_restart, restart_if_damaged=True, inputs_keyed=True,
                     control=RunControl(should_stop=ctx.should_stop,
                                        on_checkpoint=ctx.on_checkpoint))
    return _plain(summary)


def _say_restart(phase: str) -> None:
    if phase.startswith("restarting"):
        print(phase, flush=True)


def _anchor_of(ctx: StageContext) -> Path | None:
    return ctx.inputs["anchor"] / dirs.ANCHOR if "anchor" in ctx.inputs else None


def _run_eval(spec: EvalStage, ctx: StageContext) -> dict:
    from experiments.evaluation.evaluate import (
        evaluate_checkpoint,
        evaluate_expert,
        set_torch_threads,
    )

    ctx.progress({"done": 0, "total": spec.rollouts, "unit": "rollouts"})
    set_torch_threads(ctx.num_cpus)
    store = ctx.inputs["store"] / dirs.STORE_DIR if "store" in ctx.inputs else ctx.store
    out_dir = ctx.out / dirs.EVAL_DIR
    if spec.mode.startswith("expert"):
        return _eval_metrics(evaluate_expert(store, spec.expert_spec(), out_dir))

    def on_progress(done: int, total: int) -> None:
        ctx.progress({"done": done, "total": total, "unit": "scenario rollouts"})

    result = evaluate_checkpoint(policy_checkpoint(ctx.inputs["policy"]), store,
                                 spec.eval_spec(), out_dir=out_dir, anchor=_anchor_of(ctx),
                                 on_progress=on_progress)
    return _eval_metrics(result)


def _eval_metrics(result: dict) -> dict:
    keep = ("metrics", "severity", "agents", "scenarios", "skipped_without_sdc", "weighting",
            "stand_in_sdc_scenes", "collision_behaviour", "offroad_behaviour", "driving_side")
    if "driving_side" not in result:  # only evaluations on either-way scenes measure it
        keep = keep[:-1]
    return _plain({k: result.get(k) for k in keep})


def _run_interactive(spec: InteractiveStage, ctx: StageContext) -> dict:
    from sim.data.interactive import InteractionRule, filter_interactive
    from sim.data.store import ScenarioStore

    rule = InteractionRule(window_s=spec.window_s, min_angle_deg=spec.min_angle_deg)
    summary = filter_interactive(ctx.store, ctx.out / dirs.STORE_DIR, top=spec.top, rule=rule,
                                 overwrite=True)
    if not ScenarioStore(ctx.out / dirs.STORE_DIR).ids("test"):  # its evaluation would fail last
        raise SpecError(f"the interactive subset ({summary['written']} of "
                        f"{summary['with_interaction']} interacting scenes, top {spec.top}) "
                        f"holds no test scene to evaluate on: raise interactive_top")
    return _plain({k: summary[k] for k in ("scanned", "with_interaction", "written")})


def _run_realism(spec: RealismStage, ctx: StageContext) -> dict:
    from experiments.evaluation.evaluate import set_torch_threads
    from experiments.evaluation.realism_rollouts import realism_of_policy

    set_torch_threads(ctx.num_cpus)

    def on_progress(done: int, total: int) -> None:
        ctx.progress({"done": done, "total": total, "unit": "scenes"})

    result = realism_of_policy(str(policy_checkpoint(ctx.inputs["policy"])), ctx.store,
                               spec.realism_spec(), out_dir=ctx.out, on_progress=on_progress)
    return _plain({"mean": result["mean"], "scenes": len(result["scenes"]),
                   "skipped_without_targets": result["skipped_without_targets"],
                   "protocol": spec.protocol, "stand_in_sdc_scenes":
                   result["stand_in_sdc_scenes"]})


def compact_outputs(kind: str, out: Path) -> None:
    """What storage keeps of a finished stage (sweeps.ledger): a PPO checkpoint without its
    resumable state (the optimiser, the RNGs, the environment's state)."""
    if kind == "ppo":
        from experiments.training.ppo_state import compact_checkpoint

        compact_checkpoint(out / dirs.RUN_DIR / dirs.RUN_CHECKPOINT)


def policy_checkpoint(stage_out: Path) -> Path:
    """The checkpoint a policy stage's output folder holds (PPO run or BC anchor)."""
    for candidate in dirs.POLICY_CHECKPOINTS:
        if (stage_out / candidate).exists():
            return stage_out / candidate
    raise SpecError(f"{stage_out} holds no policy checkpoint")


def _plain(value):
    return json.loads(json.dumps(value, default=float))
