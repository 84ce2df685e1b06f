"""Behavioural cloning of human demonstrations: the anchor of spiced self-play.

The anchor is a factorised categorical policy (one head per action axis) trained by negative
log-likelihood with Adam, early-stopped on a validation part held out by scenario (so the
validation score measures generalisation to unseen scenes, not to neighbouring steps).
Metrics per head and averaged: top-1 accuracy, within-5-bins accuracy, NLL.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from experiments.pipeline.checkpoints import load_checkpoint, save_checkpoint
from experiments.pipeline.specs import BCSpec, resolve_device, resolved_values
from experiments.pipeline.tracking import Logger, NoOpLogger
from experiments.training.policy import BCNetwork, ObsSlices
from sim.core.observe import LAYOUT
from sim.demos.store import DATA_FILE, Demonstrations, DemosError, read_demos
from sim.errors import SpicedError

WITHIN_BINS = 5
EVAL_BATCH = 8192


@dataclass
class BCResult:
    """A trained anchor and how it was obtained."""

    model: BCNetwork
    best_epoch: int
    epochs_run: int
    train_metrics: dict[str, float]
    val_metrics: dict[str, float]
    history: list[dict[str, float]] = field(default_factory=list)
    seconds: float = 0.0


def split_by_scenario(scenario_ids: np.ndarray, val_fraction: float,
                      seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Row indices (train, val): whole scenarios go to validation, at least one each side."""
    unique = np.unique(scenario_ids)
    if unique.size < 2:
        raise DemosError("BC needs demonstrations from at least 2 scenarios (train + validation)")
    rng = np.random.default_rng(seed)
    n_val = min(max(1, round(val_fraction * unique.size)), unique.size - 1)
    val_ids = set(rng.permutation(unique)[:n_val])
    is_val = np.array([sid in val_ids for sid in scenario_ids])
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


def head_metrics(logits: Sequence[torch.Tensor], actions: torch.Tensor) -> dict[str, torch.Tensor]:
    """Summed (not averaged) NLL, top-1 hits and within-5-bin hits per head over a batch."""
    out: dict[str, torch.Tensor] = {}
    for h, head in enumerate(logits):
        target = actions[:, h]
        logp = torch.log_softmax(head, dim=-1)
        out[f"nll_{h}"] = -logp.gather(1, target[:, None]).sum()
        pred = head.argmax(dim=-1)
        out[f"top1_{h}"] = (pred == target).sum()
        out[f"within5_{h}"] = ((pred - target).abs() <= WITHIN_BINS).sum()
    return out


@torch.no_grad()
def evaluate_bc(model: BCNetwork, obs: torch.Tensor, actions: torch.Tensor) -> dict[str, float]:
    """Open-loop metrics on (obs, actions): per head and averaged over heads; NLL summed."""
    model.eval()
    totals: dict[str, float] = {}
    for start in range(0, obs.shape[0], EVAL_BATCH):
        batch = head_metrics(model(obs[start : start + EVAL_BATCH]),
                             actions[start : start + EVAL_BATCH])
        for k, v in batch.items():
            totals[k] = totals.get(k, 0.0) + float(v)
    n = max(1, obs.shape[0])
    heads = len(model.heads)
    metrics = {k: v / n for k, v in totals.items()}
    metrics["nll"] = sum(metrics[f"nll_{h}"] for h in range(heads))
    metrics["top1"] = float(np.mean([metrics[f"top1_{h}"] for h in range(heads)]))
    metrics["within5"] = float(np.mean([metrics[f"within5_{h}"] for h in range(heads)]))
    return metrics


def _seed_everything(seed: int) -> torch.Generator:
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    return torch.Generator().manual_seed(seed)


def check_demonstrations(demos: Demonstrations, slices: ObsSlices, action_bins: Sequence[int],
                         source: str) -> None:
    """Refuse, in one line naming `source`, demonstrations BC cannot learn from: no rows, the
    wrong observation width, an action index outside its axis's bins (an IndexError deep in
    the loss otherwise) or a NaN or infinite observation (it would train to NLL nan and save
    NaN weights)."""
    if len(demos) == 0:
        raise DemosError(f"{source}: the demonstration table is empty (no rows)")
    if demos.obs.shape[1] != slices.obs_dim:
        raise DemosError(f"{source}: observations of {demos.obs.shape[1]} values, the layout "
                         f"expects {slices.obs_dim}")
    if demos.action.ndim != 2 or demos.action.shape[1] != len(action_bins):
        raise DemosError(f"{source}: actions of {demos.action.shape[1:]} axes, the action grid "
                         f"has {len(action_bins)}")
    for axis, bins in enumerate(action_bins):
        column = demos.action[:, axis]
        bad = np.flatnonzero((column < 0) | (column >= bins))
        if bad.size:
            raise DemosError(f"{source}: row {bad[0]} has action index {column[bad[0]]} on axis "
                             f"{axis}, outside the grid's bins 0 to {bins - 1} "
                             f"({plural_rows(bad.size)} so)")
    finite = np.isfinite(demos.obs).all(axis=1)
    if not finite.all():
        bad = np.flatnonzero(~finite)
        raise DemosError(f"{source}: row {bad[0]} has a NaN or infinite observation "
                         f"({plural_rows(bad.size)} so)")


