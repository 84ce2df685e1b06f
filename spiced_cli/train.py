"""`spiced train bc|rl`: fit the BC anchor; train self-play PPO with the KL anchor."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from experiments.pipeline import limits
from experiments.pipeline.directories import RUN_CHECKPOINT, RUN_TRACKING
from experiments.pipeline.tracking import resolve_tracking_uri
from experiments.pipeline.vocabulary import CoPlayers, EventBehaviour, SceneSampler
from sim.data.store_places import refuse_overlapping_output
from sim.errors import SpicedError
from spiced_cli.options import (
    DeviceName,
    JsonFlag,
    OutputError,
    Overwrite,
    PresetName,
    check_output,
    count_option,
    print_json,
    renamed_flag,
    require_exists,
    seed_option,
)
from spiced_cli.progress import epoch_printer, open_logger, stage, update_printer

train_app = typer.Typer(help="Training: the BC anchor and self-play PPO.", no_args_is_help=True)

TrackingUri = Annotated[str | None, typer.Option(
    "--tracking-uri", help="MLflow tracking URI (http://host:port) or SQLite file; default: no "
                           "tracking.")]

# Spec fields -> the flags that set them, so a rejected value is named by its flag.
BC_FLAGS = {"max_epochs": "--max-epochs", "patience": "--patience", "seed": "--seed",
            "batch_size": "--batch-size", "learning_rate": "--lr", "device": "--device"}
RL_FLAGS = {"kl_coef": "--kl-coef", "kl_sample_fraction": "--kl-sample", "seed": "--seed",
            "device": "--device", "co_players": "--co-players", "train_scenarios": "--limit",
            "total_steps": "--steps", "num_agents": "--agents", "torch_threads": "--threads",
            "episode_steps": "--episode-steps", "episode_phases": "--episode-phases",
            "world_restarts": "--world-restarts", "collision_behaviour": "--collision",
            "offroad_behaviour": "--offroad", "checkpoint_every": "--checkpoint-every",
            "scene_sampler": "--scene-sampler", "sampler_floor": "--sampler-floor",
            "sampler_smoothing": "--sampler-smoothing",
            "anchor_co_player_share": "--anchor-co-players"}


@train_app.command("bc")
def train_bc(
    demos: Annotated[Path, typer.Argument(help="Demonstration set (spiced demos extract).")],
    out: Annotated[Path, typer.Option("--out", help="Checkpoint file to write.")],
    max_epochs: Annotated[int, count_option(
        "--max-epochs", "Upper bound on passes over the training part.")] = 200,
    patience: Annotated[int, count_option(
        "--patience", "Stop after this many epochs without a better validation NLL (the best "
                      "epoch's weights are kept).")] = 10,
    batch_size: Annotated[int, count_option(
        "--batch-size", "Demonstration rows per gradient step.")] = 2048,
    learning_rate: Annotated[float, typer.Option(
        "--lr", min=0.0, max=1.0, help="Adam learning rate (> 0, at most 1).")] = 1e-4,
    seed: Annotated[int, seed_option(
        "Seed of initialisation, the validation split and batching.")] = 0,
    device: Annotated[DeviceName, typer.Option(
        "--device", help="auto: CUDA when present, else CPU.")] = "auto",
    tracking_uri: TrackingUri = None,
    overwrite: Overwrite = False,
    json_output: JsonFlag = False,
) -> None:
    """Fit the behavioural-cloning anchor to demonstrations (early stopping on validation)."""
    from experiments.pipeline.specs import BCSpec, build_spec

    spec = build_spec(BCSpec, {"max_epochs": max_epochs, "patience": patience, "seed": seed,
                               "batch_size": batch_size, "learning_rate": learning_rate,
                               "device": device}, BC_FLAGS)
    refuse_overlapping_output(out, [demos], "--out")
    check_output(out, overwrite=overwrite, flag="--out", inputs=[demos])
    summary = _fit_anchor(demos, out, spec, tracking_uri, json_output)
    if json_output:
        print_json(summary)
        return
    val = summary["val"]
    print(f"wrote {out}: best epoch {summary['best_epoch']} of {summary['epochs_run']}, "
          f"validation top-1 {val['top1']:.3f}, within-5-bins {val['within5']:.3f}, "
          f"NLL {val['nll']:.3f} ({summary['rows']} rows, {summary['scenarios']} scenarios)")


def _fit_anchor(demos: Path, out: Path, spec, tracking_uri: str | None, quiet: bool) -> dict:
    with open_logger(tracking_uri, "bc", run_name=out.stem) as logger, \
            stage("loading torch", quiet) as startup:
        from experiments.training.bc import fit_anchor

        printer = epoch_printer(spec.max_epochs, startup.started)

        def on_epoch(row: dict) -> None:
            startup.done()
            printer(row)

        return fit_anchor(demos, out, spec, logger=logger, on_epoch=None if quiet else on_epoch,
                          on_phase=startup.set)


@train_app.command("rl")
def train_rl(
    store: Annotated[Path, typer.Argument(help="Scenario store (its training split is used).")],
    out: Annotated[Path, typer.Option("--out", help="Run directory (checkpoints, history, "
                                                    "summary).")],
    anchor: Annotated[Path | None, typer.Option(
        "--anchor", help="BC anchor checkpoint for the KL penalty.")] = None,
    kl_coef: Annotated[float | None, typer.Option(
        "--kl-coef", min=0.0, max=limits.LOSS_WEIGHT_MAX,
        help="lambda; 0.075 in the paper, 0 = plain self-play (default 0).")] = None,
    kl_sample: Annotated[float | None, typer.Option(
        "--kl-sample", min=0.0, max=1.0,
        help="Share (> 0) of each minibatch's transitions the anchor is run on for the KL "
             "(uniform draw; default 1 = all).")] = None,
    preset: Annotated[PresetName | None, typer.Option(
        "--preset", help="Hyperparameter preset (default cpu: batch 16,384; paper: the "
                         "paper's GPU settings).")] = None,
    steps: Annotated[int | None, count_option(
        "--steps", "Agent transitions to train on (default: the preset's); training stops at "
                   "the env step that reaches it.", high=limits.TOTAL_STEPS_MAX)] = None,
    agents: Annotated[int | None, count_option(
        "--agents", "Controlled agents per step (default: the preset's).",
        high=limits.AGENTS_MAX)] = None,
    anchor_co_players: Annotated[float | None, typer.Option(
        "--anchor-co-players", min=0.0, max=1.0,
        help="Share (below 1) of each world's other agents driven by the --anchor, sampling "
             "its actions, instead of the learner (default 0; needs --anchor at any "
             "--kl-coef).")] = None,
    co_players: Annotated[CoPlayers | None, typer.Option(
        "--co-players", help="self-play: the policy drives all agents (default); "
                             "human-replay: the SDC only, others follow their logs.")] = None,
    limit: Annotated[int | None, count_option(
        "--limit", "Use only the first N training scenarios (in store order).")] = None,
    train_scenarios: Annotated[int | None, count_option(
        "--train-scenarios", None, hidden=True)] = None,
    episode_steps: Annotated[int | None, count_option(
        "--episode-steps", "Episode length in transitions (default 90, the whole log; "
                           "self-play may run longer, e.g. 150, after which logged co-players "
                           "are gone).", high=limits.EPISODE_STEPS_MAX)] = None,
    episode_phases: Annotated[int | None, count_option(
        "--episode-phases", "Groups of worlds whose episodes run at spread phases (default "
                            "4); 1 = lock-step resets (every world at once).",
        high=limits.AGENTS_MAX)] = None,
    world_restarts: Annotated[bool | None, typer.Option(
        "--world-restarts/--no-world-restarts", metavar="",
        help="Stream worlds through the slots: a finished agent's slot goes at once to the "
             "next waiting world (default on); --no-world-restarts idles it to the group's "
             "next episode (lock-step worlds).")] = None,
    collision: Annotated[EventBehaviour | None, typer.Option(
        "--collision", help="After a collision: drive on, stop in place, or leave the scene "
                            "(default remove); the penalty is paid once per event.")] = None,
    offroad: Annotated[EventBehaviour | None, typer.Option(
        "--offroad", help="After going off-road, as for --collision (default remove).")]
    = None,
    scene_sampler: Annotated[SceneSampler | None, typer.Option(
        "--scene-sampler", help="How worlds draw training scenes: uniform (default) or failure "
                                "(a curriculum toward the scenes the policy fails on).")] = None,
    sampler_floor: Annotated[float | None, typer.Option(
        "--sampler-floor", min=0.0, max=1.0,
        help="failure sampler: share of the draw kept uniform (default 0.3).")] = None,
    sampler_smoothing: Annotated[float | None, typer.Option(
        "--sampler-smoothing", min=0.0, max=1.0,
        help="failure sampler: weight (> 0) of each rollout in a scene's moving failure "
             "rate (default 0.25).")] = None,
    checkpoint_every: Annotated[int | None, count_option(
        "--checkpoint-every", "Updates between checkpoints (default 50); one is also written "
                              "at the end and on Ctrl-C.")] = None,
    threads: Annotated[int | None, count_option(
        "--threads", "Torch CPU threads (default: one per core; 1 per run when several runs "
                     "share the CPU; at most 4 per core).", high=limits.THREADS_MAX)] = None,
    seed: Annotated[int | None, seed_option("Random seed (default 0).")] = None,
    resume: Annotated[bool, typer.Option(
        "--resume", metavar="", help="Continue from the latest checkpoint in --out; options "
                                     "not given keep the run's stored values.")] = False,
    overwrite: Annotated[bool, typer.Option(
        "--overwrite", metavar="", help="Replace a run already in --out by a fresh one.")]
    = False,
    device: Annotated[DeviceName | None, typer.Option(
        "--device", help="auto (default): CUDA when present, else CPU.")] = None,
    tracking_uri: TrackingUri = None,
    json_output: JsonFlag = False,
) -> None:
    """Self-play PPO, optionally regularised toward a frozen BC anchor."""
    limit = renamed_flag(limit, train_scenarios, "--limit", "--train-scenarios")
    given = {"kl_coef": kl_coef, "kl_sample_fraction": kl_sample, "seed": seed,
             "device": device, "co_players": co_players, "train_scenarios": limit,
             "total_steps": steps, "num_agents": agents, "torch_threads": threads,
             "episode_steps": episode_steps, "episode_phases": episode_phases,
             "world_restarts": world_restarts, "collision_behaviour": collision,
             "offroad_behaviour": offroad, "checkpoint_every": checkpoint_every,
             "scene_sampler": scene_sampler, "sampler_floor": sampler_floor,
             "sampler_smoothing": sampler_smoothing,
             "anchor_co_player_share": anchor_co_players}
    given = {k: v for k, v in given.items() if v is not None}
    # The spinner covers the start-up from the first import on (torch, MLflow, the store,
    # the environments, the first update's kernel compilation: 15-30 s on a small CPU).
    with stage("checking the inputs", json_output) as startup:
        from experiments.pipeline.specs import ppo_preset

        _check_run_dir(out, store, anchor, resume, overwrite)
        run_id = None
        if resume and (out / RUN_CHECKPOINT).exists():
            from experiments.training.rl_run import resumed_spec

            spec, stored = resumed_spec(out, given, preset, RL_FLAGS)
            anchor = anchor if anchor is not None else stored.get("anchor")
            run_id = _stored_run_id(out, tracking_uri)
        else:
            if resume:
                startup.note(f"no checkpoint in {out}: starting a fresh run")
            spec = ppo_preset(preset or "cpu", RL_FLAGS, **given)
        summary = _train(store, out, spec, anchor, (resume, overwrite), (tracking_uri, run_id),
                         startup)
    _report(out, summary, json_output)


def _check_run_dir(out: Path, store: Path, anchor: Path | None, resume: bool,
                   overwrite: bool) -> None:
    """The output rule for a run directory, before anything is read: not an input, a folder
    that can be written, and an existing run only with --resume or --overwrite."""
    if resume and overwrite:
        raise SpicedError("give --resume (continue the run in --out) or --overwrite (replace "
                          "it), not both")
    require_exists(store, "store")
    if anchor is not None:
        require_exists(anchor, "--anchor")
    inputs = [store] if anchor is None else [store, anchor]
    refuse_overlapping_output(out, inputs, "--out")
    check_output(out, overwrite=True, flag="--out", inputs=inputs)
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out} exists and is not a directory")
    if (out / RUN_CHECKPOINT).exists() and not (resume or overwrite):
        raise OutputError(f"--out {out} already holds a run (pass --resume to continue it or "
                          f"--overwrite to start afresh)")


def _stored_run_id(out: Path, tracking_uri: str | None) -> str | None:
    """The MLflow run a resumed training continues: the one in tracking.json, when it was
    tracked at the same URI."""
    path = out / RUN_TRACKING
    if tracking_uri is None or not path.exists():
        return None
    stored = json.loads(path.read_text())
    same = stored.get("tracking_uri") == resolve_tracking_uri(tracking_uri)
    return stored.get("run_id") if same else None


def _train(store, out, spec, anchor, modes, tracking, startup) -> dict:
    (resume, overwrite), (tracking_uri, run_id) = modes, tracking
    if tracking_uri is not None:
        startup.set("opening MLflow tracking")
    with open_logger(tracking_uri, "ppo", run_name=out.name, run_id=run_id) as logger:
        startup.set("loading torch and the simulator")
        from experiments.training.rl_run import run_rl

        printer = None if startup.quiet else update_printer(spec.total_steps, startup.done,
                                                               startup.started)
        summary = run_rl(store, out, spec, anchor_path=anchor, resume=resume, logger=logger,
                         on_update=printer, overwrite=overwrite, on_phase=startup.set)
        if summary["interrupted"]:
            logger.close("KILLED")
    return summary


def _report(out: Path, summary: dict, json_output: bool) -> None:
    if json_output:
        print_json(summary)
    else:
        final = summary["final"]
        print(f"wrote {out}: {summary['global_step']} steps (requested "
              f"{summary['requested_steps']}) in {summary['updates']} updates; recent "
              f"updates' score {final.get('score_recent', float('nan')):.3f}, "
              f"goal {final.get('goal_rate_recent', float('nan')):.3f}, "
              f"collision {final.get('collision_rate_recent', float('nan')):.3f}")
    if summary["interrupted"]:
        print(f"interrupted at step {summary['global_step']}: checkpoint written; continue "
              f"with --resume", file=sys.stderr)
        raise typer.Exit(130)
