"""CPU kernels for the max-pooled stream encoders, without autograd.

The partner and road encoders of `experiments.training.policy` compute, for every group of N rows,
the per-channel max over the group's present rows of

    Linear2(ReLU(LayerNorm(Linear1(x))))

In torch the chain is a dozen passes over [P, W] activations (the road class's one-hot,
bias copies, the matmuls, layer norm, ReLU, the padding mask, the max). Here it is three:
1. `first_layer_norm_relu` (numba): per row, the presence test, Linear1 with the class's
   one-hot column looked up instead of multiplied, LayerNorm and ReLU, one row at a time;
2. Linear2's matmul by torch (MKL), without its bias;
3. `group_max` (numba): the max and its row over each group's present rows.
Linear2's bias is added by the caller after the max (adding a constant commutes with max,
exactly, in floating point too). The cpu preset's rollout forward was three quarters road
encoder; this runs that encoder ~1.6x faster at a rollout step of 1024 agents (`spiced
bench train` for the end-to-end figures).

It serves inference (the rollout) and the autograd-free winner search of
`policy.pooled_encoding`; gradients still come from torch, which re-runs the winners.

Conventions (B groups, N rows per group, F raw features, W width, C classes, P = B * N):
- rows [B, N, F] float32, any strides; a row is present unless all F features are zero.
- The first `n_direct` features enter Linear1 as they are. If `class_column` >= 0, that
  feature holds a class index (rounded, clamped to [0, C - 1]) standing for a one-hot block
  of Linear1's input; its contribution is a row of `table`.
- table [C, W]: Linear1's bias plus, for class c, Linear1's weight column of that one-hot
  input (C = 1 and the bias alone without a class feature).
- w1 [n_direct, W]: Linear1's weight on the direct features, transposed (input-major).
- ln_weight, ln_bias [W]: LayerNorm's affine parameters; eps its epsilon.
"""

from __future__ import annotations

import numba
import numpy as np
import torch
from numba import njit, prange


@njit(cache=True, parallel=True, fastmath=True, error_model="numpy")
def first_layer_norm_relu(rows, n_direct, class_column, table, w1, ln_weight, ln_bias, eps,
                          out, present):
    """out [P, W] = ReLU(LayerNorm(Linear1(row))) for present rows, zeros for absent ones;
    present [P] bool. Row i of group g is row g * N + i of the outputs."""
    groups, per_group, features = rows.shape
    width = out.shape[1]
    classes = table.shape[0]
    inv_width = np.float32(1.0) / np.float32(width)
    for g in prange(groups):
        for i in range(per_group):
            p = g * per_group + i
            nonzero = False
            for f in range(features):
                nonzero |= rows[g, i, f] != 0.0
            present[p] = nonzero
            if not nonzero:
                for j in range(width):
                    out[p, j] = 0.0
                continue
            k = 0
            if class_column >= 0:
                k = min(max(int(np.rint(rows[g, i, class_column])), 0), classes - 1)
            for j in range(width):
                out[p, j] = table[k, j]
            for f in range(n_direct):
                x = rows[g, i, f]
                for j in range(width):
                    out[p, j] += x * w1[f, j]
            total = np.float32(0.0)
            for j in range(width):
                total += out[p, j]
            mean = total * inv_width
            var = np.float32(0.0)
            for j in range(width):
                d = out[p, j] - mean
                var += d * d
            inv = np.float32(1.0) / np.sqrt(var * inv_width + eps)
            for j in range(width):
                out[p, j] = max((out[p, j] - mean) * inv * ln_weight[j] + ln_bias[j],
                                np.float32(0.0))


@njit(cache=True, parallel=True, error_model="numpy")
def group_max(values, present, best, best_row):
    """best [B, W] = max over each group's present rows of values [P, W] (-inf for a group
    without any); best_row [B, W] int64 = the row of the group where it was taken (the first
    on ties, 0 for an empty group)."""
    groups, width = best.shape
    per_group = values.shape[0] // groups
    for g in prange(groups):
        for j in range(width):
            best[g, j] = -np.inf
            best_row[g, j] = 0
        for i in range(per_group):
            p = g * per_group + i
            if not present[p]:
                continue
            for j in range(width):
                if values[p, j] > best[g, j]:
                    best[g, j] = values[p, j]
                    best_row[g, j] = i


@njit(cache=True, inline="always")
def _earlier_channel_with_same_row(best_row, g, j):
    """The first channel k < j whose winning row in group g is channel j's, or -1."""
    for k in range(j):
        if best_row[g, k] == best_row[g, j]:
            return k
    return -1


@njit(cache=True, parallel=True)
def count_winners(best_row, counts):
    """counts [B] = the number of distinct rows in each group's best_row [B, W]."""
    groups, width = best_row.shape
    for g in prange(groups):
        n = 0
        for j in range(width):
            if _earlier_channel_with_same_row(best_row, g, j) < 0:
                n += 1
        counts[g] = n


