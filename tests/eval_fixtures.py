"""Untrained BC and PPO checkpoints in the formats the trainers write (fast to make)."""

from __future__ import annotations

from pathlib import Path

import torch

from experiments.pipeline.checkpoints import save_checkpoint
from experiments.pipeline.specs import BCSpec, ppo_preset
from experiments.training.bc import grid_dict
from experiments.training.policy import BCNetwork, ObsSlices, RecurrentActorCritic
from sim.core.dynamics import default_grid
from sim.core.observe import LAYOUT

CONDITIONING = {"kl_coef": 0.0, "collision_weight": -1.0, "offroad_weight": -1.0,
                "goal_weight": 1.0}


def untrained_bc(path: Path) -> Path:
    """A small untrained BC anchor checkpoint (width 8) as `spiced train bc` writes it."""
    grid = default_grid("delta_local")
    spec = BCSpec(width=8, hidden=16)
    torch.manual_seed(0)
    net = BCNetwork(ObsSlices.from_layout(LAYOUT), grid.bins, spec.width, spec.hidden)
    save_checkpoint(path, kind="bc", state_dict=net.state_dict(), spec=spec.model_dump(),
                    obs_layout=LAYOUT.describe(), action_grid=grid_dict(grid),
                    extra={"demos_manifest": {"conditioning": CONDITIONING}})
    return path


def untrained_ppo(path: Path, kl_coef: float = 0.075) -> Path:
    """An untrained cpu-preset PPO policy checkpoint as `spiced train rl` writes it."""
    grid = default_grid("delta_local")
    spec = ppo_preset("cpu", kl_coef=kl_coef)
    torch.manual_seed(1)
    net = RecurrentActorCritic(ObsSlices.from_layout(LAYOUT), grid.bins, spec.network)
    save_checkpoint(path, kind="ppo", state_dict=net.state_dict(),
                    spec=spec.model_dump(mode="json"), obs_layout=LAYOUT.describe(),
                    action_grid=grid_dict(grid), extra={})
    return path
