"""Forward + backward of the update's LSTM over one 32-step window of 128 sequences (the cpu
preset's 4,096-transition minibatch; input and hidden 128), with half the rows starting an
episode at a random step, unrolled five ways; each is checked against today's
(`RecurrentActorCritic.unroll`: one `nn.LSTM` call per segment between episode starts).

  segments   today's: one call per segment, the state of rows that start zeroed between them
  step loop  the input projection once, then a Python `addmm` step per time step
  packed     every (row, segment) its own sequence, one call on a PackedSequence
  padded     the same sequences padded to the longest, one call (padding computed)
  no resets  one call, no episode starts at all: the floor of any reset-aware fusion

Usage: python3 lstm_unroll.py (one thread; prints min and median ms of 12 runs, 3 rounds).
"""

import itertools
import statistics
import time

import torch
import torch.nn as nn
from torch.nn.utils.rnn import pack_padded_sequence, pad_packed_sequence

STEPS, ROWS, FEATURES, HIDDEN = 32, 128, 128, 128


def segments(lstm, x, h, c, starts):
    keep = (1.0 - starts)[..., None]
    resets = (starts[1:] != 0).any(dim=1).nonzero().squeeze(1) + 1
    bounds = [0, *resets.tolist(), x.shape[0]]
    pieces = x.split([b - a for a, b in itertools.pairwise(bounds)])
    h, c, outs = h[None], c[None], []
    for start, piece in zip(bounds[:-1], pieces, strict=True):
        out, (h, c) = lstm(piece, (h * keep[start], c * keep[start]))
        outs.append(out)
    return torch.cat(outs), h[0], c[0]


def step_loop(lstm, x, h, c, starts):
    keep = (1.0 - starts)[..., None]
    projected = nn.functional.linear(x, lstm.weight_ih_l0, lstm.bias_ih_l0 + lstm.bias_hh_l0)
    w_hh = lstm.weight_hh_l0.t()
    outs = []
    for t in range(x.shape[0]):
        h, c = h * keep[t], c * keep[t]
        i, f, g, o = torch.addmm(projected[t], h, w_hh).chunk(4, 1)
        c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
        h = torch.sigmoid(o) * torch.tanh(c)
        outs.append(h)
    return torch.stack(outs), h, c


def _layout(starts):
    """Segment of every (t, row), its first index per row, count per row, slot in [L, S]."""
    steps, rows = starts.shape
    later = starts != 0
    later[0] = False
    in_row = later.long().cumsum(0)
    per_row = in_row[-1] + 1
    first = per_row.cumsum(0) - per_row
    seg = first[None, :] + in_row
    n_seg = int(per_row.sum())
    t = torch.arange(steps)[:, None].expand(steps, rows)
    seg_start = torch.full((n_seg,), steps).scatter_reduce(0, seg.reshape(-1), t.reshape(-1),
                                                           "amin")
    lengths = torch.bincount(seg.reshape(-1), minlength=n_seg)
    slot = ((t - seg_start[seg]) * n_seg + seg).reshape(-1)
    return first, per_row, n_seg, lengths, slot


def _sequences(x, h, c, starts):
    first, per_row, n_seg, lengths, slot = _layout(starts)
    longest = int(lengths.max())
    padded = x.new_zeros(longest * n_seg, x.shape[-1]).index_copy(
        0, slot, x.reshape(-1, x.shape[-1])).reshape(longest, n_seg, -1)
    keep0 = (1.0 - starts[0])[:, None]
    h0 = h.new_zeros(n_seg, h.shape[-1]).index_copy(0, first, h * keep0)
    c0 = c.new_zeros(n_seg, c.shape[-1]).index_copy(0, first, c * keep0)
    return padded, h0, c0, lengths, slot, first + per_row - 1


def packed(lstm, x, h, c, starts):
    padded, h0, c0, lengths, slot, last = _sequences(x, h, c, starts)
    out, (hn, cn) = lstm(pack_padded_sequence(padded, lengths, enforce_sorted=False),
                         (h0[None], c0[None]))
    out, _ = pad_packed_sequence(out, total_length=padded.shape[0])
    y = out.reshape(-1, out.shape[-1]).index_select(0, slot).reshape(*starts.shape, -1)
    return y, hn[0].index_select(0, last), cn[0].index_select(0, last)


def padded_call(lstm, x, h, c, starts):
    padded, h0, c0, _, slot, _ = _sequences(x, h, c, starts)
    out, _ = lstm(padded, (h0[None], c0[None]))
    y = out.reshape(-1, out.shape[-1]).index_select(0, slot).reshape(*starts.shape, -1)
    return y, None, None


def main() -> None:
    torch.manual_seed(0)
    torch.set_num_threads(1)
    lstm = nn.LSTM(FEATURES, HIDDEN)
    starts = torch.zeros(STEPS, ROWS)
    for row in range(ROWS):
        if torch.rand(()) < 0.5:
            starts[torch.randint(1, STEPS, ()), row] = 1.0
    x0, h0, c0 = torch.randn(STEPS, ROWS, FEATURES), torch.randn(ROWS, HIDDEN), torch.randn(
        ROWS, HIDDEN)
    variants = {"segments": segments, "step loop": step_loop, "packed": packed,
                "padded": padded_call}
    reference = segments(lstm, x0, h0, c0, starts)[0]
    for name, fn in variants.items():
        assert torch.allclose(fn(lstm, x0, h0, c0, starts)[0], reference, atol=1e-5), name
    print(f"{int((starts[1:] != 0).any(dim=1).sum()) + 1} segments; outputs agree")
    runs = [*variants.items(), ("no resets", segments)]
    for _ in range(3):
        for name, fn in runs:
            s = torch.zeros_like(starts) if name == "no resets" else starts
            times = []
            for _ in range(12):
                x = x0.clone().requires_grad_()
                t0 = time.perf_counter()
                fn(lstm, x, h0, c0, s)[0].sum().backward()
                times.append(1e3 * (time.perf_counter() - t0))
            print(f"{name:10s} min {min(times):6.1f} ms  median {statistics.median(times):6.1f} ms")


if __name__ == "__main__":
    main()
