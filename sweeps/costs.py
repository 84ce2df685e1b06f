"""The cost model of a plan: the hours its stages still need on one worker (at the sweep's
own measured PPO rates where it has them, else assumed ones) and the bytes its storage will
hold once every stage is done (what `--plan` prints, `--budget` schedules by, and `sweep
status` estimates from storage)."""

from __future__ import annotations

import statistics
from collections.abc import Mapping
from typing import Literal, get_args

from sweeps.grids import Plan, StageNode
from sweeps.ledger import Ledger

SECONDS_PER_SCENARIO = 9.0
# Rates assumed for the cost estimate until the sweep has finished PPO stages of its own, in
# agent steps/s of one PPO stage, for lambda 0 and for anchored stages. cpu: one torch thread
# per stage, two stages at once on the 2-core development machine, with every slot learning
# (world restarts): a lambda 0 run on 150-step episodes trained at a median 4,000 steps/s
# beside another run and the machine's other jobs (load 4-6); the anchor on a quarter of each
# minibatch (kl_sample_fraction 0.25) costs 0.83x lambda 0's rate (`spiced bench train`, quiet,
# docs/results/every-slot-learns). paper: DESIGN section 9's GPU figure for both.
PpoKind = Literal["lambda 0", "anchored"]
PPO_KINDS: tuple[PpoKind, ...] = get_args(PpoKind)
ASSUMED_TRAIN_RATE = {"cpu": {"lambda 0": 4_000.0, "anchored": 3_300.0},
                      "paper": {"lambda 0": 390_000.0, "anchored": 390_000.0}}
ASSUMED_EVAL_RATE = 50_000.0  # agent steps/s of closed-loop evaluation
# A BC stage on CPU: a fixed cost (loading, validation, the fit summary) plus demonstration rows
# x epochs at a rate; the small-scale sweep's 10-, 30- and 180-minute anchors (78k, 360k and
# 2.16M row-epochs in 233, 415 and 1,532 s) fit 184 s + 1,600 row-epochs/s.
ASSUMED_BC_FIXED_S = 180.0
ASSUMED_BC_RATE = 1_600.0
ROWS_PER_DEMO_MINUTE = 600  # 10 Hz
# A realism stage per scene and rollout (rollouts and the WOSAC metric together): the small
# sweep's realism stages, 50 scenes x 32 rollouts, took 95-130 s at load 2-4 (up to 358 s loaded).
ASSUMED_REALISM_S_PER_ROLLOUT = 0.0625
ASSUMED_SMALL_STAGE_S = 60.0  # demonstrations and the interactive filter at small scale
# What storage holds of a finished stage, in bytes (compacted: sweeps.ledger): the policy's
# weights by network preset (the cpu network's state dict is 0.78 MB), the BC anchor (width
# 128), one history row per PPO update or BC epoch, an evaluation's records per episode row
# and per stage (summary, Parquet footer), a realism stage's per-scene results, and the
# records, log and progress of any stage; histories are kept gzip-compressed (a PPO row is about
# 800 bytes of JSON, 250 compressed). Uncompacted, a PPO checkpoint carries its optimiser
# and environment state too (about 3x the weights at 1,024 agents). Measured on smoke and
# small stages (docs/results/durable-storage.md).
STORED_POLICY_BYTES = {"cpu": 0.80e6, "paper": 2.65e6}
STORED_RESUME_FACTOR = 4.0
STORED_ANCHOR_BYTES = 2.55e6
STORED_HISTORY_ROW_BYTES = {"ppo": 250.0, "bc": 120.0}  # gzip-compressed in storage
STORED_EPISODE_ROW_BYTES = 12.0
STORED_EVAL_FIXED_BYTES = 12_000.0
STORED_REALISM_SCENE_BYTES = 600.0
STORED_RECORD_BYTES = 5_000.0
STORED_DEMO_MINUTE_BYTES = 2.8e6


def stage_statuses(plan: Plan, ledger: Ledger) -> dict[str, str]:
    return {key: ledger.status(key) for key in plan.order()}


