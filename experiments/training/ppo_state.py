"""PPO checkpoints: the trainer's state as plain tensors and JSON, and the checks of a resume.

A PPO checkpoint (`latest.pt`) holds the policy's weights, the optimiser, the counters, every RNG
state, the carried LSTM state and next observation, the episode tally, the scene curriculum (a
failure-sampler run) and the environment's `state_dict()`: tensors, numbers, strings and dicts
only, so `torch.load(weights_only=True)` reads it and nothing in it is unpickled into objects.
A checkpoint that carries a pickle payload (such as an environment pickled into a byte tensor)
is refused, never executed.

A resume continues the same mathematics: the stored spec must equal the new one in every field
except those in `MAY_CHANGE_ON_RESUME`.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch

from experiments.pipeline.checkpoints import CheckpointError, load_checkpoint, save_checkpoint
from experiments.pipeline.specs import PPOSpec

MAY_CHANGE_ON_RESUME = ("total_steps", "checkpoint_every", "torch_threads")
# Fields added after runs were stored, with the value those runs trained with.
LEGACY_VALUES = {"world_restarts": False, "scene_sampler": "uniform", "sampler_smoothing": 0.25,
                 "sampler_floor": 0.3, "anchor_co_player_share": 0.0, "training_scenes": "store"}
COMPACTED = "compacted"  # the `extra` flag of a checkpoint holding the policy's weights only


def spec_differences(stored: dict, spec: PPOSpec) -> list[str]:
    """Fields (other than `MAY_CHANGE_ON_RESUME`) whose stored and new values differ."""
    new = spec.model_dump(mode="json")
    stored = LEGACY_VALUES | stored
    names = sorted(set(stored) | set(new))
    return [k for k in names if k not in MAY_CHANGE_ON_RESUME and stored.get(k) != new.get(k)]


def check_same_run(path: Path, stored: dict, spec: PPOSpec,
                   flags: Mapping[str, str] | None = None) -> None:
    """Refuse a resume whose spec changes the mathematics of the run, naming each changed field
    by its flag in `flags` (as in `build_spec`) or, without one, by its name."""
    diff = spec_differences(stored, spec)
    if not diff:
        return
    names, new = flags or {}, spec.model_dump(mode="json")
    shown = ", ".join(f"{names.get(k, k)} ({stored.get(k)!r} -> {new.get(k)!r})"
                      for k in diff[:6])
    may = ", ".join(names.get(k, k) for k in MAY_CHANGE_ON_RESUME)
    raise CheckpointError(f"cannot resume {path}: the run was trained with other values of "
                          f"{shown}; only {may} may change (start afresh with --overwrite, or "
                          "in another directory)")


def load_ppo_checkpoint(path: Path, obs_layout=None, action_grid=None):
    """Read a PPO checkpoint with `weights_only`; refuse one that carries a pickle payload."""
    ckpt = load_checkpoint(path, kind="ppo", obs_layout=obs_layout or None,
                           action_grid=action_grid or None)
    if "env" in ckpt.extra or ("env_meta" not in ckpt.extra and not ckpt.extra.get(COMPACTED)):
        raise CheckpointError(f"{path} stores its environment as a pickle (written by an older "
                              "spiced); resume refuses to unpickle it: start a new run")
    return ckpt


def compact_checkpoint(path: Path) -> None:
    """Rewrite a finished run's checkpoint with the policy's weights and counters only: the
    optimiser, the RNGs and the environment's state (most of its bytes) are what a resume
    needs, and a finished run is not resumed. It still loads as a policy everywhere; a resume
    of it starts afresh (experiments.training.rl_run)."""
    ckpt = load_ppo_checkpoint(path)
    if ckpt.extra.get(COMPACTED):
        return
    extra = {"update": int(ckpt.extra["update"]), "global_step": int(ckpt.extra["global_step"]),
             COMPACTED: True}
    save_checkpoint(path, kind="ppo", state_dict=ckpt.state_dict, spec=ckpt.spec,
                    obs_layout=ckpt.obs_layout, action_grid=ckpt.action_grid, extra=extra)


def save(path: Path, env, state, generator: torch.Generator, spec: PPOSpec, obs_layout,
         action_grid) -> None:
    """One atomic file: see the module docstring."""
    env_state = env.state_dict()
    extra = {
        "update": state.update, "global_step": state.global_step,
        "optimiser": state.optimiser.state_dict(), "generator": generator.get_state(),
        "torch_rng": torch.get_rng_state(), "next_obs": state.next_obs.cpu(),
        "next_start": state.next_start.cpu(),
        "lstm_h": state.lstm_state[0].cpu(), "lstm_c": state.lstm_state[1].cpu(),
        "next_live": torch.from_numpy(np.ones(env.num_agents, bool) if state.next_live is None
                                      else state.next_live.copy()),
        "env_meta": json.dumps(env_state["meta"]),
        "env_arrays": {k: torch.from_numpy(np.array(v, copy=True))
                       for k, v in env_state["arrays"].items()},
    }
    if state.curriculum is not None:
        extra["curriculum"] = json.dumps(state.curriculum.state_dict())
    for name, tally in (("tally", state.tally), ("co_tally", state.co_tally)):
        if tally is not None:
            values = tally.state_dict()
            extra[f"{name}_flags"] = torch.from_numpy(values.pop("flags"))
            extra[name] = json.dumps(values)
    save_checkpoint(path, kind="ppo", state_dict=state.policy.state_dict(),
                    spec=spec.model_dump(mode="json"), obs_layout=obs_layout or {},
                    action_grid=action_grid or {}, extra=extra)


def restore(path: Path, env, state, generator: torch.Generator, spec: PPOSpec, obs_layout,
            action_grid, device) -> None:
    """Load the checkpoint at `path` into `state`, `generator` and `env`, after the checks."""
    ckpt = load_ppo_checkpoint(path, obs_layout, action_grid)
    check_same_run(path, ckpt.spec, spec)
    extra = ckpt.extra
    state.policy.load_state_dict(ckpt.state_dict)
    state.optimiser.load_state_dict(extra["optimiser"])
    generator.set_state(extra["generator"])
    torch.set_rng_state(extra["torch_rng"])
    state.update, state.global_step = int(extra["update"]), int(extra["global_step"])
    state.next_obs = extra["next_obs"].to(device)
    state.next_start = extra["next_start"].to(device)
    state.lstm_state = (extra["lstm_h"].to(device), extra["lstm_c"].to(device))
    # Checkpoints written before the live-row rollout: run every row once (harmless).
    state.next_live = extra["next_live"].numpy().copy() if "next_live" in extra else None
    env.load_state_dict({"meta": json.loads(extra["env_meta"]),
                         "arrays": {k: v.numpy() for k, v in extra["env_arrays"].items()}})
    if state.curriculum is not None:
        state.curriculum.load_state_dict(json.loads(extra["curriculum"]))
    for name, tally in (("tally", state.tally), ("co_tally", state.co_tally)):
        if tally is not None and name in extra:
            tally.load_state_dict({"flags": extra[f"{name}_flags"].numpy(),
                                   **json.loads(extra[name])})
