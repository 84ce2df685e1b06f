"""The paper's grids (human-data scaling, map scaling, single vs multi-agent, KL coefficient) at
three scales, as pure functions scale x seeds -> Plan.

Scales (why these numbers):
- smoke: a whole grid in minutes on a 2-core CPU, for CI, `make demo` and first contact. Budgets
  shrink to what a 120-scene generated store holds (anchors of 1-8 minutes, maps of 4-64
  scenes) and PPO trains two updates: it checks the plumbing, not the paper's effects.
- small: hours on a 2-core CPU, enough to test the paper's effects across seeds. Why each number:
  - 150-step episodes in training and in self-play evaluation: at 90 steps (the log's length)
    the anchored policy's training score plateaus at 0.71-0.75, since a human-paced driver often
    cannot reach its goal within the log; at 150 it trains to 0.90 by 2-4M steps and lambda 0 to
    0.95 (docs/results/training-semantics). Human-replay and IDM evaluations last the log's 91
    steps, as logged co-players end with it.
  - PPO_STEPS_SMALL steps per run (see there): enough that lambda 0 plateaus in every seed.
  - At least 3 seeds per cell (`--seeds 3`); seed s fits its own BC anchors (BC seed s on the same
    demonstrations), since an anchor's closed-loop quality is one draw as much as a PPO run is.
  - 1,000 training scenarios for every cell whose grid does not vary them: the map grid's
    largest count, so the human-data grid's lambda 0 and 30-minute cells are the map grid's
    1,000-scenario cells (the same stages, run once).
  - Anchors of 10, 30 and 180 minutes (67-1200 scenes: a 2,000-scene generated store holds them;
    1800 minutes, 12,000 scenes, is a day of generation and BC training here), BC capped at 20
    epochs. Maps of 10, 100 and 1000 scenes. 200 test scenes x 2 rollouts per evaluation.
- paper: the paper's numbers (DESIGN sections 5-7): anchors of 10, 30, 180, 1800 minutes, maps
  of 10 to 50,000 scenes, 20B steps with the paper preset, 10,000 test scenes x 10 rollouts.
  For a GPU Ray cluster.
Every scale's PPO runs the anchor on a quarter of each minibatch's live transitions
(`KL_SAMPLE_FRACTION`, see there). Every cell's PPO stage is followed by evaluations in
self-play, human-replay and idm on the test split, human-replay and idm on the test part of the
interactive subset (the severity and interactive tables), and WOSAC realism of its own rollouts;
every anchor is also evaluated closed-loop in human-replay (the anchors table); the store's test
split is replayed once on the SDC's inferred discrete and continuous actions (the inferred-expert
table). A grid beyond the paper may also ask for a self-play evaluation on the cell's own
training scenes (`TRAIN_SCENES_ROLE`); no paper cell has one.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field

from experiments.pipeline import limits
from experiments.pipeline.specs import (
    CO_PLAYERS_NEED_ANCHOR,
    BCSpec,
    FrozenSpec,
    PPOSpec,
    SpecError,
    build_spec,
    load_spec,
    ppo_preset,
)
from experiments.pipeline.vocabulary import EVAL_MODES, TRAIN_SCENES_ROLE, GridName
from experiments.stages import (
    BCStage,
    DemosStage,
    EvalStage,
    InteractiveStage,
    PPOStage,
    RealismStage,
)
from sweeps.grids import PlanBuilder, format_number

# The anchor's share of each minibatch. The KL term is an unbiased estimate of the
# mean KL at any share, so the share only trades its noise for the anchor's cost. Measured with
# `spiced bench train --preset cpu` on 200 generated scenes, 1024 agents, after every slot
# learns (~95 % live; 2-core CPU, load about 4, one repeat each): lambda 0.075 at share 1.0
# trained 5,415 steps/s, at 0.5 7,171; the update's anchor cost is linear in the share (1.36 s
# of update per 0.5 of share), so share 1 costs about half the lambda 0 rate, 0.5 about 0.7x and
# 0.25 about 0.8x, the first to meet the goal of >= 0.75x lambda 0 (DESIGN section 9). Noise:
# a 4,096-transition minibatch then still gives the anchor ~970 live transitions, so the KL
# estimate's standard error is 2x that of share 1 (1/sqrt(share)); the term is a smooth,
# bounded per-state divergence, not an advantage-weighted score, so at 970 samples its noise
# stays far below that of the clipped surrogate estimated on the same minibatch. The
# training-semantics comparison (docs/results/training-semantics) already trained lambda 0.075
# at 0.25. Lower shares save less than 10 % more and double the noise again.
KL_SAMPLE_FRACTION = 0.25
# PPO steps of a small-scale run. The training-semantics study's lambda 0 run on 150-step
# episodes (512 agents, 100 scenes, before every slot learned) scored 0.57 in 4-6M, 0.76 in
# 6-8M, 0.92 in 8-10M and 0.94-0.95 from 14M on. Single seeds take off at very different
# times: rerun on a fresh store, the same code scored 0.37 and the current trainer 0.26 at
# 5.5-6M (docs/results/every-slot-learns). 10M is where the study's run had reached 0.92 and
# what the 8-hour budget of the two main grids allows; training_curves.png shows, one line per
# seed, whether each lambda 0 run plateaued.
PPO_STEPS_SMALL = 10_000_000
PositiveMinutes = Annotated[float, Field(gt=0, le=limits.MINUTES_MAX)]
ScenarioCount = Annotated[int, Field(ge=1, le=limits.COUNT_MAX)]
KlCoef = Annotated[float, Field(ge=0, le=limits.LOSS_WEIGHT_MAX)]
CoPlayerShare = Annotated[float, Field(ge=0, lt=1)]


class ScaleSpec(FrozenSpec):
    """How big every grid is at one scale."""

    name: str = Field(pattern=r"^[A-Za-z0-9_.-]+$",
                      description="Scale name (smoke, small, paper, or a custom scale's).")
    anchor_minutes: tuple[PositiveMinutes, ...] = Field(
        min_length=1, description="Human-data budgets of the anchors (minutes of SDC driving).")
    reference_minutes: float = Field(
        gt=0, le=limits.MINUTES_MAX,
        description="The anchor budget of the grids that fix one (the paper's 30 minutes).")
    map_train_scenarios: tuple[ScenarioCount, ...] = Field(
        min_length=1, description="Training-scenario counts of the map-scaling grid.")
    kl_coef: float = Field(0.075, gt=0, le=limits.LOSS_WEIGHT_MAX,
                           description="lambda of the regularised cells.")
    kl_coefs: tuple[KlCoef, ...] = Field((0.0, 0.01, 0.025, 0.075, 0.2), min_length=1,
                                         description="lambda values of the kl-coef grid.")
    co_player_shares: tuple[CoPlayerShare, ...] = Field(
        (0.0, 0.25, 0.5), min_length=1,
        description="Shares of each world's other agents the anchor drives in the "
                    "anchor-coplayers grid (sweeps.beyond_coplayers).")
    demo_agents: Literal["sdc", "vehicles"] = Field(
        "sdc", description="Who gives demonstrations (vehicles where SDC logs are too few).")
    bc: BCSpec = Field(description="BC trainer spec of every anchor.")
    ppo: PPOSpec = Field(description="PPO spec of every cell before the grid's own changes.")
    eval_limit: int | None = Field(ge=1, le=limits.COUNT_MAX,
                                   description="Test scenarios per evaluation (None: all).")
    eval_rollouts: int = Field(ge=1, le=limits.ROLLOUTS_MAX,
                               description="Rollouts per test scenario.")
    interactive_top: int = Field(
        ge=1, le=limits.COUNT_MAX,
        description="Scenes of the interactive subset (the most interactive of the whole "
                    "store; its test part is evaluated in human-replay).")
    realism_limit: int = Field(ge=1, le=limits.COUNT_MAX,
                               description="Test scenes of the realism evaluation.")
    realism_rollouts: int = Field(32, ge=1, le=limits.ROLLOUTS_MAX,
                                  description="Rollouts per realism scene (WOSAC: 32).")
    num_cpus_per_ppo: int = Field(1, ge=1, le=limits.THREAD_POOL_MAX,
                                  description="CPUs the scheduler gives a PPO stage.")
    convention_train_scenes: int = Field(
        200, ge=1, le=limits.COUNT_MAX,
        description="Either-way scenes the convention-switch grid's PPO trains on.")
    convention_eval_scenes: int = Field(
        100, ge=1, le=limits.COUNT_MAX,
        description="Held-out either-way scenes its driving-side evaluation rolls out.")


SCALES: dict[str, ScaleSpec] = {
    "smoke": ScaleSpec(
        name="smoke", anchor_minutes=(1, 2, 4, 8), reference_minutes=4,
        map_train_scenarios=(4, 16, 64),
        bc=BCSpec(max_epochs=3, patience=2, batch_size=512, learning_rate=1e-3),
        ppo=ppo_preset("cpu", total_steps=8192, num_agents=128, minibatch_size=2048,
                       checkpoint_every=1, kl_sample_fraction=KL_SAMPLE_FRACTION),
        eval_limit=8, eval_rollouts=1, interactive_top=40, realism_limit=2,
        realism_rollouts=4, convention_train_scenes=16, convention_eval_scenes=4),
    "small": ScaleSpec(
        name="small", anchor_minutes=(10, 30, 180), reference_minutes=30,
        map_train_scenarios=(10, 100, 1000),
        bc=BCSpec(max_epochs=20, patience=4, batch_size=2048, learning_rate=3e-4),
        ppo=ppo_preset("cpu", total_steps=PPO_STEPS_SMALL, episode_steps=150,
                       train_scenarios=1000, checkpoint_every=20,
                       kl_sample_fraction=KL_SAMPLE_FRACTION),
        eval_limit=200, eval_rollouts=2, interactive_top=1000, realism_limit=50),
    "paper": ScaleSpec(
        name="paper", anchor_minutes=(10, 30, 180, 1800), reference_minutes=30,
        map_train_scenarios=(10, 100, 1000, 10000, 50000),
        bc=BCSpec(), ppo=ppo_preset("paper", episode_steps=150, checkpoint_every=200,
                                    kl_sample_fraction=KL_SAMPLE_FRACTION),
        eval_limit=10000, eval_rollouts=10, interactive_top=20000, realism_limit=1000,
        num_cpus_per_ppo=4, convention_train_scenes=2000, convention_eval_scenes=1000),
}


# A paper cell's evaluation stages by role (`Cells.trained`), in the order cells list them.
EVALUATION_ROLES = (*(f"eval/{mode}" for mode in EVAL_MODES), "interactive",
                    "eval/human-replay/interactive", "eval/idm/interactive",
                    "eval/expert-discrete", "eval/expert-continuous", "eval/realism")
# Roles a grid may ask for beyond the paper's (`Cells.trained(evaluations=...)`); a cell asking
# for none (the paper's grids) gets EVALUATION_ROLES only, so their plans hold none of these.
EXTRA_EVALUATION_ROLES = (TRAIN_SCENES_ROLE,)
KNOWN_EVALUATION_ROLES = (*EVALUATION_ROLES, *EXTRA_EVALUATION_ROLES)


class Cells:
    """Adds the stages of the paper's cells to a builder: anchors, PPO, evaluations."""

    def __init__(self, builder: PlanBuilder, scale: ScaleSpec, train_count: int | None = None):
        self.b = builder
        self.scale = scale
        self.train_count = train_count

    def anchor(self, minutes: float, seed: int) -> dict[str, str]:
        """The anchor of a cell of `seed`: the budget's demonstrations (shared by all seeds)
        and a BC fit of its own seed."""
        demos = self.b.stage(DemosStage(minutes=minutes, agents=self.scale.demo_agents))
        bc_spec = build_spec(BCSpec, {**self.scale.bc.model_dump(), "seed": seed})
        bc = self.b.stage(BCStage(bc=bc_spec), demos=demos)
        anchor_eval = self.b.stage(self._eval("human-replay", None), policy=bc)
        return {"demos": demos, "bc": bc, "anchor-eval/human-replay": anchor_eval}

    def trained(self, ppo: PPOSpec, anchor: dict[str, str] | None,
                evaluations: Sequence[str] | None = None) -> dict[str, str]:
        """The PPO stage and its evaluations by role (`evaluations`: only these roles, for a
        grid whose report reads fewer than the paper's or one of EXTRA_EVALUATION_ROLES;
        None: the paper's, EVALUATION_ROLES)."""
        stages = dict(anchor or {})
        bc = stages.get("bc")
        stages["ppo"] = self.b.stage(PPOStage(ppo=ppo), anchor=bc)
        wanted = EVALUATION_ROLES if evaluations is None else tuple(evaluations)
        unknown = sorted(set(wanted) - set(KNOWN_EVALUATION_ROLES))
        if unknown:
            raise SpecError(f"unknown evaluation roles {unknown}; choose from "
                            f"{', '.join(KNOWN_EVALUATION_ROLES)}")
        interactive = None
        if any(role.endswith("interactive") for role in wanted):
            interactive = self.b.stage(InteractiveStage(top=self.scale.interactive_top))
        for role, (spec, inputs) in self._evaluations(ppo, stages["ppo"], bc,
                                                      interactive).items():
            # The interactive store comes with its evaluations (a cell lists every stage it
            # needs).
            if role in wanted or (role == "interactive" and interactive is not None):
                stages[role] = self.b.stage(spec, **inputs)
        return stages

    def _evaluations(self, ppo: PPOSpec, policy: str, bc: str | None,
                     interactive: str | None) -> dict[str, tuple]:
        """Every evaluation of a paper cell by role: (stage spec, inputs by role); the
        interactive subset's evaluations read `interactive`'s store."""
        out: dict[str, tuple] = {}
        for mode in EVAL_MODES:
            steps = ppo.episode_steps if mode == "self-play" else None
            out[f"eval/{mode}"] = (self._eval(mode, steps), {"policy": policy, "anchor": bc})
        out["interactive"] = (InteractiveStage(top=self.scale.interactive_top), {})
        for mode in ("human-replay", "idm"):
            out[f"eval/{mode}/interactive"] = (self._eval(mode, None), {
                "policy": policy, "anchor": bc, "store": interactive})
        # Inferred-expert replay needs no policy: one stage per store and action kind, shared
        # by every cell (same key), so the demonstration-quality table fills.
        for mode in ("expert-discrete", "expert-continuous"):
            out[f"eval/{mode}"] = (EvalStage(mode=mode, limit=self.scale.eval_limit), {})
        out["eval/realism"] = (RealismStage(limit=self.scale.realism_limit,
                                            rollouts=self.scale.realism_rollouts),
                               {"policy": policy})
        out[TRAIN_SCENES_ROLE] = (self._train_scenes_eval(ppo), {"policy": policy, "anchor": bc})
        return out

    def _train_scenes_eval(self, ppo: PPOSpec) -> EvalStage:
        """Self-play on scenes the policy trained on: the trainer reads the first
        `train_scenarios` scenes of the training split (all when None; made either-way scenes
        likewise, experiments.training.rl_run.training_scenes), and this evaluation the first
        min(train_scenarios, eval_limit) of the same, so every scene it rolls out was trained
        on and it costs no more than the held-out evaluation."""
        counts = [c for c in (ppo.train_scenarios, self.scale.eval_limit) if c is not None]
        return EvalStage(mode="self-play", split="train", limit=min(counts) if counts else None,
                         rollouts=self.scale.eval_rollouts, episode_steps=ppo.episode_steps,
                         scenes=ppo.training_scenes)

    def _eval(self, mode: str, episode_steps: int | None) -> EvalStage:
        return EvalStage(mode=mode, limit=self.scale.eval_limit,
                         rollouts=self.scale.eval_rollouts, episode_steps=episode_steps)

    def add(self, name: str, params: dict, ppo_changes: dict, minutes: float | None,
            evaluations: Sequence[str] | None = None) -> None:
        # Validated (model_copy(update=...) would not be): a grid value out of range is a
        # SpecError naming it, before any stage of the plan exists.
        ppo = build_spec(PPOSpec, {**self.scale.ppo.model_dump(), **ppo_changes})
        if self.train_count is not None and ppo.train_scenarios == self.train_count:
            # Every training scene is the same work as no limit: one stage for the map grid's
            # largest count and the other grids' cells (the cell keeps its count).
            params = {"train_scenarios": ppo.train_scenarios, **params}
            ppo = ppo.model_copy(update={"train_scenarios": None})
        if ppo.anchor_co_player_share > 0 and minutes is None:
            raise SpecError(f"cell {name}: {CO_PLAYERS_NEED_ANCHOR}")
        anchor = self.anchor(minutes, ppo.seed) if minutes is not None else None
        full = {"anchor_minutes": minutes, "kl_coef": ppo.kl_coef, "seed": ppo.seed,
                "train_scenarios": ppo.train_scenarios, "co_players": ppo.co_players, **params}
        self.b.cell(name, full, self.trained(ppo, anchor, evaluations))