def plan_cost(plan: Plan, ledger: Ledger, facts_test: int, agents_per_scenario: float,
              rerun: frozenset[str] = frozenset()) -> dict:
    """Agent steps of the stages not yet done (or to `rerun`), and hours at the measured (else
    assumed) rates: PPO stages at the rate of their kind (lambda 0 or anchored), evaluations at
    one rate, BC and realism stages at assumed CPU costs; and the bytes storage will hold of
    the whole plan once every stage is done (`storage_estimate`)."""
    statuses = stage_statuses(plan, ledger)
    todo = [plan.stages[k] for k, s in statuses.items() if s != "done" or k in rerun]
    ppo = [n for n in todo if n.kind == "ppo"]
    eval_steps = sum(_eval_steps(n, facts_test, agents_per_scenario) for n in todo
                     if n.kind == "eval")
    rates = train_rates(plan, ledger)
    seconds = stage_seconds(plan, ledger, facts_test, agents_per_scenario,
                            {k: plan.stages[k] for k, s in statuses.items()
                             if s != "done" or k in rerun})
    by_kind = {kind: sum(s for k, s in seconds.items() if plan.stages[k].kind == kind)
               for kind in ("bc", "realism")}
    return {"stages": len(statuses), "to_run": len(todo),
            "train_agent_steps": sum(n.spec.ppo.total_steps for n in ppo),
            "eval_agent_steps": int(eval_steps), "bc_hours": round(by_kind["bc"] / 3600.0, 3),
            "realism_hours": round(by_kind["realism"] / 3600.0, 3),
            "train_steps_per_s": {kind: round(rate) for kind, (rate, _) in rates.items()},
            "rate_source": {kind: "measured in this sweep" if measured else "assumed"
                            for kind, (_, measured) in rates.items()},
            "hours_serial": round(sum(seconds.values()) / 3600.0, 3),
            "storage_estimate": storage_estimate(plan, facts_test, agents_per_scenario,
                                                 compact=ledger.remote)}


def stage_seconds(plan: Plan, ledger: Ledger, facts_test: int, agents_per_scenario: float,
                  nodes: Mapping[str, StageNode]) -> dict[str, float]:
    """Estimated seconds of each stage (by key) on one worker (the cost model of `plan_cost`);
    a PPO stage that published resumable state counts only the steps it has left."""
    rates = train_rates(plan, ledger)
    seconds = {}
    for key, node in nodes.items():
        if node.kind == "ppo":
            left = node.spec.ppo.total_steps - _steps_published(ledger, key)
            seconds[key] = max(0, left) / rates[ppo_kind(node)][0]
        elif node.kind == "bc":
            seconds[key] = _bc_seconds(plan, node)
        elif node.kind == "realism":
            seconds[key] = (_scenes(node.spec, facts_test) * node.spec.rollouts
                            * ASSUMED_REALISM_S_PER_ROLLOUT)
        elif node.kind == "eval":
            seconds[key] = _eval_steps(node, facts_test, agents_per_scenario) / ASSUMED_EVAL_RATE
        else:
            seconds[key] = ASSUMED_SMALL_STAGE_S
    return seconds


def _steps_published(ledger: Ledger, key: str) -> float:
    """Training steps a PPO stage that is not done has behind it (its last progress report,
    kept in storage when it stopped at a budget or was killed)."""
    if ledger.done_record(key) is not None:
        return 0.0
    row = ledger.progress(key) or {}
    return float(row.get("done", 0)) if row.get("unit") == "steps" else 0.0


def storage_estimate(plan: Plan, facts_test: int, agents_per_scenario: float,
                     compact: bool = True) -> dict:
    """Bytes storage holds of the plan once every stage is done, by kind and in all (the
    model: sweeps.driver's STORED_* constants, measured on smoke and small stages)."""
    by_kind: dict[str, float] = {}
    for node in plan.stages.values():
        by_kind[node.kind] = by_kind.get(node.kind, 0.0) + _stored_bytes(
            plan, node, facts_test, agents_per_scenario, compact)
    return {"bytes": int(sum(by_kind.values())),
            "mb": round(sum(by_kind.values()) / 1e6, 1),
            "mb_by_kind": {k: round(v / 1e6, 2) for k, v in sorted(by_kind.items())},
            "largest_ppo_stage_mb": round(max((_stored_bytes(plan, n, facts_test,
                                                             agents_per_scenario, compact)
                                               for n in plan.stages.values()
                                               if n.kind == "ppo"), default=0.0) / 1e6, 3)}