def plural_rows(count: int) -> str:
    return f"{count:,} row{'' if count == 1 else 's'}"


def train_bc(demos: Demonstrations, spec: BCSpec, slices: ObsSlices,
             action_bins: Sequence[int], logger: Logger | None = None,
             on_epoch: Callable[[dict[str, float]], None] | None = None,
             source: str = "demonstrations") -> BCResult:
    """Fit the anchor; early-stop on validation NLL; return the best model and its metrics.
    Demonstrations BC cannot learn from are refused first, naming `source`
    (`check_demonstrations`)."""
    logger = logger or NoOpLogger()
    check_demonstrations(demos, slices, action_bins, source)
    device = torch.device(resolve_device(spec.device))
    generator = _seed_everything(spec.seed)
    train_rows, val_rows = split_by_scenario(demos.scenario_id, spec.val_fraction, spec.seed)
    obs = torch.from_numpy(demos.obs).to(device)
    actions = torch.from_numpy(demos.action.astype(np.int64)).to(device)
    model = BCNetwork(slices, action_bins, spec.width, spec.hidden).to(device)
    optimiser = torch.optim.Adam(model.parameters(), lr=spec.learning_rate)
    best = (float("inf"), 0, copy.deepcopy(model.state_dict()))
    history: list[dict[str, float]] = []
    start_time = time.perf_counter()
    epoch = 0
    for epoch in range(1, spec.max_epochs + 1):
        train_loss = _train_epoch(model, optimiser, obs[train_rows], actions[train_rows],
                                  spec.batch_size, generator)
        val = evaluate_bc(model, obs[val_rows], actions[val_rows])
        row = {"epoch": epoch, "train_nll": train_loss, "val_nll": val["nll"],
               "val_top1": val["top1"], "val_within5": val["within5"],
               **{f"val_{k}": v for k, v in val.items() if k.startswith(("top1_", "within5_"))}}
        history.append(row)
        logger.log_metrics(row, step=epoch)
        if on_epoch:
            on_epoch(row)
        if val["nll"] < best[0]:
            best = (val["nll"], epoch, copy.deepcopy(model.state_dict()))
        elif epoch - best[1] >= spec.patience:
            break
    model.load_state_dict(best[2])
    return BCResult(
        model=model.cpu(), best_epoch=best[1], epochs_run=epoch,
        train_metrics=evaluate_bc(model.cpu(), obs[train_rows].cpu(), actions[train_rows].cpu()),
        val_metrics=evaluate_bc(model, obs[val_rows].cpu(), actions[val_rows].cpu()),
        history=history, seconds=time.perf_counter() - start_time,
    )


def _train_epoch(model: BCNetwork, optimiser: torch.optim.Optimizer, obs: torch.Tensor,
                 actions: torch.Tensor, batch_size: int, generator: torch.Generator) -> float:
    model.train()
    order = torch.randperm(obs.shape[0], generator=generator).to(obs.device)
    total, count = 0.0, 0
    for start in range(0, obs.shape[0], batch_size):
        rows = order[start : start + batch_size]
        logits = model(obs[rows])
        loss = sum(torch.nn.functional.cross_entropy(head, actions[rows, h])
                   for h, head in enumerate(logits))
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        total += float(loss.detach()) * rows.shape[0]
        count += rows.shape[0]
    return total / max(1, count)


def grid_dict(grid) -> dict:
    """A `sim.core.dynamics.ActionGrid` as the plain dict checkpoints store and compare."""
    return {"low": [float(v) for v in grid.low], "high": [float(v) for v in grid.high],
            "bins": [int(v) for v in grid.bins]}


