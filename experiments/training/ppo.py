"""Self-play PPO with a KL penalty toward a frozen BC anchor (DESIGN section 6).

Read top to bottom like CleanRL, in short named pieces:
    collect_rollout   horizon steps of the vector env, LSTM state carried, buffers reused
    compute_advantages GAE over the rollout (terminated agents stop bootstrapping; agents cut
                       by the time limit bootstrap from the value of their last observation)
    update_policy      minibatches of whole agent sequences, clipped PPO + value + entropy
                       + lambda * KL(anchor || policy) on the visited states, grad clipping
    train_ppo          the loop: anneal lr, rollout, update, log, checkpoint (and, with the
                       failure sampler, fold the rollout's finished episodes into the scene
                       curriculum and draw the next pools by it); resumable
                       (experiments/training/ppo_state.py), stops at `total_steps` (the last rollout
                       is cut short at the step that reaches it) or, on Ctrl-C, after the
                       update in progress, with a checkpoint

The environment is any `RolloutEnv`: N agent slots, autoreset. A slot is *active* at a step when
it acts (its agent is controlled and not done); only active transitions enter the loss, so agents
that reached their goal (and were removed) are masked out. With `anchor_co_player_share` > 0 the
env's `anchor_driven` slots act by sampling the frozen anchor's action distribution; they count
as not active (no loss, no steps of `total_steps`, not in the score) and are tallied apart
(`anchor_*` rates, `anchor_driven_fraction` of the slot-steps).

Every update's row carries its time split: `env_s` (the simulator), `rollout_forward_s` (policy
forward and action sampling), `rollout_other_s` (buffer copies, episode bookkeeping) and
`update_s` (advantages and the minibatch passes); `spiced bench train` reports their medians.
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import torch

from experiments.pipeline.directories import RUN_CHECKPOINT
from experiments.pipeline.specs import (
    CO_PLAYERS_NEED_ANCHOR,
    PPOSpec,
    SpecError,
    resolve_device,
)
from experiments.pipeline.tracking import Logger, NoOpLogger
from experiments.training.curriculum import SceneCurriculum, scene_curriculum
from experiments.training.losses import (
    clip_fraction,
    clipped_surrogate,
    clipped_value_loss,
    entropy,
    gae,
    kl_to_anchor,
    log_prob,
    masked_mean,
)
from experiments.training.policy import BCNetwork, ObsSlices, RecurrentActorCritic
from experiments.training.ppo_state import restore, save
from experiments.training.tally import EpisodeTally
from sim.bench.harness import Stopwatch


class RolloutEnv(Protocol):
    """What the trainer needs of a vector environment: fixed agent slots that reset
    themselves, with resumable state. `experiments.training.envs.TrainingEnv` provides it on top of
    `sim.core.env.VecEnv` (which has neither fixed slots, autoreset nor `state_dict`);
    tests/ppo_toy_env.py's ToyEnv is a small one for the trainer's tests.

    reset(seed) -> obs float32 [N, D]
    step(actions int [N, H]) -> obs [N, D], reward [N], terminated [N], truncated [N], info
    info carries bool [N] arrays: `active` (slot acted this step), `episode_start` (the returned
    obs is the first of a new episode for that slot), and per-step events `goal_reached`,
    `collision`, `offroad` (`sim.core.events.EVENT_NAMES`); and `final_obs` float32 [N, D]:
    for the slots `truncated` at this step, the last observation of the episode the time limit
    cut (the returned obs is already the next episode's), other rows unspecified.
    """

    num_agents: int

    def reset(self, seed: int) -> np.ndarray: ...

    def step(self, actions: np.ndarray): ...

    def state_dict(self) -> dict:
        """Everything needed to continue the current episodes exactly, as {"meta": JSON-able
        dict, "arrays": {name: ndarray}} (checkpoints store it without pickle)."""
        ...

    def load_state_dict(self, state: dict) -> None: ...


@dataclass
class RolloutBuffer:
    """Preallocated rollout buffers, T = horizon, N = agent slots, H = action heads."""

    obs: torch.Tensor            # [T, N, D]
    actions: torch.Tensor        # [T, N, H] int64
    logp: torch.Tensor           # [T, N]
    values: torch.Tensor         # [T, N]
    rewards: torch.Tensor        # [T, N]
    dones: torch.Tensor          # [T, N] 1.0 when the transition ended the slot's episode
    final_values: torch.Tensor   # [T, N] V(last obs) of episodes cut by the time limit, else 0
    active: torch.Tensor         # [T, N] 1.0 when the slot acted (the loss mask)
    starts: torch.Tensor         # [T, N] 1.0 when obs[t] is the first of an episode

    @classmethod
    def allocate(cls, horizon: int, n: int, obs_dim: int, heads: int, device) -> RolloutBuffer:
        def z(*shape, dtype=torch.float32):
            return torch.zeros(*shape, dtype=dtype, device=device)

        return cls(z(horizon, n, obs_dim), z(horizon, n, heads, dtype=torch.int64),
                   z(horizon, n), z(horizon, n), z(horizon, n), z(horizon, n), z(horizon, n),
                   z(horizon, n), z(horizon, n))

    def head(self, steps: int) -> RolloutBuffer:
        """The first `steps` rows (views): a rollout cut short at the end of training."""
        return RolloutBuffer(**{k: v[:steps] for k, v in vars(self).items()})


@dataclass
class TrainerState:
    """Everything that changes across updates (what a checkpoint must restore)."""

    policy: RecurrentActorCritic
    optimiser: torch.optim.Optimizer
    next_obs: torch.Tensor
    next_start: torch.Tensor
    lstm_state: tuple[torch.Tensor, torch.Tensor]
    update: int = 0
    global_step: int = 0
    tally: EpisodeTally | None = None
    # The failure sampler's state (spec.scene_sampler "failure"), else None.
    curriculum: SceneCurriculum | None = None
    # bool [N]: the slots that act at the next step (None: all); the rollout runs the policy
    # on these rows only.
    next_live: np.ndarray | None = None
    # The anchor-driven co-players' outcomes, and their slot-steps in the current update.
    co_tally: EpisodeTally | None = None
    co_player_steps: int = 0


def sample_actions(logits: Sequence[torch.Tensor], generator: torch.Generator) -> torch.Tensor:
    """One sample per head by the Gumbel-max trick: [N, H] int64."""
    picks = []
    for head in logits:
        u = torch.rand(head.shape, generator=generator, device=head.device).clamp_(1e-10, 1.0)
        picks.append((head - torch.log(-torch.log(u))).argmax(dim=-1))
    return torch.stack(picks, dim=-1)


def as_float_tensor(array: np.ndarray, out: torch.Tensor) -> None:
    """Copy an env array (bool or float, [N] or [N, D]) into a preallocated tensor row."""
    out.copy_(torch.from_numpy(np.asarray(array)))


def anchor_actions(anchor: BCNetwork, obs: torch.Tensor, rows: np.ndarray, actions: np.ndarray,
                   generator: torch.Generator) -> np.ndarray:
    """`actions` [N, H] with the rows `rows` ([N] bool) replaced by samples of the anchor's
    action distribution at their observations `obs` [N, D]; a copy (`actions` may be a view
    of the rollout buffer, whose rows of these slots stay zeros)."""
    if not rows.any():
        return actions
    index = torch.from_numpy(np.flatnonzero(rows)).to(obs.device)
    out = actions.copy()
    out[rows] = sample_actions(anchor(obs.index_select(0, index)), generator).cpu().numpy()
    return out


@torch.inference_mode()
def collect_rollout(env: RolloutEnv, state: TrainerState, buf: RolloutBuffer,
                    generator: torch.Generator, timer: Stopwatch,
                    step_budget: int | None = None, co_player: BCNetwork | None = None) -> int:
    """Fill `buf` with `horizon` steps, or fewer: it stops after the env step that brings the
    agent transitions collected to `step_budget`. Carry LSTM state and the next observation in
    `state`; return the steps collected.

    The network reads each step's observation from its buffer row (`buf.obs[t]`) and the env's
    next observation is copied straight into the following row, so each observation is copied
    once (the env reuses its own output buffers, so a copy is needed). The policy runs on the
    live rows only (`policy_step_live`); the other rows' actions, values and log-probabilities
    are zeros (masked out of the loss) and their LSTM state is left as it was. With a
    `co_player` (the anchor) the env's `anchor_driven` live slots are its (module docstring).
    """
    horizon = buf.obs.shape[0]
    target = None if step_budget is None else state.global_step + step_budget
    buf.obs[0].copy_(state.next_obs)
    buf.starts[0].copy_(state.next_start)
    h, c = (part.clone() for part in state.lstm_state)
    live = np.ones(env.num_agents, bool) if state.next_live is None else state.next_live
    for t in range(horizon):
        start = time.perf_counter()
        anchored = None if co_player is None else np.asarray(env.anchor_driven) & live
        policy_step_live(state.policy, buf, t, (h, c), live if anchored is None
                         else live & ~anchored, generator)
        actions_np = buf.actions[t].cpu().numpy()
        if anchored is not None:
            actions_np = anchor_actions(co_player, buf.obs[t], anchored, actions_np, generator)
        start = timer.lap("rollout_forward_s", start)
        obs, reward, terminated, truncated, info = env.step(actions_np)
        start = timer.lap("env_s", start)
        active = np.asarray(info["active"], bool)
        truncated = np.asarray(truncated, bool)
        terminated = np.asarray(terminated, bool)
        ended = terminated | truncated
        if anchored is not None:
            active = _tally_co_players(state, info, ended, active, anchored)
            truncated = truncated & ~anchored
        buf.final_values[t] = final_values(state.policy, info, truncated, (h, c))
        state.global_step += int(active.sum())
        live = next_active(info, active, terminated)
        last = t + 1 == horizon or (target is not None and state.global_step >= target)
        as_float_tensor(obs, state.next_obs if last else buf.obs[t + 1])
        as_float_tensor(info["episode_start"], state.next_start if last else buf.starts[t + 1])
        as_float_tensor(reward, buf.rewards[t])
        as_float_tensor(ended, buf.dones[t])
        as_float_tensor(active, buf.active[t])
        if state.tally is not None:
            finished, success = state.tally.record(info, ended, active)
            if state.curriculum is not None:
                state.curriculum.record(info["scene"][finished], ~success[finished])
        timer.lap("rollout_other_s", start)
        if last:
            break
    state.lstm_state[0].copy_(h)
    state.lstm_state[1].copy_(c)
    state.next_live = live
    return t + 1


def _tally_co_players(state: TrainerState, info: dict, ended: np.ndarray, active: np.ndarray,
                      anchored: np.ndarray) -> np.ndarray:
    """Count the anchor-driven slots' step and outcomes apart; -> the learner's active slots."""
    driven = active & anchored
    state.co_player_steps += int(driven.sum())
    if state.co_tally is not None:
        state.co_tally.record(info, ended, driven)
    return active & ~anchored


def next_active(info: dict, active: np.ndarray, terminated: np.ndarray) -> np.ndarray:
    """[N] bool: the slots that act at the next step: the env's `next_active` when it says, else
    those that acted and did not end for good, and those where a new episode starts."""
    if "next_active" in info:
        return np.asarray(info["next_active"], bool).copy()
    return (active & ~terminated) | np.asarray(info["episode_start"], bool)


def policy_step_live(policy: RecurrentActorCritic, buf: RolloutBuffer, t: int, lstm_state,
                     live: np.ndarray, generator: torch.Generator) -> None:
    """One rollout step of the policy on the rows `live` [N] only: gather their observations
    and LSTM state, run the network, sample, scatter the actions, values and log-probabilities
    into row t of `buf` (zeros elsewhere) and the new state into `lstm_state` (in place)."""
    h, c = lstm_state
    if live.all():
        logits, value, (h_new, c_new) = policy.step(buf.obs[t], (h, c), buf.starts[t])
        actions = sample_actions(logits, generator)
        buf.actions[t], buf.values[t], buf.logp[t] = actions, value, log_prob(logits, actions)
        h.copy_(h_new)
        c.copy_(c_new)
        return
    for part in (buf.actions[t], buf.values[t], buf.logp[t]):
        part.zero_()
    if not live.any():
        return
    rows = torch.from_numpy(np.flatnonzero(live)).to(h.device)
    logits, value, (h_new, c_new) = policy.step(
        buf.obs[t].index_select(0, rows), (h.index_select(0, rows), c.index_select(0, rows)),
        buf.starts[t].index_select(0, rows))
    actions = sample_actions(logits, generator)
    buf.actions[t].index_copy_(0, rows, actions)
    buf.values[t].index_copy_(0, rows, value)
    buf.logp[t].index_copy_(0, rows, log_prob(logits, actions))
    h.index_copy_(0, rows, h_new)
    c.index_copy_(0, rows, c_new)


def final_values(policy: RecurrentActorCritic, info: dict, truncated: np.ndarray,
                 lstm_state) -> torch.Tensor:
    """[N]: V(last observation) for the slots the time limit cut at this step, 0 elsewhere.

    The value is taken with the slot's recurrent state after the step, as the next step of the
    same episode would have seen it.
    """
    h, c = lstm_state
    out = torch.zeros(h.shape[0], device=h.device)
    if not truncated.any():
        return out
    rows = torch.from_numpy(np.flatnonzero(truncated)).to(h.device)
    obs = torch.from_numpy(np.asarray(info["final_obs"])[truncated]).to(h.device)
    _, value, _ = policy.step(obs, (h[rows], c[rows]), torch.zeros(rows.numel(), device=h.device))
    out[rows] = value
    return out


@torch.no_grad()
def compute_advantages(state: TrainerState, buf: RolloutBuffer,
                       spec: PPOSpec) -> tuple[torch.Tensor, torch.Tensor]:
    """GAE with the value of the observation after the rollout as bootstrap."""
    _, bootstrap, _ = state.policy.step(state.next_obs, state.lstm_state, state.next_start)
    return gae(buf.rewards, buf.values, buf.dones, bootstrap, spec.gamma, spec.gae_lambda,
               buf.final_values)


def minibatch_loss(policy: RecurrentActorCritic, anchor: BCNetwork | None, buf: RolloutBuffer,
                   agents: torch.Tensor, initial_state, advantages: torch.Tensor,
                   returns: torch.Tensor, spec: PPOSpec,
                   generator: torch.Generator) -> tuple[torch.Tensor, dict]:
    """The total loss over the sequences of `agents` ([M] slot indices) and its parts."""
    obs = buf.obs[:, agents]
    h0, c0 = initial_state[0][agents], initial_state[1][agents]
    logits, values, _ = policy.unroll(obs, (h0, c0), buf.starts[:, agents])
    flat = [head.reshape(-1, head.shape[-1]) for head in logits]
    mask = buf.active[:, agents].reshape(-1)
    adv = advantages[:, agents].reshape(-1)
    adv = (adv - masked_mean(adv, mask)) / (masked_std(adv, mask) + 1e-8)
    logp_new = log_prob(flat, buf.actions[:, agents].reshape(-1, buf.actions.shape[-1]))
    logp_old = buf.logp[:, agents].reshape(-1)
    parts = {
        "policy_loss": clipped_surrogate(logp_new, logp_old, adv, spec.clip_coef, mask),
        "value_loss": clipped_value_loss(values.reshape(-1), buf.values[:, agents].reshape(-1),
                                         returns[:, agents].reshape(-1), spec.value_clip, mask),
        "entropy": entropy(flat, mask),
    }
    loss = parts["policy_loss"] + spec.value_coef * parts["value_loss"] \
        - spec.entropy_coef * parts["entropy"]
    if anchor is not None:
        rows = kl_rows(mask, spec.kl_sample_fraction, generator)
        with torch.inference_mode():
            anchor_out = anchor(obs.reshape(-1, obs.shape[-1]).index_select(0, rows))
        # Inference tensors cannot be saved for backward: plain copies of the anchor's output.
        anchor_logits = [head.clone() for head in anchor_out]
        parts["kl_to_anchor"] = kl_to_anchor(anchor_logits, [f.index_select(0, rows) for f in flat],
                                             mask.index_select(0, rows))
        loss = loss + spec.kl_coef * parts["kl_to_anchor"]
    parts["clip_fraction"] = clip_fraction(logp_new.detach(), logp_old, spec.clip_coef, mask)
    parts["minibatch_live_fraction"] = mask.mean()
    return loss, parts


def kl_rows(mask: torch.Tensor, fraction: float, generator: torch.Generator) -> torch.Tensor:
    """Indices of the flat transitions the anchor sees: all counted ones (mask 1) when
    `fraction` is 1, else a uniform draw without replacement of ceil(fraction * counted) of
    them."""
    counted = mask.nonzero().squeeze(1)
    if fraction >= 1.0:
        return counted
    keep = math.ceil(fraction * counted.numel())
    pick = torch.randperm(counted.numel(), generator=generator, device=generator.device)[:keep]
    return counted.index_select(0, pick.to(mask.device))


def masked_std(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    mean = masked_mean(values, mask)
    return masked_mean((values - mean) ** 2, mask).sqrt()


def update_policy(state: TrainerState, anchor: BCNetwork | None, buf: RolloutBuffer,
                  initial_state, spec: PPOSpec, generator: torch.Generator) -> dict[str, float]:
    """`update_epochs` passes of minibatch steps over whole agent sequences; sequences with no
    live step (nothing in the loss) are left out, and `minibatch_live_fraction` reports the
    live share of the minibatches' transitions."""
    advantages, returns = compute_advantages(state, buf, spec)
    sequences = (buf.active.sum(dim=0) > 0).nonzero().squeeze(1)
    if sequences.numel() == 0:
        sequences = torch.arange(buf.obs.shape[1], device=buf.obs.device)
    n = sequences.numel()
    per_batch = max(1, spec.minibatch_size // buf.obs.shape[0])
    sums: dict[str, float] = {}
    steps = 0
    for _ in range(spec.update_epochs):
        order = sequences[torch.randperm(n, generator=generator).to(buf.obs.device)]
        for start in range(0, n, per_batch):
            agents = order[start : start + per_batch]
            loss, parts = minibatch_loss(state.policy, anchor, buf, agents, initial_state,
                                         advantages, returns, spec, generator)
            state.optimiser.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(state.policy.parameters(),
                                                       spec.max_grad_norm)
            state.optimiser.step()
            for k, v in {**parts, "loss": loss, "grad_norm": grad_norm}.items():
                sums[k] = sums.get(k, 0.0) + float(v.detach())
            steps += 1
    return {k: v / steps for k, v in sums.items()}


def _learning_rate(spec: PPOSpec, global_step: int) -> float:
    """Linear annealing by the share of `total_steps` already trained on."""
    if not spec.anneal_lr:
        return spec.learning_rate
    return spec.learning_rate * max(0.0, 1.0 - global_step / spec.total_steps)


@dataclass(frozen=True)
class RunControl:
    """What a caller asks of a training run besides its spec: at most `max_updates` updates,
    a stop after the update in progress once `should_stop()` (a sweep's budget), and
    `on_checkpoint()` after each checkpoint written (a sweep publishes it to storage)."""

    max_updates: int | None = None
    should_stop: Callable[[], bool] = lambda: False
    on_checkpoint: Callable[[], None] = lambda: None


@dataclass
class PPOResult:
    policy: RecurrentActorCritic
    updates: int
    global_step: int
    history: list[dict[str, float]]
    interrupted: bool = False


@contextlib.contextmanager
def deferred_interrupt() -> Iterator[Callable[[], bool]]:
    """Within: a first Ctrl-C (SIGINT) or SIGTERM (a scheduler's preemption, `kill`) only raises
    a flag, read by the loop between updates, so training stops at a point a checkpoint can
    capture; a second one interrupts at once. Outside the main thread (where signals cannot be
    caught) the flag never rises."""
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return
    hits: list[int] = []

    def on_sigint(signum, frame) -> None:
        hits.append(signum)
        if len(hits) > 1:
            raise KeyboardInterrupt

    previous = {sig: signal.signal(sig, on_sigint) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield lambda: bool(hits)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def train_ppo(env: RolloutEnv, spec: PPOSpec, slices: ObsSlices, action_bins: Sequence[int],
              *, run_dir: str | Path | None = None, anchor: BCNetwork | None = None,
              resume: bool = False, logger: Logger | None = None,
              on_update: Callable[[dict[str, float]], None] | None = None,
              obs_layout: dict | None = None, action_grid: dict | None = None,
              control: RunControl | None = None) -> PPOResult:
    """Train to `spec.total_steps` agent transitions (exactly, to within the last env step);
    checkpoint to `run_dir` every `spec.checkpoint_every` updates, at the end, and when a
    Ctrl-C or `control.should_stop()` (a sweep's budget) stops training after the update in
    progress (`PPOResult.interrupted`); `control.on_checkpoint()` follows every checkpoint
    written (a sweep publishes it to storage), and `control.max_updates` caps the updates."""
    control = control or RunControl()
    logger = logger or NoOpLogger()
    device = torch.device(resolve_device(spec.device))
    if spec.torch_threads is not None:
        torch.set_num_threads(spec.torch_threads)
    torch.manual_seed(spec.seed)
    generator = torch.Generator(device=device).manual_seed(spec.seed)
    if spec.kl_coef > 0 and anchor is None:
        raise SpecError("kl_coef > 0 needs an anchor checkpoint (--anchor)")
    if spec.anchor_co_player_share > 0 and anchor is None:
        raise SpecError(CO_PLAYERS_NEED_ANCHOR)
    if anchor is not None:
        anchor = anchor.to(device).eval()
        anchor.requires_grad_(False)
    run_dir = Path(run_dir) if run_dir is not None else None
    state = _initial_state(env, spec, slices, action_bins, device)
    if resume and run_dir is not None and (run_dir / RUN_CHECKPOINT).exists():
        restore(run_dir / RUN_CHECKPOINT, env, state, generator, spec, obs_layout, action_grid,
                device)
    heads = len(action_bins)
    buf = RolloutBuffer.allocate(spec.horizon, env.num_agents, slices.obs_dim, heads, device)
    history: list[dict[str, float]] = []

    def checkpoint() -> None:
        if run_dir is not None:
            save(run_dir / RUN_CHECKPOINT, env, state, generator, spec, obs_layout, action_grid)
            control.on_checkpoint()

    interrupted = False
    with deferred_interrupt() as stop_requested:
        while state.global_step < spec.total_steps and (control.max_updates is None
                                                        or len(history) < control.max_updates):
            row = _one_update(env, state, anchor, buf, spec, generator)
            history.append(row)
            logger.log_metrics(row, step=state.global_step)
            if on_update:
                on_update(row)
            if stop_requested() or control.should_stop():
                interrupted = True
                checkpoint()
                break
            if state.update % spec.checkpoint_every == 0 or state.global_step >= spec.total_steps:
                checkpoint()
    return PPOResult(state.policy, state.update, state.global_step, history, interrupted)


def _initial_state(env: RolloutEnv, spec: PPOSpec, slices: ObsSlices, action_bins, device):
    policy = RecurrentActorCritic(slices, action_bins, spec.network).to(device)
    optimiser = torch.optim.Adam(policy.parameters(), lr=spec.learning_rate,
                                 betas=spec.adam_betas, eps=spec.adam_eps)
    curriculum = scene_curriculum(env, spec)
    # A copy: the env reuses its output buffer, and the rollout writes into `next_obs`.
    obs = torch.tensor(np.asarray(env.reset(spec.seed)), dtype=torch.float32, device=device)
    co_tally = EpisodeTally(env.num_agents) if spec.anchor_co_player_share > 0 else None
    return TrainerState(policy=policy, optimiser=optimiser, next_obs=obs,
                        next_start=torch.ones(env.num_agents, device=device),
                        lstm_state=policy.initial_state(env.num_agents, device),
                        tally=EpisodeTally(env.num_agents), curriculum=curriculum,
                        co_tally=co_tally)


def _one_update(env, state: TrainerState, anchor, buf: RolloutBuffer, spec: PPOSpec,
                generator: torch.Generator) -> dict[str, float]:
    timer = Stopwatch()
    lr = _learning_rate(spec, state.global_step)
    for group in state.optimiser.param_groups:
        group["lr"] = lr
    initial_state = (state.lstm_state[0].clone(), state.lstm_state[1].clone())
    steps_before = state.global_step
    co_player = anchor if spec.anchor_co_player_share > 0 else None
    steps = collect_rollout(env, state, buf, generator, timer,
                            step_budget=spec.total_steps - state.global_step,
                            co_player=co_player)
    start = time.perf_counter()
    metrics = update_policy(state, anchor, buf if steps == spec.horizon else buf.head(steps),
                            initial_state, spec, generator)
    timer.lap("update_s", start)
    state.update += 1
    elapsed = sum(timer.phases.values())
    row = {"update": state.update, "global_step": state.global_step, "learning_rate": lr,
           "steps_per_s": (state.global_step - steps_before) / max(elapsed, 1e-9),
           "slot_steps_per_s": steps * env.num_agents / max(elapsed, 1e-9),
           "live_fraction": (state.global_step - steps_before) / (steps * env.num_agents),
           "rollout_steps": steps, **metrics, **timer.phases}
    if state.tally is not None:
        row.update(state.tally.rates())
        state.tally.reset_totals()
    if state.curriculum is not None:
        env.set_scene_weights(state.curriculum.end_rollout())
        row.update(state.curriculum.summary())
    if state.co_tally is not None:
        row["anchor_driven_fraction"] = state.co_player_steps / (steps * env.num_agents)
        row.update({f"anchor_{k}": v for k, v in state.co_tally.rates().items()})
        state.co_tally.reset_totals()
        state.co_player_steps = 0
    return row
