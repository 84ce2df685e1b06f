"""PPO and anchor losses against hand-worked numbers (worked out in the comments)."""

from __future__ import annotations

import math

import pytest
import torch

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


def t(*values):
    return torch.tensor(values, dtype=torch.float64)


def test_gae_by_hand():
    # gamma 0.9, lambda 0.8, bootstrap 0.2:
    # d2 = 2 + .9*.2 - .3 = 1.88; d1 = 0 + .9*.3 - .4 = -.13; d0 = 1 + .9*.4 - .5 = .86
    # A2 = 1.88; A1 = -.13 + .72*1.88 = 1.2236; A0 = .86 + .72*1.2236 = 1.740992
    rewards, values = t(1, 0, 2)[:, None], t(0.5, 0.4, 0.3)[:, None]
    adv, ret = gae(rewards, values, torch.zeros_like(rewards), t(0.2), 0.9, 0.8)
    torch.testing.assert_close(adv[:, 0], t(1.740992, 1.2236, 1.88))
    torch.testing.assert_close(ret, adv + values)


def test_gae_stops_at_episode_end():
    # done after step 1: d1 = 0 - .4 = -.4, A1 = -.4 (no bootstrap from step 2);
    # A0 = .86 + .72*(-.4) = .572; A2 = 1.88 as before.
    rewards, values = t(1, 0, 2)[:, None], t(0.5, 0.4, 0.3)[:, None]
    dones = t(0, 1, 0)[:, None]
    adv, _ = gae(rewards, values, dones, t(0.2), 0.9, 0.8)
    torch.testing.assert_close(adv[:, 0], t(0.572, -0.4, 1.88))


def test_gae_bootstraps_a_truncated_transition_from_its_final_value():
    # Step 1 is cut by a time limit, its last observation worth 0.7 (the next row belongs to
    # a new episode): d1 = 0 + .9*.7 - .4 = .23, A1 = .23 (nothing flows back across the cut);
    # A0 = .86 + .72*.23 = 1.0256; A2 = 1.88 as before. A terminated step 1 gives -.4 instead.
    rewards, values = t(1, 0, 2)[:, None], t(0.5, 0.4, 0.3)[:, None]
    dones, finals = t(0, 1, 0)[:, None], t(0, 0.7, 0)[:, None]
    adv, ret = gae(rewards, values, dones, t(0.2), 0.9, 0.8, finals)
    torch.testing.assert_close(adv[:, 0], t(1.0256, 0.23, 1.88))
    torch.testing.assert_close(ret, adv + values)


def test_clipped_surrogate_by_hand():
    # sample 0: ratio .8/.5 = 1.6, A = 2 -> min(3.2, 1.2*2) = 2.4
    # sample 1: ratio .25/.5 = .5, A = -1 -> min(-.5, .8*-1) = -.8
    # sample 2 is masked out. loss = -(2.4 - .8)/2 = -.8
    new, old = torch.log(t(0.8, 0.25, 0.9)), torch.log(t(0.5, 0.5, 0.1))
    loss = clipped_surrogate(new, old, t(2, -1, 100), 0.2, t(1, 1, 0))
    assert loss.item() == pytest.approx(-0.8)
    assert clip_fraction(new, old, 0.2, t(1, 1, 0)).item() == pytest.approx(1.0)
    assert clip_fraction(new, new, 0.2, t(1, 1, 1)).item() == 0.0


def test_clipped_value_loss_by_hand():
    # sample 0: (1-2)^2 = 1, clipped v = .5+.2 = .7 -> (.7-2)^2 = 1.69 -> 1.69
    # sample 1: (0-.6)^2 = .36, clipped v = .5-.2 = .3 -> (.3-.6)^2 = .09 -> .36
    # 0.5 * (1.69 + .36) / 2 = .5125
    loss = clipped_value_loss(t(1.0, 0.0), t(0.5, 0.5), t(2.0, 0.6), 0.2, t(1, 1))
    assert loss.item() == pytest.approx(0.5125)


def test_entropy_by_hand():
    # a uniform head over 4 bins (ln 4) plus a uniform head over 2 (ln 2) = ln 8
    logits = [torch.zeros(3, 4, dtype=torch.float64), torch.zeros(3, 2, dtype=torch.float64)]
    assert entropy(logits, t(1, 1, 1)).item() == pytest.approx(math.log(8))


def test_kl_to_anchor_by_hand():
    # anchor (.5, .5), policy (.25, .75): .5 ln 2 + .5 ln(2/3) = .143841
    anchor = [torch.log(t(0.5, 0.5))[None]]
    policy = [torch.log(t(0.25, 0.75))[None]]
    assert kl_to_anchor(anchor, policy, t(1)).item() == pytest.approx(
        0.5 * math.log(2) + 0.5 * math.log(2 / 3))


def test_kl_is_zero_at_the_anchor_and_its_gradient_points_to_it():
    torch.manual_seed(0)
    anchor = [torch.randn(8, 5, dtype=torch.float64), torch.randn(8, 3, dtype=torch.float64)]
    mask = torch.ones(8, dtype=torch.float64)
    same = [a.clone() + 3.0 for a in anchor]  # logits shifted by a constant: same distribution
    assert kl_to_anchor(anchor, same, mask).item() == pytest.approx(0.0, abs=1e-12)
    policy = [torch.randn(8, 5, dtype=torch.float64, requires_grad=True),
              torch.randn(8, 3, dtype=torch.float64, requires_grad=True)]
    kl = kl_to_anchor(anchor, policy, mask)
    kl.backward()
    for a, p in zip(anchor, policy, strict=True):
        # d KL / d logits = softmax(policy) - softmax(anchor): descent moves pi toward the anchor
        expected = (torch.softmax(p, -1) - torch.softmax(a, -1)) / 8
        torch.testing.assert_close(p.grad, expected.detach())
    stepped = [(p - 1.0 * p.grad).detach() for p in policy]
    assert kl_to_anchor(anchor, stepped, mask) < kl


def test_masked_mean_ignores_masked_and_handles_empty():
    assert masked_mean(t(1, 2, 100), t(1, 1, 0)).item() == 1.5
    assert masked_mean(t(5, 6), t(0, 0)).item() == 0.0


def test_log_prob_of_joint_actions():
    logits = [torch.log(t(0.2, 0.8))[None].repeat(2, 1), torch.log(t(0.5, 0.25, 0.25))[None]
              .repeat(2, 1)]
    actions = torch.tensor([[1, 0], [0, 2]])
    torch.testing.assert_close(log_prob(logits, actions),
                               torch.log(t(0.8 * 0.5, 0.2 * 0.25)))