def human_data_scaling(cells: Cells, seeds: Sequence[int]) -> None:
    """Anchor budgets at lambda = kl_coef, plus the unregularised baseline."""
    lam = cells.scale.kl_coef
    for seed in seeds:
        for minutes in cells.scale.anchor_minutes:
            cells.add(f"human-data/anchor={format_number(minutes)}m/kl={format_number(lam)}"
                      f"/seed={seed}", {}, {"kl_coef": lam, "seed": seed}, minutes)
        cells.add(f"human-data/anchor=none/kl=0/seed={seed}", {},
                  {"kl_coef": 0.0, "seed": seed}, None)


def map_scaling(cells: Cells, seeds: Sequence[int]) -> None:
    """Training-scenario counts x (lambda 0, lambda = kl_coef with the reference anchor)."""
    map_cells(cells, seeds, "map")


def map_cells(cells: Cells, seeds: Sequence[int], prefix: str,
              evaluations: Sequence[str] | None = None) -> None:
    """The map grid's cells named `prefix/...`, evaluated in `evaluations` (None: the paper's):
    a grid built on them has the map grid's PPO stages (and those evaluations it shares)."""
    lam, ref = cells.scale.kl_coef, cells.scale.reference_minutes
    for seed in seeds:
        for n in cells.scale.map_train_scenarios:
            base = {"train_scenarios": n, "seed": seed}
            cells.add(f"{prefix}/scenarios={n}/kl=0/seed={seed}", {},
                      {**base, "kl_coef": 0.0}, None, evaluations)
            cells.add(f"{prefix}/scenarios={n}/anchor={format_number(ref)}m"
                      f"/kl={format_number(lam)}/seed={seed}", {}, {**base, "kl_coef": lam}, ref,
                      evaluations)


