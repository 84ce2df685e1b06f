"""The fused pooled-encoder kernels equal their numpy twins, and the fused path of the
encoders equals the torch path, values and gradients."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from experiments.training import policy
from experiments.training.pooled_kernel import (
    first_layer_norm_relu,
    fused_pooled_max,
    group_max,
    winner_rows,
)
from tests.pooled_twins import first_layer_norm_relu_np, group_max_np, winner_rows_np


def _rows(rng, groups, per_group, features, present_share, classes):
    rows = rng.standard_normal((groups, per_group, features)).astype(np.float32)
    if classes:
        # Out-of-range and fractional classes too: they are rounded and clamped.
        rows[..., -1] = (rng.integers(-1, classes + 2, (groups, per_group))
                         + rng.uniform(-0.4, 0.4, (groups, per_group)))
    rows[rng.random((groups, per_group)) >= present_share] = 0.0
    rows[0] = 0.0  # a group without any present row
    return rows


@pytest.mark.parametrize("classes", [0, 7])
@pytest.mark.parametrize("present_share", [0.25, 0.9])
def test_first_layer_norm_relu_equals_its_twin(classes, present_share):
    rng = np.random.default_rng(classes + int(10 * present_share))
    groups, per_group, features, width = 9, 11, 7, 16
    # A strided view, as the observations give it: each group's rows inside a wider record.
    record = np.zeros((groups, per_group * features + 5), np.float32)
    rows = record[:, 3 : 3 + per_group * features].reshape(groups, per_group, features)
    rows[:] = _rows(rng, groups, per_group, features, present_share, classes)
    n_direct = features - 1 if classes else features
    table = rng.standard_normal((max(classes, 1), width)).astype(np.float32)
    w1 = rng.standard_normal((n_direct, width)).astype(np.float32)
    ln_w, ln_b = (rng.standard_normal(width).astype(np.float32) for _ in range(2))
    out = np.full((groups * per_group, width), np.nan, np.float32)
    present = np.zeros(groups * per_group, np.bool_)
    column = n_direct if classes else -1
    first_layer_norm_relu(rows, n_direct, column, table, w1, ln_w, ln_b, np.float32(1e-5),
                          out, present)
    want, want_present = first_layer_norm_relu_np(rows, n_direct, column, table, w1, ln_w,
                                                  ln_b, 1e-5)
    np.testing.assert_array_equal(present, want_present)
    assert 0 < present.sum() < present.size
    np.testing.assert_allclose(out, want, rtol=1e-4, atol=1e-5)


def test_group_max_equals_its_twin_ties_and_empty_groups_included():
    rng = np.random.default_rng(5)
    groups, per_group, width = 6, 10, 8
    values = rng.integers(-3, 3, (groups * per_group, width)).astype(np.float32)  # many ties
    present = rng.random(groups * per_group) < 0.6
    present[2 * per_group : 3 * per_group] = False
    best = np.zeros((groups, width), np.float32)
    best_row = np.full((groups, width), -1, np.int64)
    group_max(values, present, best, best_row)
    want, want_row = group_max_np(values, present, groups)
    np.testing.assert_array_equal(best, want)
    np.testing.assert_array_equal(best_row, want_row)
    assert np.isneginf(best[2]).all() and (best_row[2] == 0).all()


@pytest.mark.parametrize("classes", [0, 7])
def test_fused_pooled_max_is_the_mlp_max_without_the_last_bias(monkeypatch, classes):
    monkeypatch.setattr("experiments.training.pooled_kernel.CHUNK_ROWS", 20)  # several chunks
    torch.manual_seed(2)
    rng = np.random.default_rng(2)
    features = 7
    mlp = policy.stream_mlp(features - 1 + classes if classes else features, 12)
    rows = torch.from_numpy(_rows(rng, 7, 5, features, 0.5, classes))
    best, best_row = fused_pooled_max(mlp, rows, classes)
    with torch.no_grad():
        h = policy.run_stream(mlp, rows.reshape(-1, features), classes).view(7, 5, 12)
    present = rows.abs().amax(-1) > 0
    h = (h - mlp[-1].bias).masked_fill(~present[..., None], -torch.inf)
    torch.testing.assert_close(best, h.max(dim=1).values, rtol=1e-5, atol=1e-5)
    taken = h.gather(1, best_row[:, None, :])[:, 0]
    torch.testing.assert_close(taken, best, rtol=1e-5, atol=1e-5)
    assert torch.isneginf(best[0]).all()


@pytest.mark.parametrize("classes", [0, 7])
def test_fused_and_torch_paths_of_pooled_encoding_agree(monkeypatch, classes):
    torch.manual_seed(3)
    rng = np.random.default_rng(3)
    features = 7
    mlp = policy.stream_mlp(features - 1 + classes if classes else features, 16)
    rows = torch.from_numpy(_rows(rng, 6, 9, features, 0.6, classes))
    results = {}
    for fused in (True, False):
        monkeypatch.setattr(policy, "FUSED_ON_CPU", fused)
        out = policy.pooled_encoding(mlp, rows, classes)
        grads = torch.autograd.grad((out * torch.arange(16.0)).sum(), list(mlp.parameters()))
        with torch.no_grad():
            inference = policy.pooled_encoding(mlp, rows, classes)
        results[fused] = (out.detach(), inference, grads)
    (out_f, inf_f, grads_f), (out_t, inf_t, grads_t) = results[True], results[False]
    torch.testing.assert_close(out_f, out_t)
    torch.testing.assert_close(inf_f, inf_t, rtol=1e-5, atol=1e-5)
    assert (out_f[0] == 0).all() and out_f[1:].abs().sum() > 0
    for a, b in zip(grads_f, grads_t, strict=True):
        torch.testing.assert_close(a, b)


def test_winner_rows_gather_each_groups_distinct_winners_once():
    rng = np.random.default_rng(6)
    rows = torch.from_numpy(rng.standard_normal((5, 9, 4)).astype(np.float32))
    best_row = torch.from_numpy(rng.integers(0, 3, (5, 8)))  # few distinct rows per group
    best_row[2] = 7
    x, slot = winner_rows(rows, best_row)
    want_x, want_slot = winner_rows_np(rows.numpy(), best_row.numpy())
    assert x.shape == want_x.shape  # each distinct winner once
    groups = torch.arange(5)[:, None]
    torch.testing.assert_close(x[slot], rows[groups, best_row])
    torch.testing.assert_close(torch.from_numpy(want_x[want_slot]), rows[groups, best_row])
    empty_x, empty_slot = winner_rows(rows[:0], best_row[:0])
    assert empty_x.shape == (0, 4) and empty_slot.shape == (0, 8)