def _stored_bytes(plan: Plan, node: StageNode, test: int, agents_per_scenario: float,
                  compact: bool) -> float:
    spec = node.spec
    records = STORED_RECORD_BYTES
    if node.kind == "ppo":
        p = spec.ppo
        updates = p.total_steps / max(1, p.num_agents * p.horizon)
        weights = STORED_POLICY_BYTES.get(p.network, STORED_POLICY_BYTES["paper"])
        state = 1.0 if compact else STORED_RESUME_FACTOR
        return records + weights * state + updates * STORED_HISTORY_ROW_BYTES["ppo"]
    if node.kind == "bc":
        return records + STORED_ANCHOR_BYTES + spec.bc.max_epochs * STORED_HISTORY_ROW_BYTES["bc"]
    if node.kind == "eval":
        per_scene = agents_per_scenario if spec.mode == "self-play" else 1.0
        rows = _scenes(spec, test) * spec.rollouts * per_scene
        return records + STORED_EVAL_FIXED_BYTES + rows * STORED_EPISODE_ROW_BYTES
    if node.kind == "realism":
        return records + _scenes(spec, test) * STORED_REALISM_SCENE_BYTES
    if node.kind == "demos":
        minutes = spec.minutes or (spec.scenarios or 0) * SECONDS_PER_SCENARIO / 60.0
        return records + (0.0 if compact else minutes * STORED_DEMO_MINUTE_BYTES)
    return records


def _scenes(spec, test: int) -> int:
    """Test scenes an eval or realism stage rolls out: its limit, at most the split."""
    return min(spec.limit or test, test)


def _eval_steps(node: StageNode, test: int, agents_per_scenario: float) -> float:
    spec = node.spec
    return _scenes(spec, test) * spec.rollouts * (spec.episode_steps or 90) * agents_per_scenario


def _bc_seconds(plan: Plan, node: StageNode) -> float:
    """A BC stage at its epoch limit (early stopping only shortens it) on its demonstrations:
    the minutes budget at 10 Hz, or 90 rows per scenario of a scenario budget."""
    demos = plan.stages[node.inputs["demos"]].spec
    rows = (demos.minutes * ROWS_PER_DEMO_MINUTE if demos.minutes
            else (demos.scenarios or 0) * SECONDS_PER_SCENARIO * ROWS_PER_DEMO_MINUTE / 60.0)
    return ASSUMED_BC_FIXED_S + rows * node.spec.bc.max_epochs / ASSUMED_BC_RATE


def ppo_kind(node: StageNode) -> PpoKind:
    """"anchored" for a PPO stage that runs the anchor (a KL term, or anchor-driven
    co-players, whose forward passes and uncounted slot-steps slow its rate of trained
    steps), else "lambda 0" (the two run at very different rates on CPU)."""
    ppo = node.spec.ppo
    return "anchored" if ppo.kl_coef > 0 or ppo.anchor_co_player_share > 0 else "lambda 0"


def train_rates(plan: Plan, ledger: Ledger) -> dict[PpoKind, tuple[float, bool]]:
    """Per PPO kind: (steps/s, measured): the median of this sweep's finished PPO stages of
    that kind, else the preset's assumed rate."""
    measured: dict[PpoKind, list[float]] = {kind: [] for kind in PPO_KINDS}
    preset = "cpu"
    for key, node in plan.stages.items():
        if node.kind != "ppo":
            continue
        preset = node.spec.ppo.network
        record = ledger.done_record(key)
        steps = _steps_this_attempt(record["metrics"]) if record else 0.0
        if steps > 0 and record.get("duration_s"):
            measured[ppo_kind(node)].append(steps / record["duration_s"])
    assumed = ASSUMED_TRAIN_RATE.get(preset, ASSUMED_TRAIN_RATE["cpu"])
    return {kind: (statistics.median(rates), True) if rates else (assumed[kind], False)
            for kind, rates in measured.items()}


def _steps_this_attempt(summary: Mapping) -> float:
    """Steps a finished PPO stage trained in its last attempt, the one `duration_s` timed: a
    stage resumed at update u of U trained (U - u) / U of its steps then (updates hold the same
    number of agent slots)."""
    steps, updates = summary.get("global_step", 0), summary.get("updates") or 0
    resumed = summary.get("resumed_from_update") or 0
    return steps * (updates - resumed) / updates if updates > resumed else 0.0
