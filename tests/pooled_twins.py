"""Plain numpy twins of `experiments.training.pooled_kernel`'s numba kernels, for equivalence tests:
whole-array operations (one-hot matrix product, vectorised layer norm, masked argmax)
instead of per-row loops."""

from __future__ import annotations

import numpy as np


def first_layer_norm_relu_np(rows, n_direct, class_column, table, w1, ln_weight, ln_bias,
                             eps):
    """rows [B, N, F] -> (out [B * N, W] with zeros on absent rows, present [B * N])."""
    flat = rows.reshape(-1, rows.shape[-1]).astype(np.float64)
    present = np.any(flat != 0.0, axis=1)
    if class_column >= 0:
        classes = np.clip(np.rint(flat[:, class_column]), 0, table.shape[0] - 1).astype(int)
    else:
        classes = np.zeros(flat.shape[0], int)
    one_hot = np.eye(table.shape[0])[classes]
    h = flat[:, :n_direct] @ w1.astype(np.float64) + one_hot @ table.astype(np.float64)
    mean = h.mean(axis=1, keepdims=True)
    var = ((h - mean) ** 2).mean(axis=1, keepdims=True)
    out = np.maximum((h - mean) / np.sqrt(var + eps) * ln_weight + ln_bias, 0.0)
    return np.where(present[:, None], out, 0.0), present


def group_max_np(values, present, groups):
    """values [B * N, W], present [B * N] -> (best [B, W] with -inf for empty groups,
    best_row [B, W]: the first row of the group holding the max, 0 for empty groups)."""
    per_group = values.shape[0] // groups
    v = np.where(present[:, None], values, -np.inf).reshape(groups, per_group, -1)
    best = v.max(axis=1)
    best_row = np.argmax(v, axis=1)  # the first maximal row; 0 where everything is -inf
    return best, best_row


def winner_rows_np(rows, best_row):
    """rows [B, N, F], best_row [B, W] -> (x [U, F], slot [B, W]) with x[slot] the winners:
    each group's distinct winners via np.unique, groups one after the other."""
    xs, slots, offset = [], np.zeros_like(best_row), 0
    for g in range(best_row.shape[0]):
        distinct, inverse = np.unique(best_row[g], return_inverse=True)
        xs.append(rows[g, distinct])
        slots[g] = offset + inverse
        offset += distinct.size
    return np.concatenate(xs), slots
