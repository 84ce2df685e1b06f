"""PPO and anchor losses as small pure functions (Brax `losses.py` style).

Shapes: T = rollout horizon, N = agents (environments x controlled agents), B = samples in a
minibatch, K = bins of one action head. Every function takes a `mask` (1.0 where a sample counts,
0.0 for transitions of agents that are done or absent) and averages over counted samples only.

The total loss of DESIGN section 6:
    L = L_clip + c_v * L_value - c_H * H + lambda * KL(anchor(.|o) || pi(.|o)),
with the KL summed over action heads and averaged over the visited states.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch


def masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of `values` [B] over samples where `mask` [B] is 1; 0 when nothing counts."""
    mask = mask.to(values.dtype)
    return (values * mask).sum() / mask.sum().clamp_min(1.0)


def gae(
    rewards: torch.Tensor, values: torch.Tensor, dones: torch.Tensor,
    bootstrap_value: torch.Tensor, gamma: float, lam: float,
    final_values: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimation.

    rewards, values, dones: [T, N]; `dones[t]` is 1 when the transition at step t ended the
    agent's episode, for any reason (nothing of the next episode is bootstrapped across it).
    bootstrap_value: [N], the value of the observation after the last step. final_values: [T, N]
    or None, the value of the last observation of an episode cut by a time limit, 0 elsewhere: a
    truncated transition bootstraps from it (the agent would have driven on), a terminated one
    (goal, removing collision) from nothing. Returns (advantages [T, N], returns [T, N]) with
    returns = advantages + values.
    """
    horizon = rewards.shape[0]
    advantages = torch.zeros_like(rewards)
    next_advantage = torch.zeros_like(bootstrap_value)
    next_value = bootstrap_value
    for t in reversed(range(horizon)):
        not_done = 1.0 - dones[t]
        continuation = next_value * not_done
        if final_values is not None:
            continuation = continuation + final_values[t]
        delta = rewards[t] + gamma * continuation - values[t]
        next_advantage = delta + gamma * lam * not_done * next_advantage
        advantages[t] = next_advantage
        next_value = values[t]
    return advantages, advantages + values


def clipped_surrogate(logp_new: torch.Tensor, logp_old: torch.Tensor, advantages: torch.Tensor,
                      clip: float, mask: torch.Tensor) -> torch.Tensor:
    """PPO's clipped policy loss (to minimise): -mean(min(r A, clip(r, 1-eps, 1+eps) A)).

    logp_new, logp_old: [B] log-probabilities of the taken joint action (summed over heads).
    """
    ratio = torch.exp(logp_new - logp_old)
    unclipped = ratio * advantages
    clipped = ratio.clamp(1.0 - clip, 1.0 + clip) * advantages
    return -masked_mean(torch.minimum(unclipped, clipped), mask)


def clip_fraction(logp_new: torch.Tensor, logp_old: torch.Tensor, clip: float,
                  mask: torch.Tensor) -> torch.Tensor:
    """Share of counted samples whose probability ratio left [1-eps, 1+eps]."""
    ratio = torch.exp(logp_new - logp_old)
    return masked_mean(((ratio - 1.0).abs() > clip).to(logp_new.dtype), mask)


def clipped_value_loss(values_new: torch.Tensor, values_old: torch.Tensor, returns: torch.Tensor,
                       clip: float, mask: torch.Tensor) -> torch.Tensor:
    """0.5 * mean(max((v - R)^2, (v_old + clip(v - v_old, -eps, eps) - R)^2)); shapes [B]."""
    clipped = values_old + (values_new - values_old).clamp(-clip, clip)
    squared = torch.maximum((values_new - returns) ** 2, (clipped - returns) ** 2)
    return 0.5 * masked_mean(squared, mask)


def entropy(logits: Sequence[torch.Tensor], mask: torch.Tensor) -> torch.Tensor:
    """Entropy of the factorised categorical policy, summed over heads; logits: [B, K_h] each."""
    total = torch.zeros_like(mask, dtype=logits[0].dtype)
    for head in logits:
        logp = torch.log_softmax(head, dim=-1)
        total = total - (logp.exp() * logp).sum(dim=-1)
    return masked_mean(total, mask)


def kl_to_anchor(anchor_logits: Sequence[torch.Tensor], policy_logits: Sequence[torch.Tensor],
                 mask: torch.Tensor) -> torch.Tensor:
    """KL(anchor(.|o) || pi(.|o)) summed over action heads, averaged over counted samples.

    Forward KL from the anchor: it is large where the policy puts little mass on actions the
    human anchor likes, so it keeps the policy covering human behaviour. The anchor's logits
    should be computed without gradients; gradients flow into the policy only.
    """
    total = torch.zeros_like(mask, dtype=policy_logits[0].dtype)
    for anchor, policy in zip(anchor_logits, policy_logits, strict=True):
        log_p_anchor = torch.log_softmax(anchor, dim=-1)
        log_p_policy = torch.log_softmax(policy, dim=-1)
        total = total + (log_p_anchor.exp() * (log_p_anchor - log_p_policy)).sum(dim=-1)
    return masked_mean(total, mask)


def log_prob(logits: Sequence[torch.Tensor], actions: torch.Tensor) -> torch.Tensor:
    """Log-probability [B] of joint discrete actions [B, H] under factorised heads."""
    total = torch.zeros(actions.shape[0], dtype=logits[0].dtype, device=actions.device)
    for h, head in enumerate(logits):
        logp = torch.log_softmax(head, dim=-1)
        total = total + logp.gather(1, actions[:, h : h + 1]).squeeze(1)
    return total
