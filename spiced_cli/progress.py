"""Terminal progress for long commands and the tracking context shared by trainers."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator


def epoch_printer() -> Callable[[dict], None]:
    """A compact per-epoch line (the BC trainer's progress)."""
    from rich.console import Console

    console = Console(stderr=True)

    def show(row: dict) -> None:
        console.print(f"epoch {row['epoch']:4d}  train NLL {row['train_nll']:.4f}  "
                      f"val NLL {row['val_nll']:.4f}  top-1 {row['val_top1']:.3f}  "
                      f"within-5 {row['val_within5']:.3f}")

    return show


@contextlib.contextmanager
def open_logger(tracking_uri: str | None, experiment: str,
                run_name: str | None = None) -> Iterator:
    """An MLflow logger when a tracking URI is given (closed FAILED on error), else a no-op."""
    from experiments.tracking import MLflowLogger, NoOpLogger

    if tracking_uri is None:
        yield NoOpLogger()
        return
    logger = MLflowLogger(tracking_uri, experiment=experiment, run_name=run_name)
    try:
        yield logger
    except BaseException:
        logger.close("FAILED")
        raise
    logger.close()
