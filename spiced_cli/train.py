"""`spiced train bc|rl`: fit the BC anchor; train self-play PPO with the KL anchor."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from spiced_cli.app import train_app
from spiced_cli.options import JsonFlag, Seed, print_json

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
    out: Annotated[Path, typer.Option("--out", help="Run directory (checkpoints, summary).")],
    anchor: Annotated[Path | None, typer.Option(
        "--anchor", help="BC anchor checkpoint for the KL penalty.")] = None,
    kl_coef: Annotated[float, typer.Option(
        "--kl-coef", min=0.0, help="lambda; 0.075 in the paper, 0 = plain self-play.")] = 0.0,
    kl_sample: Annotated[float, typer.Option(
        "--kl-sample", max=1.0,
        help="Share of each minibatch's transitions the anchor is run on for the KL "
             "(uniform draw; 1 = all).")] = 1.0,
    preset: Annotated[str, typer.Option("--preset", help="cpu or paper.")] = "cpu",
    steps: Annotated[int | None, typer.Option(
        "--steps", min=1, help="Agent transitions to train on (default: the preset's).")] = None,
    agents: Annotated[int | None, typer.Option(
        "--agents", min=1, help="Controlled agents per step (default: the preset's).")] = None,
    co_players: Annotated[str, typer.Option(
        "--co-players", help="self-play (all agents) or human-replay (SDC vs logs).")]
    = "self-play",
    train_scenarios: Annotated[int | None, typer.Option(
        "--train-scenarios", min=1, help="Use only the first N training scenarios.")] = None,
    episode_steps: Annotated[int | None, typer.Option(
        "--episode-steps", min=1,
        help="Episode length in transitions (default 90, the whole log; self-play may run "
             "longer, e.g. 150, after which logged co-players are gone).")] = None,
    threads: Annotated[int | None, typer.Option(
        "--threads", min=1, help="Torch CPU threads (default: the preset's; 1 per run when "
                                 "several runs share the CPU).")] = None,
    seed: Seed = 0,
    resume: Annotated[bool, typer.Option("--resume", help="Continue from the latest "
                                         "checkpoint in --out.")] = False,
    device: DeviceOption = "auto",
    tracking_uri: TrackingUri = None,
    json_output: JsonFlag = False,
) -> None:
    """Self-play PPO, optionally regularised toward a frozen BC anchor."""
    from experiments.rl_run import run_rl
    from experiments.specs import ppo_preset
    from spiced_cli.progress import open_logger, update_printer

    overrides = {"kl_coef": kl_coef, "kl_sample_fraction": kl_sample, "seed": seed,
                 "device": device, "co_players": co_players, "train_scenarios": train_scenarios}
    if steps is not None:
        overrides["total_steps"] = steps
    if agents is not None:
        overrides["num_agents"] = agents
    if threads is not None:
        overrides["torch_threads"] = threads
    if episode_steps is not None:
        overrides["episode_steps"] = episode_steps
    spec = ppo_preset(preset, **overrides)
    with open_logger(tracking_uri, "ppo", run_name=out.name) as logger:
        summary = run_rl(store, out, spec, anchor_path=anchor, resume=resume, logger=logger,
                         on_update=None if json_output else update_printer(spec.total_steps))
    if json_output:
        print_json(summary)
        return
    final = summary["final"]
    print(f"wrote {out}: {summary['global_step']} steps in {summary['updates']} updates; "
          f"recent updates' score {final.get('score_recent', float('nan')):.3f}, "
          f"goal {final.get('goal_rate_recent', float('nan')):.3f}, "
          f"collision {final.get('collision_rate_recent', float('nan')):.3f}")
