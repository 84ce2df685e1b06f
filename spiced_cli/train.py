"""`spiced train bc|rl`: fit the BC anchor; train self-play PPO with the KL anchor."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from spiced_cli.options import JsonFlag, Seed, print_json

train_app = typer.Typer(help="Training: the BC anchor and self-play PPO.", no_args_is_help=True)

DeviceOption = Annotated[str, typer.Option("--device", help="auto, cpu or cuda.")]
TrackingUri = Annotated[str | None, typer.Option(
    "--tracking-uri", help="MLflow tracking URI or SQLite file; default: no tracking.")]


@train_app.command("bc")
def train_bc(
    demos: Annotated[Path, typer.Argument(help="Demonstration set (spiced demos extract).")],
    out: Annotated[Path, typer.Option("--out", help="Checkpoint file to write.")],
    max_epochs: Annotated[int, typer.Option("--max-epochs", min=1)] = 200,
    patience: Annotated[int, typer.Option("--patience", min=1)] = 10,
    batch_size: Annotated[int, typer.Option("--batch-size", min=1)] = 2048,
    learning_rate: Annotated[float, typer.Option("--lr", min=0.0)] = 1e-4,
    seed: Seed = 0,
    device: DeviceOption = "auto",
    tracking_uri: TrackingUri = None,
    json_output: JsonFlag = False,
) -> None:
    """Fit the behavioural-cloning anchor to demonstrations (early stopping on validation)."""
    from experiments.bc import fit_anchor
    from experiments.specs import BCSpec, build_spec
    from spiced_cli.progress import epoch_printer, open_logger

    spec = build_spec(BCSpec, {"max_epochs": max_epochs, "patience": patience, "seed": seed,
                               "batch_size": batch_size, "learning_rate": learning_rate,
                               "device": device})
    with open_logger(tracking_uri, "bc", run_name=out.stem) as logger:
        summary = fit_anchor(demos, out, spec, logger=logger,
                             on_epoch=None if json_output else epoch_printer())
    if json_output:
        print_json(summary)
        return
    val = summary["val"]
    print(f"wrote {out}: best epoch {summary['best_epoch']} of {summary['epochs_run']}, "
          f"validation top-1 {val['top1']:.3f}, within-5-bins {val['within5']:.3f}, "
          f"NLL {val['nll']:.3f} ({summary['rows']} rows, {summary['scenarios']} scenarios)")


@train_app.command("rl")
def train_rl(
    store: Annotated[Path, typer.Argument(help="Scenario store (its training split is used).")],
    out: Annotated[Path, typer.Option("--out", help="Run directory (checkpoints, history, "
                                                    "summary).")],
    anchor: Annotated[Path | None, typer.Option(
        "--anchor", help="BC anchor checkpoint for the KL penalty.")] = None,
    kl_coef: Annotated[float | None, typer.Option(
        "--kl-coef", min=0.0, help="lambda; 0.075 in the paper, 0 = plain self-play "
                                   "(default 0).")] = None,
    kl_sample: Annotated[float | None, typer.Option(
        "--kl-sample", max=1.0,
        help="Share of each minibatch's transitions the anchor is run on for the KL "
             "(uniform draw; default 1 = all).")] = None,
    preset: Annotated[str | None, typer.Option("--preset", help="cpu (default) or paper.")]
    = None,
    steps: Annotated[int | None, typer.Option(
        "--steps", min=1, help="Agent transitions to train on (default: the preset's); "
                               "training stops at the env step that reaches it.")] = None,
    agents: Annotated[int | None, typer.Option(
        "--agents", min=1, help="Controlled agents per step (default: the preset's).")] = None,
    co_players: Annotated[str | None, typer.Option(
        "--co-players", help="self-play (all agents; default) or human-replay (SDC vs "
                             "logs).")] = None,
    train_scenarios: Annotated[int | None, typer.Option(
        "--train-scenarios", min=1, help="Use only the first N training scenarios.")] = None,
    episode_steps: Annotated[int | None, typer.Option(
        "--episode-steps", min=1,
        help="Episode length in transitions (default 90, the whole log; self-play may run "
             "longer, e.g. 150, after which logged co-players are gone).")] = None,
    episode_phases: Annotated[int | None, typer.Option(
        "--episode-phases", min=1,
        help="Groups of worlds whose episodes run at spread phases (default 4); 1 = "
             "lock-step resets, as older runs.")] = None,
    collision: Annotated[str | None, typer.Option(
        "--collision", help="After a collision: continue, stop or remove (default remove); "
                            "the penalty is paid once per event.")] = None,
    offroad: Annotated[str | None, typer.Option(
        "--offroad", help="After going off-road: continue, stop or remove (default "
                          "remove).")] = None,
    checkpoint_every: Annotated[int | None, typer.Option(
        "--checkpoint-every", min=1, help="Updates between checkpoints (default 50); one is "
                                          "also written at the end and on Ctrl-C.")] = None,
    threads: Annotated[int | None, typer.Option(
        "--threads", min=1, help="Torch CPU threads (default: the preset's; 1 per run when "
                                 "several runs share the CPU).")] = None,
    seed: Annotated[int | None, typer.Option("--seed", help="Random seed (default 0).")] = None,
    resume: Annotated[bool, typer.Option(
        "--resume", help="Continue from the latest checkpoint in --out; options not given "
                         "keep the run's stored values.")] = False,
    device: Annotated[str | None, typer.Option("--device", help="auto (default), cpu or "
                                                                "cuda.")] = None,
    tracking_uri: TrackingUri = None,
    json_output: JsonFlag = False,
) -> None:
    """Self-play PPO, optionally regularised toward a frozen BC anchor."""
    import sys

    from experiments.ppo import LATEST
    from experiments.rl_run import resumed_spec
    from experiments.specs import ppo_preset

    given = {"kl_coef": kl_coef, "kl_sample_fraction": kl_sample, "seed": seed,
             "device": device, "co_players": co_players, "train_scenarios": train_scenarios,
             "total_steps": steps, "num_agents": agents, "torch_threads": threads,
             "episode_steps": episode_steps, "episode_phases": episode_phases,
             "collision_behaviour": collision, "offroad_behaviour": offroad,
             "checkpoint_every": checkpoint_every}
    given = {k: v for k, v in given.items() if v is not None}
    run_id = None
    if resume and (out / LATEST).exists():
        spec, stored = resumed_spec(out, given, preset)
        anchor = anchor if anchor is not None else stored.get("anchor")
        run_id = _stored_run_id(out, tracking_uri)
    else:
        if resume:
            print(f"no checkpoint in {out}: starting a fresh run", file=sys.stderr)
        spec = ppo_preset(preset or "cpu", **given)
    _train_and_report(store, out, spec, anchor, resume, tracking_uri, run_id, json_output)


def _stored_run_id(out: Path, tracking_uri: str | None) -> str | None:
    """The MLflow run a resumed training continues: the one in tracking.json, when it was
    tracked at the same URI."""
    import json

    from experiments.rl_run import TRACKING
    from experiments.tracking import resolve_tracking_uri

    path = out / TRACKING
    if tracking_uri is None or not path.exists():
        return None
    stored = json.loads(path.read_text())
    same = stored.get("tracking_uri") == resolve_tracking_uri(tracking_uri)
    return stored.get("run_id") if same else None


def _train_and_report(store, out, spec, anchor, resume, tracking_uri, run_id,
                      json_output) -> None:
    import sys

    from experiments.rl_run import run_rl
    from spiced_cli.progress import open_logger, update_printer

    with open_logger(tracking_uri, "ppo", run_name=out.name, run_id=run_id) as logger:
        summary = run_rl(store, out, spec, anchor_path=anchor, resume=resume, logger=logger,
                         on_update=None if json_output else update_printer(spec.total_steps))
        if summary["interrupted"]:
            logger.close("KILLED")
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
