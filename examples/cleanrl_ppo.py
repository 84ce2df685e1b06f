"""PPO on spiced's Gymnasium vector env, in CleanRL's single-file style.

    python examples/cleanrl_ppo.py STORE [--total-timesteps N] [--num-envs N] ...

One vector env of `--num-envs` agent slots over the train split of STORE: by default one
controlled agent per world (the SDC where it is eligible) among logged co-players, so every row
is a live agent at every step (Gymnasium's SAME_STEP contract; experiments/interop/gym_vector.py).
A collision or off-road crossing removes the agent and ends its episode, the project's default.
The policy is an MLP with one categorical head per action axis. Two things differ from CleanRL's
ppo.py:
  - the live mask: with `shared_worlds=True` (self-play in shared worlds) a slot waiting for a
    world is left out of every loss and statistic (`infos["live"]`; by default all are live);
  - truncation bootstraps: when a world's time runs out, the value of the ended episode's last
    observation (`infos["final_obs"]`) is added to the last reward (SAME_STEP autoreset: the
    returned observation is already the next episode's).

The environment's reward is sparse (+1 at the goal, -1 per collision or off-road event). To
learn within minutes on a CPU the example adds a potential-based shaping term, the decrease of
the distance to the goal (`--shaping-coef` per metre; potential shaping leaves the optimal policy
unchanged). Everything printed is the environment's own reward, not the shaped one: the curve
gives, per iteration, the mean return and the goal rate of the episodes that ended in it, and
the run starts with a random policy's numbers on the same env for comparison.

What makes it learn within minutes (final goal rates of 150k-step runs on one store, each
change on top of the previous): a heading grid of 0.05 rad bins (`GRID`: 0.01 -> 0.05), and
10 epochs of 8 minibatches per update instead of 3 x 4 (-> 0.18: with 8192-step batches a few
hundred thousand steps are only a few dozen updates, and each must count). Observations are
scaled by running statistics (`ObsNorm`; sim/core/observe.py scales them by fixed constants,
not to unit variance), as CleanRL's ppo.py does through its wrapper; on its own it gave no
measurable gain at 150k steps.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
import torch.nn as nn
from gymnasium.wrappers.utils import RunningMeanStd
from torch.distributions import Categorical

from experiments.interop.gym_vector import SpicedVectorEnv
from sim.core.dynamics import ActionGrid
from sim.core.env import SimSettings
from sim.core.events import EventSettings
from sim.core.observe import EGO_FIELDS
from sim.data.store import ScenarioStore

GOAL_DX, GOAL_DY = EGO_FIELDS.index("goal_dx"), EGO_FIELDS.index("goal_dy")
GOAL_OBS_PER_M = 0.005  # sim/core/observe.py: goal offsets are scaled by 0.005 per metre
# A coarser grid than the paper's 51 x 51 x 127 bins, fewer choices to search on a CPU: forward
# displacement -0.5..2.5 m per step (-5..25 m/s, the generated scenes' speeds) in 0.25 m bins,
# and heading changes up to 0.2 rad per step in 0.05 rad bins (a junction turn needs about 0.05
# and lane keeping less: with 0.125 rad bins the smallest turn overshoots and the car weaves
# off the road).
GRID = ActionGrid(low=(-0.5, -0.1, -0.2), high=(2.5, 0.1, 0.2), bins=(13, 3, 9))


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("store", help="scenario store (its train split is used)")
    p.add_argument("--scenes", type=int, default=None, help="first N train scenes (default all)")
    p.add_argument("--total-timesteps", type=int, default=450_000)
    p.add_argument("--num-envs", type=int, default=256, help="agent slots")
    p.add_argument("--num-steps", type=int, default=32, help="rollout length per update")
    p.add_argument("--episode-steps", type=int, default=90)
    p.add_argument("--learning-rate", type=float, default=3e-4)
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--gae-lambda", type=float, default=0.95)
    p.add_argument("--num-minibatches", type=int, default=8)
    p.add_argument("--update-epochs", type=int, default=10)
    p.add_argument("--clip-coef", type=float, default=0.2)
    p.add_argument("--ent-coef", type=float, default=0.005)
    p.add_argument("--vf-coef", type=float, default=0.5)
    p.add_argument("--max-grad-norm", type=float, default=0.5)
    p.add_argument("--shaping-coef", type=float, default=0.05, help="reward per metre of progress")
    p.add_argument("--random-iterations", type=int, default=6,
                   help="rollouts of the random policy measured first")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch and numba threads")
    return p.parse_args()


def make_env(args) -> SpicedVectorEnv:
    scenes = ScenarioStore(args.store).read_split("train", args.scenes)
    # The project's event default: an agent that collides or leaves the road is removed, and
    # its episode ends there.
    events = EventSettings(collision_behaviour="remove", offroad_behaviour="remove")
    settings = SimSettings(mode="self-play", episode_steps=args.episode_steps, grid=GRID,
                           events=events)
    return SpicedVectorEnv(scenes, args.num_envs, settings, phases=4)


def layer(i: int, o: int, std: float = np.sqrt(2)) -> nn.Linear:
    lin = nn.Linear(i, o)
    nn.init.orthogonal_(lin.weight, std)
    nn.init.zeros_(lin.bias)
    return lin


class Agent(nn.Module):
    def __init__(self, obs_dim: int, nvec: list[int], hidden: int = 128):
        super().__init__()
        self.nvec = nvec
        self.trunk = nn.Sequential(layer(obs_dim, hidden), nn.Tanh(), layer(hidden, hidden),
                                   nn.Tanh())
        self.actor = layer(hidden, sum(nvec), std=0.01)
        self.critic = layer(hidden, 1, std=1.0)

    def get_value(self, x):
        return self.critic(self.trunk(x)).squeeze(-1)

    def get_action_and_value(self, x, action=None):
        h = self.trunk(x)
        heads = [Categorical(logits=lg) for lg in torch.split(self.actor(h), self.nvec, dim=-1)]
        if action is None:
            action = torch.stack([d.sample() for d in heads], dim=-1)
        logprob = sum(d.log_prob(action[..., k]) for k, d in enumerate(heads))
        entropy = sum(d.entropy() for d in heads)
        return action, logprob, entropy, self.critic(h).squeeze(-1)


class ObsNorm:
    """Observations scaled by their running mean and variance (Gymnasium's RunningMeanStd),
    clipped to +-10 as Gymnasium's NormalizeObservation does. That wrapper itself refuses a
    SAME_STEP autoreset env (it would leave `infos["final_obs"]` unscaled), so the script
    scales the returned rows and the final observations with one running estimate."""

    def __init__(self, dim: int):
        self.rms = RunningMeanStd(shape=(dim,))

    def update(self, obs: np.ndarray) -> None:
        self.rms.update(obs)

    def __call__(self, obs: np.ndarray) -> torch.Tensor:
        x = (obs - self.rms.mean) / np.sqrt(self.rms.var + 1e-8)
        return torch.as_tensor(np.clip(x, -10.0, 10.0), dtype=torch.float32)


def goal_distance_m(obs: np.ndarray) -> np.ndarray:
    return np.hypot(obs[:, GOAL_DX], obs[:, GOAL_DY]) / GOAL_OBS_PER_M


class EpisodeStats:
    """Per-slot returns of the environment's reward; episodes counted when they end."""

    def __init__(self, n: int):
        self.running = np.zeros(n)
        self.returns, self.goals = [], []

    def add(self, reward, term, trunc, live_before, goal) -> None:
        self.running += np.where(live_before, reward, 0.0)
        ended = term | trunc
        self.returns += self.running[ended].tolist()
        self.goals += (goal & term)[ended].tolist()
        self.running[ended] = 0.0

    def pop(self) -> tuple[float, float, int]:
        n = len(self.returns)
        out = (float(np.mean(self.returns)) if n else float("nan"),
               float(np.mean(self.goals)) if n else float("nan"), n)
        self.returns, self.goals = [], []
        return out


def random_policy(env: SpicedVectorEnv, args) -> tuple[float, float, int]:
    stats = EpisodeStats(env.num_envs)
    _, infos = env.reset(seed=args.seed + 1)
    env.action_space.seed(args.seed)
    live = infos["live"]
    for _ in range(args.random_iterations * args.num_steps):
        _, reward, term, trunc, infos = env.step(env.action_space.sample())
        stats.add(reward, term, trunc, live, infos["goal_reached"])
        live = infos["live"]
    return stats.pop()


def main() -> None:
    args = parse_args()
    torch.set_num_threads(args.threads)
    import numba

    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    torch.manual_seed(args.seed)
    env = make_env(args)
    n, t_len = args.num_envs, args.num_steps
    batch_size = n * t_len
    minibatch_size = batch_size // args.num_minibatches
    iterations = max(1, args.total_timesteps // batch_size)
    nvec = env.single_action_space.nvec.tolist()
    obs_dim = env.single_observation_space.shape[0]

    rand_return, rand_goal, rand_n = random_policy(env, args)
    print(f"random policy: return {rand_return:.3f}, goal rate {rand_goal:.3f} "
          f"({rand_n} episodes)", flush=True)

    agent = Agent(obs_dim, nvec)
    norm = ObsNorm(obs_dim)
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)
    obs_buf = torch.zeros((t_len, n, obs_dim))
    act_buf = torch.zeros((t_len, n, len(nvec)), dtype=torch.long)
    logp_buf, rew_buf, done_buf, val_buf, live_buf = (torch.zeros((t_len, n)) for _ in range(5))

    stats = EpisodeStats(n)
    next_obs, infos = env.reset(seed=args.seed)
    next_live = infos["live"]
    start, curve = time.time(), []
    for iteration in range(1, iterations + 1):
        frac = 1.0 - (iteration - 1.0) / iterations
        optimizer.param_groups[0]["lr"] = frac * args.learning_rate
        for step in range(t_len):
            norm.update(next_obs[next_live])
            obs_t = norm(next_obs)
            obs_buf[step], live_buf[step] = obs_t, torch.as_tensor(next_live, dtype=torch.float32)
            with torch.no_grad():
                action, logprob, _, value = agent.get_action_and_value(obs_t)
            act_buf[step], logp_buf[step], val_buf[step] = action, logprob, value
            dist_before = goal_distance_m(next_obs)
            next_obs, reward, term, trunc, infos = env.step(action.numpy())
            stats.add(reward, term, trunc, next_live, infos["goal_reached"])
            shaped = reward.copy()
            # Progress toward the goal while the agent stays in the episode (a reached goal
            # ends it at the goal: the remaining distance is at most the goal radius).
            going_on = next_live & ~(term | trunc)
            progress = dist_before - goal_distance_m(next_obs)
            shaped += args.shaping_coef * np.where(going_on, progress, 0.0)
            if "final_obs" in infos and trunc.any():
                final = norm(infos["final_obs"][trunc])
                with torch.no_grad():
                    shaped[trunc] += args.gamma * agent.get_value(final).numpy()
            rew_buf[step] = torch.as_tensor(shaped, dtype=torch.float32)
            done_buf[step] = torch.as_tensor(term | trunc, dtype=torch.float32)
            next_live = infos["live"]

        with torch.no_grad():
            next_value = agent.get_value(norm(next_obs))
            advantages = torch.zeros_like(rew_buf)
            last = torch.zeros(n)
            for t in reversed(range(t_len)):
                value_next = next_value if t == t_len - 1 else val_buf[t + 1]
                keep = 1.0 - done_buf[t]
                delta = rew_buf[t] + args.gamma * value_next * keep - val_buf[t]
                last = delta + args.gamma * args.gae_lambda * keep * last
                advantages[t] = last
            returns = advantages + val_buf

        b_obs, b_act = obs_buf.reshape(-1, obs_dim), act_buf.reshape(-1, len(nvec))
        b_logp, b_adv, b_ret = logp_buf.reshape(-1), advantages.reshape(-1), returns.reshape(-1)
        b_val, b_live = val_buf.reshape(-1), live_buf.reshape(-1)
        live_idx = torch.nonzero(b_live > 0).squeeze(-1)  # the live mask: live rows only
        mb = max(1, min(minibatch_size, len(live_idx) // args.num_minibatches))
        for _ in range(args.update_epochs):
            perm = live_idx[torch.randperm(len(live_idx))]
            for s in range(0, len(perm), mb):
                idx = perm[s:s + mb]
                _, newlogp, entropy, newvalue = agent.get_action_and_value(b_obs[idx], b_act[idx])
                ratio = (newlogp - b_logp[idx]).exp()
                adv = b_adv[idx]
                adv = (adv - adv.mean()) / (adv.std() + 1e-8) if len(idx) > 1 else adv
                pg_loss = torch.max(-adv * ratio,
                                    -adv * ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef))
                v_clipped = b_val[idx] + (newvalue - b_val[idx]).clamp(-args.clip_coef,
                                                                       args.clip_coef)
                v_loss = 0.5 * torch.max((newvalue - b_ret[idx]) ** 2,
                                         (v_clipped - b_ret[idx]) ** 2)
                loss = (pg_loss.mean() - args.ent_coef * entropy.mean()
                        + args.vf_coef * v_loss.mean())
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                optimizer.step()

        mean_return, goal_rate, episodes = stats.pop()
        global_step = iteration * batch_size
        sps = int(global_step / (time.time() - start))
        curve.append({"global_step": global_step, "return": mean_return, "goal_rate": goal_rate,
                      "episodes": episodes, "live_fraction": float(b_live.mean())})
        print(f"iteration {iteration}/{iterations} step {global_step} return {mean_return:.3f} "
              f"goal rate {goal_rate:.3f} ({episodes} episodes) live "
              f"{float(b_live.mean()):.2f} SPS {sps}", flush=True)

    tail = curve[-max(1, len(curve) // 10):]
    summary = {"random_return": rand_return, "random_goal_rate": rand_goal,
               "final_return": float(np.nanmean([c["return"] for c in tail])),
               "final_goal_rate": float(np.nanmean([c["goal_rate"] for c in tail])),
               "iterations": iterations, "global_step": iterations * batch_size,
               "seconds": time.time() - start}
    print("summary " + json.dumps(summary), flush=True)


if __name__ == "__main__":
    main()
