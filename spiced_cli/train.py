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