@njit(cache=True, parallel=True)
def gather_winners(rows, best_row, offsets, out, slot):
    """Copy each group's distinct winning rows of rows [B, N, F] to out [U, F], from row
    offsets[g] on (in the order of their first channel); slot [B, W] = the row of `out`
    holding channel j's winner of group g."""
    groups, width = best_row.shape
    features = rows.shape[2]
    for g in prange(groups):
        n = 0
        for j in range(width):
            first = _earlier_channel_with_same_row(best_row, g, j)
            if first >= 0:
                slot[g, j] = slot[g, first]
                continue
            at = offsets[g] + n
            for f in range(features):
                out[at, f] = rows[g, best_row[g, j], f]
            slot[g, j] = at
            n += 1


# Rows per kernel call: a rollout step of 1024 agents' 128 roads in one go (16 MiB of
# activations at width 32); a minibatch's roads in a few.
CHUNK_ROWS = 131_072

# Activation buffers [rows x width] reused across calls: fresh ones of this size cost more in
# page faults than the kernels take. Kept as numpy arrays: torch tensors made under
# inference mode (the rollout) could not be written to by the update afterwards.
_workspace: dict[str, np.ndarray] = {}


def _buffers(rows: int, width: int):
    """Views of the reusable buffers: (hidden [rows, W], out [rows, W], present [rows])."""
    size = rows * width
    if _workspace.get("hidden", np.empty(0)).size < size:
        _workspace.update(hidden=np.empty(size, np.float32), out=np.empty(size, np.float32),
                          present=np.empty(rows, np.bool_))
    if _workspace["present"].size < rows:
        _workspace["present"] = np.empty(rows, np.bool_)
    return (_workspace["hidden"][:size].reshape(rows, width),
            _workspace["out"][:size].reshape(rows, width), _workspace["present"][:rows])


def fused_pooled_max(mlp, rows, classes: int = 0):
    """The kernels on torch data: `mlp` a Linear - LayerNorm - ReLU - Linear `nn.Sequential`,
    `rows` [B, N, F] a float32 CPU tensor (a view of the observations is fine) whose last
    feature is a class index one-hot encoded over `classes` values (0: no class feature).

    Returns (best [B, W], best_row [B, W] int64) as torch tensors: the max over each group's
    present rows of the MLP's output *without Linear2's bias*, -inf for empty groups, and
    the row where each channel's max was taken.
    """
    first, norm, _, last = mlp
    groups, per_group, features = rows.shape
    width = last.out_features
    n_direct = features - 1 if classes else features
    with torch.no_grad():
        weight = first.weight.detach()
        table = first.bias.detach()[None, :]
        if classes:
            table = table + weight[:, n_direct:].T
        table = table.contiguous().numpy()
        w1 = weight[:, :n_direct].T.contiguous().numpy()
        ln_weight = norm.weight.detach().contiguous().numpy()
        ln_bias = norm.bias.detach().contiguous().numpy()
        w2 = last.weight.detach().T
        best = torch.empty(groups, width)
        best_row = torch.empty(groups, width, dtype=torch.int64)
        raw = rows.detach().numpy()
        step = max(1, CHUNK_ROWS // max(per_group, 1))
        threads = numba.get_num_threads()
        # Follow torch's thread setting (`--threads 1` for runs that share the CPU).
        numba.set_num_threads(max(1, min(torch.get_num_threads(),
                                         numba.config.NUMBA_NUM_THREADS)))
        try:
            for lo in range(0, groups, step):
                hi = min(groups, lo + step)
                hidden, out, present = _buffers((hi - lo) * per_group, width)
                first_layer_norm_relu(raw[lo:hi], n_direct, n_direct if classes else -1,
                                      table, w1, ln_weight, ln_bias, np.float32(norm.eps),
                                      hidden, present)
                torch.mm(torch.from_numpy(hidden), w2, out=torch.from_numpy(out))
                group_max(out, present, best.numpy()[lo:hi], best_row.numpy()[lo:hi])
        finally:
            numba.set_num_threads(threads)
    return best, best_row


def winner_rows(rows, best_row):
    """The distinct winning rows of each group: (x [U, F] float32 tensor, slot [B, W] int64
    tensor with x[slot[g, j]] = rows[g, best_row[g, j]]) for `rows` [B, N, F] on the CPU."""
    counts = np.empty(best_row.shape[0], np.int64)
    best = best_row.numpy()
    count_winners(best, counts)
    offsets = np.zeros_like(counts)
    np.cumsum(counts[:-1], out=offsets[1:])
    x = torch.empty(int(counts.sum()), rows.shape[2])
    slot = torch.empty_like(best_row)
    gather_winners(rows.detach().numpy(), best, offsets, x.numpy(), slot.numpy())
    return x, slot
