"""Networks: pooling ignores padding and order, LSTM state resets at episode starts."""

from __future__ import annotations

import pytest
import torch

from experiments.training import policy
from experiments.training.policy import (
    ROAD_CLASSES,
    BCNetwork,
    Encoders,
    ObsSlices,
    RecurrentActorCritic,
    parameter_count,
)
from sim.core.observe import LAYOUT

SLICES = ObsSlices(ego_dim=11, num_partners=5, partner_dim=7, num_roads=6, road_dim=7)
BINS = (5, 5, 9)


def _obs(n: int, partners: int = 3, roads: int = 4) -> torch.Tensor:
    torch.manual_seed(0)
    obs = torch.zeros(n, SLICES.obs_dim)
    obs[:, :11] = torch.randn(n, 11)
    p = obs[:, SLICES.partners_start : SLICES.roads_start].view(n, 5, 7)
    p[:, :partners] = torch.randn(n, partners, 7)
    r = obs[:, SLICES.roads_start :].view(n, 6, 7)
    r[:, :roads, :6] = torch.randn(n, roads, 6)
    r[:, :roads, 6] = torch.randint(0, 3, (n, roads)).float()
    return obs


def masked_max(features: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
    """The dense reference of the pooled encoders: max over rows [B, N, W] where `present`
    [B, N]; zeros when no row is present."""
    filled = features.masked_fill(~present[..., None], float("-inf"))
    pooled = filled.max(dim=1).values
    return torch.where(torch.isfinite(pooled), pooled, torch.zeros_like(pooled))


def test_masked_max():
    x = torch.tensor([[[1.0, -5.0], [3.0, -1.0], [100.0, 100.0]]])
    present = torch.tensor([[True, True, False]])
    torch.testing.assert_close(masked_max(x, present), torch.tensor([[3.0, -1.0]]))
    torch.testing.assert_close(masked_max(x, torch.zeros_like(present)), torch.zeros(1, 2))


def _dense_encoders(enc: Encoders, obs: torch.Tensor) -> torch.Tensor:
    """The encoders written plainly: every row through the MLPs, then a masked max."""
    ego, partners, roads = enc.slices.split(obs)
    road_class = roads[..., -1].round().long().clamp(0, ROAD_CLASSES - 1)
    road_in = torch.cat([roads[..., :-1],
                         torch.nn.functional.one_hot(road_class, ROAD_CLASSES).float()], -1)
    return torch.cat([enc.ego(ego), masked_max(enc.partner(partners), partners.abs().sum(-1) > 0),
                      masked_max(enc.road(road_in), roads.abs().sum(-1) > 0)], -1)


def test_encoders_equal_the_dense_masked_max_with_the_same_gradient():
    torch.manual_seed(3)
    enc = Encoders(SLICES, 16)
    obs = _obs(6)
    obs[2, SLICES.partners_start :] = 0.0  # an agent with no partners and no roads
    fast, dense = enc(obs), _dense_encoders(enc, obs)
    torch.testing.assert_close(fast, dense)
    assert (fast[2, 16:] == 0).all() and fast[:, 16:].abs().sum() > 0
    weights = torch.randn_like(fast)  # a loss that weighs every channel differently
    grads_fast = torch.autograd.grad((fast * weights).sum(), list(enc.parameters()))
    grads_dense = torch.autograd.grad((dense * weights).sum(), list(enc.parameters()))
    for a, b in zip(grads_fast, grads_dense, strict=True):
        torch.testing.assert_close(a, b)
    with torch.no_grad():
        torch.testing.assert_close(enc(obs), dense)
    # Nothing present anywhere: zeros, and the backward pass still runs.
    empty = torch.zeros(3, SLICES.obs_dim)
    out = enc(empty)
    out.sum().backward()
    assert (out[:, 16:] == 0).all()


@pytest.mark.parametrize("chunk_rows", [7, 16_384])
@pytest.mark.parametrize("sparse_below", [0.0, 1.0])
def test_encoders_in_chunks_and_sparse_chunks_equal_the_dense_reference(monkeypatch, chunk_rows,
                                                                       sparse_below):
    # Chunks of 7 rows hold one group of partners or roads each, so every group is its own
    # chunk (the empty one and the last included); sparse_below 1.0 sends every chunk with a
    # padded row down the present-rows-only path, 0.0 none.
    monkeypatch.setattr(policy, "FUSED_ON_CPU", False)  # the torch path (CUDA's)
    monkeypatch.setattr(policy, "CHUNK_ROWS", chunk_rows)
    monkeypatch.setattr(policy, "SPARSE_BELOW", sparse_below)
    torch.manual_seed(4)
    enc = Encoders(SLICES, 16)
    obs = _obs(5, partners=2, roads=5)
    obs[3, SLICES.partners_start :] = 0.0
    out, dense = enc(obs), _dense_encoders(enc, obs)
    torch.testing.assert_close(out, dense)
    grads = torch.autograd.grad(out.square().sum(), list(enc.parameters()))
    dense_grads = torch.autograd.grad(dense.square().sum(), list(enc.parameters()))
    for a, b in zip(grads, dense_grads, strict=True):
        torch.testing.assert_close(a, b)


def test_bc_output_ignores_partner_order_and_padding():
    net = BCNetwork(SLICES, BINS, width=16, hidden=32).eval()
    obs = _obs(4)
    shuffled = obs.clone()
    p = shuffled[:, SLICES.partners_start : SLICES.roads_start].view(4, 5, 7)
    p[:, [0, 1, 2]] = p[:, [2, 0, 1]].clone()
    for a, b in zip(net(obs), net(shuffled), strict=True):
        torch.testing.assert_close(a, b)
    assert [t.shape for t in net(obs)] == [(4, 5), (4, 5), (4, 9)]


def test_paper_sizes():
    full = ObsSlices(11, 31, 7, 128, 7)
    assert full.obs_dim == 1124
    assert 600_000 < parameter_count(BCNetwork(full, (51, 51, 127))) < 800_000
    assert 600_000 < parameter_count(RecurrentActorCritic(full, (51, 51, 127), "paper")) < 750_000
    assert parameter_count(RecurrentActorCritic(full, (51, 51, 127), "cpu")) < 250_000


def test_unroll_equals_stepping_and_resets_at_episode_start():
    torch.manual_seed(1)
    net = RecurrentActorCritic(SLICES, BINS, "cpu")
    steps, n = 5, 3
    obs = torch.stack([_obs(n) + 0.1 * t for t in range(steps)])
    starts = torch.zeros(steps, n)
    starts[3, 1] = 1.0
    starts[1, 2] = 1.0  # resets at two different steps: three LSTM segments
    state = (torch.randn(n, net.lstm_size), torch.randn(n, net.lstm_size))
    logits, values, final = net.unroll(obs, state, starts)
    s = state
    for t in range(steps):
        step_logits, step_value, s = net.step(obs[t], s, starts[t])
        torch.testing.assert_close(step_value, values[t])
        for a, b in zip(step_logits, logits, strict=True):
            torch.testing.assert_close(a, b[t])
    torch.testing.assert_close(s[0], final[0])
    # After the reset at t=3, agent 1's outputs do not depend on its state before the reset.
    other = (state[0].clone(), state[1].clone())
    other[0][1] += 5.0
    _, values_other, _ = net.unroll(obs, other, starts)
    assert not torch.allclose(values_other[:3, 1], values[:3, 1])
    torch.testing.assert_close(values_other[3:, 1], values[3:, 1])


def test_slices_follow_the_simulator_layout():
    slices = ObsSlices.from_layout(LAYOUT)
    assert slices.obs_dim == LAYOUT.dim == 1124
    assert (slices.partners_start, slices.roads_start) == (LAYOUT.partner_slice.start,
                                                           LAYOUT.road_slice.start)


def test_networks_accept_an_empty_batch():
    # A scene set with no policy agent (e.g. no SDC in human-replay) gives zero rows.
    net = BCNetwork(SLICES, BINS, width=16, hidden=32)
    assert [t.shape for t in net(torch.zeros(0, SLICES.obs_dim))] == [(0, 5), (0, 5), (0, 9)]


def test_checkpoints_of_the_lstm_cell_core_still_load():
    # Until the recurrent core became nn.LSTM it was an nn.LSTMCell with the same weights.
    torch.manual_seed(2)
    net = RecurrentActorCritic(SLICES, BINS, "cpu")
    cell = torch.nn.LSTMCell(net.lstm.input_size, net.lstm.hidden_size)
    old = {k: v for k, v in net.state_dict().items() if not k.startswith("lstm.")}
    old |= {f"lstm.{k}": v for k, v in cell.state_dict().items()}
    net.load_state_dict(old)
    obs, start = _obs(4), torch.zeros(4)
    state = (torch.randn(4, net.lstm_size), torch.randn(4, net.lstm_size))
    _, _, (h, c) = net.step(obs, state, start)
    with torch.no_grad():
        x = net.shared(net.encoders(obs))
        expected = cell(x, state)
    torch.testing.assert_close(h, expected[0])
    torch.testing.assert_close(c, expected[1])
