"""`spiced eval ...`: closed-loop policy evaluation and WOSAC realism of submissions.

`spiced eval CKPT STORE ...` is short for `spiced eval policy CKPT STORE ...`.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from experiments.pipeline import limits
from experiments.pipeline.directories import EPISODES, REALISM_RESULTS, SUBMISSION, SUMMARY
from experiments.pipeline.vocabulary import (
    RANDOM_POLICY,
    REALISM_BASELINES,
    EvalMode,
    EventBehaviour,
    PedestrianCyclistDriver,
    RealismConfig,
    RealismProtocol,
    SceneSource,
    Split,
    Weighting,
)
from sim.data.store_places import refuse_overlapping_output
from sim.errors import SpicedError
from spiced_cli.options import (
    EVENT_HELP,
    WEIGHTING_HELP,
    InferenceThreads,
    JsonFlag,
    LimitOpt,
    Overwrite,
    check_output,
    count_option,
    group_with_default,
    plural,
    print_json,
    require_exists,
    seed_option,
)
from spiced_cli.progress import open_logger, progress_bar

eval_app = typer.Typer(cls=group_with_default("policy"), no_args_is_help=True,
                       help="Evaluation: closed-loop policy metrics (`spiced eval CKPT STORE`) "
                            "and WOSAC realism of submissions.")
POLICY_WORDS = (*REALISM_BASELINES, RANDOM_POLICY)  # policies named by a word, not a path


MODE_HELP = ("Who drives. self-play: the policy drives every controllable agent. human-replay: "
             "the policy drives the SDC, every other agent replays its log. idm: the policy "
             "drives the SDC, every other agent follows its own logged path with IDM speed "
             "control (desired speed: its fastest logged speed; it brakes for the nearest "
             "agent ahead on its path, the SDC included).")
TrackingUri = Annotated[str | None, typer.Option(
    "--tracking-uri", help="MLflow tracking URI (http://host:port) or SQLite file: log the "
                           "evaluation as a run; default: no tracking.")]


@eval_app.command("policy")
def eval_policy(
    checkpoint: Annotated[str, typer.Argument(
        help="BC or PPO checkpoint, or 'random' for the uniform-random baseline.")],
    store: Annotated[Path, typer.Argument(help="Scenario store.")],
    mode: Annotated[EvalMode, typer.Option("--mode", help=MODE_HELP)] = "human-replay",
    split: Annotated[Split, typer.Option("--split", help="Split of the store to use.")]
    = "test",
    rollouts: Annotated[int, count_option("--rollouts", "Rollouts per scenario.",
                                          high=limits.ROLLOUTS_MAX)] = 1,
    limit: LimitOpt = None,
    deterministic: Annotated[bool, typer.Option(
        "--deterministic", metavar="", help="Take the most likely bins instead of sampling.")]
    = False,
    seed: Annotated[int, seed_option(
        "Seed of the rollouts (rollout k of a batch starting at scenario i uses seed + 1000 k "
        "+ i).")] = 0,
    episode_steps: Annotated[int | None, count_option(
        "--episode-steps", "Steps per episode (default: to the end of the logs, 90 for WOMD); "
                           "e.g. the length a self-play policy was trained with (`train rl "
                           "--episode-steps`).", high=limits.EPISODE_STEPS_MAX)] = None,
    anchor: Annotated[Path | None, typer.Option(
        "--anchor", help="BC anchor checkpoint: also report the mean KL(anchor || policy) "
                         "over the PPO policy's visited states.")] = None,
    out: Annotated[Path | None, typer.Option(
        "--out", help="Directory to write episodes.parquet (one row per scenario, rollout "
                      "and policy agent) and summary.json into.")] = None,
    weighting: Annotated[Weighting, typer.Option("--weighting", help=WEIGHTING_HELP)]
    = "agents",
    collision: Annotated[EventBehaviour, typer.Option(
        "--collision", help=EVENT_HELP.format(event="collision"))] = "remove",
    offroad: Annotated[EventBehaviour, typer.Option(
        "--offroad", help=EVENT_HELP.format(event="off-road event"))] = "remove",
    scenes: Annotated[SceneSource, typer.Option(
        "--scenes", help="store: the store's split; either-way: --limit scenes of the "
                         "generator's either-way family made from the split's seed, adding "
                         "the driving-side measure.")] = "store",
    threads: InferenceThreads = 1,
    tracking_uri: TrackingUri = None,
    overwrite: Overwrite = False,
    json_output: JsonFlag = False,
) -> None:
    """Roll a policy out closed-loop and report score, completion, safe task completion,
    collisions, off-road, progress, ADE, collision severity (and the KL to an anchor), pooled
    over agent episodes (or scene-weighted) with s.e. clustered by scenario."""
    inputs = [store] + ([anchor] if anchor is not None else [])
    if checkpoint != RANDOM_POLICY:
        inputs.append(require_exists(Path(checkpoint), "checkpoint"))
    require_exists(store, "store")
    if anchor is not None:
        require_exists(anchor, "anchor")
    if out is not None:
        refuse_overlapping_output(out, inputs, "--out")
        check_output(out, overwrite=overwrite, flag="--out", inputs=inputs)
    from experiments.pipeline.specs import EvalSpec, build_spec  # pydantic: not for `spiced --help`

    spec = build_spec(EvalSpec, {
        "mode": mode, "split": split, "rollouts": rollouts, "limit": limit, "seed": seed,
        "deterministic": deterministic, "episode_steps": episode_steps, "weighting": weighting,
        "collision": collision, "offroad": offroad, "scenes": scenes})
    params = {"checkpoint": _absolute(checkpoint), "store": _absolute(store),
              "anchor": _absolute(anchor), "out": _absolute(out), **spec.model_dump(),
              "threads": threads, "device": "cpu"}
    run_name = f"{Path(checkpoint).stem}-{mode}"
    with open_logger(tracking_uri, "eval", run_name=run_name) as logger, \
            progress_bar("rolling out scenarios", json_output) as update:
        from experiments.evaluation.evaluate import evaluate_checkpoint, set_torch_threads

        logger.log_params(params)
        set_torch_threads(threads)
        result = evaluate_checkpoint(checkpoint, store, spec, out_dir=out, anchor=anchor,
                                     on_progress=update)
        _log_result(logger, result, out)
    if json_output:
        print_json(result)
        return
    _print_metrics(result)


def _absolute(path) -> str:
    """A path as tracking logs it (absolute); 'none' / 'random' kept as words."""
    if path is None:
        return "none"
    return str(path) if str(path) == RANDOM_POLICY else str(Path(path).resolve())


def _log_result(logger, result: dict, out: Path | None) -> None:
    """An evaluation's metrics (mean and s.e. of each), severity, and its records and summary
    as artifacts (the summary alone without --out)."""
    metrics = {}
    for name, m in result["metrics"].items():
        metrics[name] = m["mean"]
        metrics[f"{name}_se"] = m["se"]
    for name, value in result["severity"].items():
        if isinstance(value, int | float):
            metrics[f"severity_{name}"] = value
    logger.log_metrics(metrics, step=0)
    if out is None:
        logger.log_json(SUMMARY, result)
        return
    for name in (EPISODES, SUMMARY):
        logger.log_artifact(out / name)


def _weighting_words(weighting: str) -> str:
    return ("pooled over agent episodes" if weighting == "agents" else "mean of scene means")


def _fmt(v: float | None, digits: int = 4) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def _print_metrics(result: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    table = Table(title=f"{result['checkpoint']} on {result['split']} of {result['store']}, "
                        f"{result['mode']}: {result['scenarios']} scenarios x "
                        f"{result['rollouts']} rollouts, {result['agents']} agent episodes; "
                        f"{_weighting_words(result['weighting'])}, s.e. clustered by scenario, "
                        "stratified bootstrap 95 % CI; at collision "
                        f"{result['collision_behaviour']}, at off-road "
                        f"{result['offroad_behaviour']}")
    for column in ("metric", "mean", "s.e.", "95 % CI", "n"):
        table.add_column(column)
    for name, m in result["metrics"].items():
        ci = "-" if m["ci95"] is None else f"[{m['ci95'][0]:.4f}, {m['ci95'][1]:.4f}]"
        if m.get("ci95_degenerate"):
            ci = f"n/a ({m['ci95_degenerate']})"
        table.add_row(name, _fmt(m["mean"]), _fmt(m["se"]), ci, str(m["n"]))
    console.print(table)
    s = result["severity"]
    console.print(f"at-fault collision severity: {s['events']} events, mean delta-v "
                  f"{_fmt(s['mean_mps'], 2)} m/s, max {_fmt(s['max_mps'], 2)} m/s; share above "
                  f"1 mph {_fmt(s['share_above_1mph'], 3)}, 5 mph {_fmt(s['share_above_5mph'], 3)}"
                  f", 15 mph {_fmt(s['share_above_15mph'], 3)}"
                  + (" (one per at-fault collision episode: agents are removed at a collision)"
                     if result["collision_behaviour"] == "remove" else ""))
    if result.get("stand_in_sdc_scenes"):
        console.print(f"{result['stand_in_sdc_scenes']} of {result['scenarios']} scenes drive a "
                      "stand-in ego (no SDC flagged by the source; sim.data.stand_in)")
    if result.get("driving_side"):
        d = result["driving_side"]
        console.print(f"right-side share while passing oncoming traffic: {_fmt(d['share_mean'])}"
                      f" [{_fmt(d['share_lo'])}, {_fmt(d['share_hi'])}] over {d['episodes']} "
                      f"episodes ({d['undefined_episodes']} without a pass off the centre "
                      f"line); pooled {_fmt(d['pooled_share'])}")
    if result.get("out_dir"):
        console.print(f"wrote {result['out_dir']}/{EPISODES} and {SUMMARY}")



@eval_app.command("realism")
def eval_realism(
    scenarios: Annotated[Path, typer.Option(
        "--scenarios", help="WOMD TFRecord file (exact official inputs) or scenario store.")],
    submission: Annotated[Path | None, typer.Option(
        "--submission", help="Score this SimAgentsChallengeSubmission binproto.")] = None,
    policy: Annotated[str | None, typer.Option(
        "--policy", help="Roll out and score a BC or PPO checkpoint ('random': uniform "
                         "bins), or the 'log' or 'constant-velocity' baseline (WOSAC "
                         "protocol).")] = None,
    rollouts: Annotated[int, count_option(
        "--rollouts", "Rollouts per scene (the challenge: 32; with --submission, the number it "
                      "must hold).", high=limits.ROLLOUTS_MAX)] = 32,
    config: Annotated[RealismConfig, typer.Option("--config", help="Challenge config.")] = "2025",
    out: Annotated[Path | None, typer.Option(
        "--out", help="With --policy: directory for submission.binproto and realism.json.")]
    = None,
    limit: Annotated[int | None, count_option(
        "--limit", "With --policy: only the first N scenes.")] = None,
    seed: Annotated[int, seed_option(
        "With --policy: seed of the rollouts (scene k uses seed + k).")] = 0,
    deterministic: Annotated[bool, typer.Option(
        "--deterministic", metavar="",
        help="Most likely bins instead of sampling (all rollouts equal).")] = False,
    protocol: Annotated[RealismProtocol, typer.Option(
        "--protocol", help="With --policy: stop-at-goal (an agent within 2 m of its goal holds "
                           "its position from then on; one that starts there is parked at its "
                           "step-10 state) or drive-on (agents drive on past their goals).")]
    = "stop-at-goal",
    pedestrians_cyclists: Annotated[PedestrianCyclistDriver, typer.Option(
        "--pedestrians-cyclists", help="With a policy checkpoint: who moves pedestrians and "
                                       "cyclists, the policy or constant velocity from step 10.")]
    = "policy",
    threads: InferenceThreads = 1,
    allow_missing: Annotated[bool, typer.Option(
        "--allow-missing", metavar="",
        help="With --submission: score it even when it lacks scenes of --scenarios that have "
             "agents to score (else refused; the challenge scores every scene).")] = False,
    tracking_uri: TrackingUri = None,
    overwrite: Overwrite = False,
    json_output: JsonFlag = False,
) -> None:
    """WOSAC sim-agents realism of a submission, or of a policy's own rollouts (written as a
    submission with --out): per-scene metrics and their mean."""
    require_exists(scenarios, "scenarios")
    if (submission is None) == (policy is None):
        raise SpicedError("give exactly one of --submission FILE and --policy CKPT|log|"
                          "constant-velocity")
    if out is not None and policy is None:
        raise SpicedError("--out is for --policy (a --submission is scored, not written)")
    from experiments.pipeline.specs import (  # pydantic: not for `spiced --help`
        RealismSpec,
        build_spec,
    )

    spec = build_spec(RealismSpec, {
        "limit": limit, "rollouts": rollouts, "config": config, "seed": seed,
        "deterministic": deterministic, "protocol": protocol,
        "pedestrians_cyclists": pedestrians_cyclists})
    params = {"scenarios": _absolute(scenarios), "submission": _absolute(submission),
              "policy": _policy_text(policy), "out": _absolute(out), **spec.model_dump(),
              "threads": threads, "device": "cpu"}
    if submission is not None:
        with open_logger(tracking_uri, "realism", run_name=submission.stem) as logger:
            logger.log_params(params)
            payload = _score_submission(scenarios, submission, (config, rollouts),
                                        allow_missing)
            _log_realism(logger, payload, None)
    else:
        inputs = [scenarios]
        if policy not in POLICY_WORDS:
            inputs.append(require_exists(Path(policy), "checkpoint"))
        if out is not None:
            refuse_overlapping_output(out, inputs, "--out")
            check_output(out, overwrite=overwrite, flag="--out", inputs=inputs)
        with open_logger(tracking_uri, "realism", run_name=Path(policy).stem) as logger, \
                progress_bar("scoring scenes", json_output) as update:
            from experiments.evaluation.evaluate import set_torch_threads
            from experiments.evaluation.realism_rollouts import realism_of_policy

            logger.log_params(params)
            set_torch_threads(threads)
            payload = realism_of_policy(policy, scenarios, spec, out_dir=out,
                                        on_progress=update)
            _log_realism(logger, payload, out)
    if json_output:
        print_json(payload)
        return
    _print_realism(payload)


def _policy_text(policy: str | None) -> str:
    """A --policy as tracking logs it: a baseline's name, or the checkpoint's absolute path."""
    if policy is None or policy in POLICY_WORDS:
        return str(policy).lower()
    return _absolute(policy)


def _log_realism(logger, payload: dict, out: Path | None) -> None:
    """The mean realism metrics, and the submission and results (or the results alone)."""
    logger.log_metrics(payload["mean"], step=0)
    if out is None:
        logger.log_json(REALISM_RESULTS, payload)
        return
    for name in (SUBMISSION, REALISM_RESULTS):
        logger.log_artifact(out / name)


def _score_submission(scenarios: Path, submission: Path, settings: tuple[str, int],
                      allow_missing: bool) -> dict:
    """Score a submission file; one that lacks scorable scenes of `scenarios` is refused unless
    `allow_missing` (then a note on stderr says how many)."""
    from sim.realism import aggregate_results, get_config
    from sim.realism.submission import (
        load_scenarios,
        read_submission,
        score_submission,
        unsubmitted_scenarios,
    )

    config, rollouts = settings
    parsed = read_submission(require_exists(submission, "submission"))
    submitted = [r.scenario_id for r in parsed.scenario_rollouts]
    missing = unsubmitted_scenarios(scenarios, submitted)
    if missing and not allow_missing:
        raise SpicedError(f"submission {submission} lacks {plural(len(missing), 'scene')} of "
                          f"{scenarios} (first: {missing[0]}); pass --allow-missing to score "
                          f"the scenes it holds")
    if missing:
        print(f"note: scoring {submission} without {plural(len(missing), 'scene')} of "
              f"{scenarios} that it lacks", file=sys.stderr)
    scenes = load_scenarios(scenarios, submitted)
    results = score_submission(parsed, scenes, get_config(config), expected_rollouts=rollouts)
    return {"config": config, "scenes": [r.to_dict() for r in results],
            "mean": aggregate_results(results), "scenes_missing": len(missing)}


def _print_realism(payload: dict) -> None:
    for r in payload["scenes"]:
        print(f"{r['scenario_id']}: metametric {r['metametric']:.4f}  "
              f"(kinematic {r['kinematic_metrics']:.4f}, interactive "
              f"{r['interactive_metrics']:.4f}, map {r['map_based_metrics']:.4f}, "
              f"minADE {r['min_average_displacement_error']:.3f} m)")
    protocol = f", protocol {payload['protocol']}" if "protocol" in payload else ""
    print(f"mean over {len(payload['scenes'])} scene(s), config {payload['config']}{protocol}:")
    for name, value in payload["mean"].items():
        print(f"  {name:40s} {value:.6f}")
    if "seconds" in payload:
        s = payload["seconds"]
        print(f"rollouts {s['rollouts']:.2f} s, metric {s['metric']:.2f} s")