def single_vs_multi(cells: Cells, seeds: Sequence[int]) -> None:
    """Co-players self-play (multi-agent) vs human-replay (single-agent: the SDC among logged
    agents), lambda 0 and kl_coef. The self-play cells are the other grids' cells (same stages)."""
    lam, ref = cells.scale.kl_coef, cells.scale.reference_minutes
    for seed in seeds:
        for co_players in ("self-play", "human-replay"):
            base = {"co_players": co_players, "seed": seed}
            if co_players == "human-replay":
                # Logged co-players end with the log: single-agent episodes last its 90 steps.
                base["episode_steps"] = 90
            cells.add(f"agents/co-players={co_players}/kl=0/seed={seed}", {},
                      {**base, "kl_coef": 0.0}, None)
            cells.add(f"agents/co-players={co_players}/anchor={format_number(ref)}m"
                      f"/kl={format_number(lam)}/seed={seed}", {}, {**base, "kl_coef": lam}, ref)


def kl_coef(cells: Cells, seeds: Sequence[int]) -> None:
    """lambda over kl_coefs with the reference anchor (lambda 0 trains without one)."""
    ref = cells.scale.reference_minutes
    for seed in seeds:
        for lam in cells.scale.kl_coefs:
            anchor = ref if lam > 0 else None
            label = f"anchor={format_number(ref)}m" if lam > 0 else "anchor=none"
            cells.add(f"kl/kl={format_number(lam)}/{label}/seed={seed}", {},
                      {"kl_coef": lam, "seed": seed}, anchor)


# The paper's grids; sweeps.plans adds the beyond-the-paper ones (sweeps.beyond).
GRIDS: dict[GridName, Callable[[Cells, Sequence[int]], None]] = {
    "human-data-scaling": human_data_scaling,
    "map-scaling": map_scaling,
    "single-vs-multi": single_vs_multi,
    "kl-coef": kl_coef,
}


def resolve_scale(value: str) -> ScaleSpec:
    """A named scale, or a custom one from a .toml / .yaml / .json file of ScaleSpec fields."""
    if value in SCALES:
        return SCALES[value]
    if Path(value).suffix in (".toml", ".yaml", ".yml", ".json"):
        try:
            return load_spec(value, ScaleSpec)
        except SpecError as exc:
            text = str(exc)
            raise SpecError(text if value in text else f"--scale {value}: {text}") from exc
    raise SpecError(f"unknown scale {value!r}; choose one of {', '.join(SCALES)} or give a "
                    f"scale file (.toml, .yaml, .json)")