def fit_anchor(demos_dir, out, spec: BCSpec, logger: Logger | None = None,
               on_epoch: Callable[[dict[str, float]], None] | None = None,
               on_phase: Callable[[str], None] | None = None) -> dict:
    """Read demonstrations, train the anchor, save its checkpoint; return a summary dict.
    A tracked run logs the resolved spec, absolute paths, and the checkpoint, spec and summary
    as artifacts; `on_phase(text)` names the steps before the first epoch."""
    from pathlib import Path


    if on_phase:
        on_phase("reading the demonstrations")
    demos, manifest = read_demos(demos_dir, obs_layout=LAYOUT.describe())
    grid, source = manifest["action_grid"], str(Path(demos_dir) / DATA_FILE)
    # Before anything is logged: a refused set leaves no tracked parameters behind.
    check_demonstrations(demos, ObsSlices.from_layout(LAYOUT), grid["bins"], source)
    logger = logger or NoOpLogger()
    params = resolved_values(spec) | {"torch_threads": torch.get_num_threads()}
    logger.log_params({"bc": params, "demos": str(Path(demos_dir).resolve()),
                       "out": str(Path(out).resolve()),
                       "minutes": manifest.get("minutes_covered")})
    if on_phase:
        on_phase(f"first epoch over {len(demos):,} rows")
    result = train_bc(demos, spec, ObsSlices.from_layout(LAYOUT), grid["bins"], logger,
                      on_epoch, source=source)
    if result.best_epoch == 0:
        # No epoch's validation NLL was a number below infinity: the loss went NaN.
        raise SpicedError(f"BC on {source} diverged (validation NLL "
                          f"{result.history[0]['val_nll'] if result.history else 'nan'}); "
                          f"{out} was not written (try a smaller --lr)")
    summary = {
        "checkpoint": str(out), "rows": len(demos), "scenarios": manifest["scenarios"],
        "minutes_covered": manifest.get("minutes_covered"), "best_epoch": result.best_epoch,
        "epochs_run": result.epochs_run, "seconds": round(result.seconds, 2),
        "val": result.val_metrics, "train": result.train_metrics,
    }
    save_checkpoint(out, kind="bc", state_dict=result.model.state_dict(),
                    spec=spec.model_dump(mode="json"), obs_layout=LAYOUT.describe(),
                    action_grid=grid, extra={"summary": _plain(summary),
                                             "demos_manifest": _plain(manifest)})
    logger.log_metrics({f"final_val_{k}": v for k, v in result.val_metrics.items()},
                       step=result.epochs_run)
    logger.log_artifact(out)
    logger.log_json("spec.json", {"spec": params, "demos": str(Path(demos_dir).resolve())})
    logger.log_json("summary.json", _plain(summary))
    return summary


def _plain(value):
    """JSON-like copy (checkpoints load with weights_only, which accepts only plain types)."""
    import json

    return json.loads(json.dumps(value, default=float))


class FrozenAnchor(torch.nn.Module):
    """A BC network that sees observations with the reward conditioning it was trained on.

    Observations carry the RL run's conditioning (KL coefficient, reward weights) in the ego
    block; the demonstrations were recorded with fixed values. The anchor models human driving,
    which does not depend on those settings, so they are reset to the recorded values before
    the anchor looks (otherwise inputs it never saw vary would shift its outputs arbitrarily).
    """

    def __init__(self, net: BCNetwork, indices: Sequence[int], values: Sequence[float]):
        super().__init__()
        self.net = net
        self.register_buffer("indices", torch.as_tensor(list(indices), dtype=torch.long))
        self.register_buffer("values", torch.as_tensor(list(values), dtype=torch.float32))
        self.requires_grad_(False)
        self.eval()

    def forward(self, obs: torch.Tensor) -> list[torch.Tensor]:
        obs = obs.clone()
        obs[:, self.indices] = self.values.to(obs.dtype)
        return self.net(obs)


def load_anchor(path) -> FrozenAnchor:
    """The frozen anchor of a BC checkpoint, checked against the simulator's layout."""
    ckpt = load_checkpoint(path, kind="bc", obs_layout=LAYOUT.describe())
    net = BCNetwork(ObsSlices.from_layout(LAYOUT), ckpt.action_grid["bins"],
                    ckpt.spec["width"], ckpt.spec["hidden"])
    net.load_state_dict(ckpt.state_dict)
    conditioning = ckpt.extra["demos_manifest"]["conditioning"]
    indices = [LAYOUT.ego_index(name) for name in conditioning]
    return FrozenAnchor(net, indices, list(conditioning.values()))
