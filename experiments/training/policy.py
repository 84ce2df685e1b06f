"""Policy networks: per-stream encoders, the BC anchor network and the recurrent actor-critic.

Observations are flat vectors [B, D] whose slices come from the simulator's observation layout
(`ObsSlices`): an ego block, `num_partners` partner rows of `partner_dim` features and
`num_roads` road rows of `road_dim` features, the road row's last feature being its class
(0 lane, 1 road line, 2 road edge), one-hot encoded over `ROAD_CLASSES` here. Zero-padded rows
(absent partners or roads) are masked out of the max-pool.

Actions are factorised: one categorical head per action axis (e.g. 51 x 51 x 127 bins).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import nn

from experiments.training.pooled_kernel import fused_pooled_max, winner_rows

ROAD_CLASSES = 7


@dataclass(frozen=True)
class ObsSlices:
    """Where each stream lives in the flat observation."""

    ego_dim: int
    num_partners: int
    partner_dim: int
    num_roads: int
    road_dim: int

    @property
    def partners_start(self) -> int:
        return self.ego_dim

    @property
    def roads_start(self) -> int:
        return self.ego_dim + self.num_partners * self.partner_dim

    @property
    def obs_dim(self) -> int:
        return self.roads_start + self.num_roads * self.road_dim

    @classmethod
    def from_layout(cls, layout) -> ObsSlices:
        """From the simulator's `sim.core.observe.ObservationLayout`."""
        return cls(ego_dim=layout.ego_dim, num_partners=layout.partners,
                   partner_dim=layout.partner_dim, num_roads=layout.roads,
                   road_dim=layout.road_dim)

    def split(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """[B, D] -> ego [B, E], partners [B, N_p, F_p], roads [B, N_r, F_r]."""
        ego = obs[:, : self.ego_dim]
        partners = obs[:, self.partners_start : self.roads_start]
        roads = obs[:, self.roads_start : self.obs_dim]
        return (ego, partners.unflatten(1, (self.num_partners, self.partner_dim)),
                roads.unflatten(1, (self.num_roads, self.road_dim)))


def stream_mlp(in_dim: int, width: int) -> nn.Sequential:
    """Linear - LayerNorm - ReLU - Linear, the per-stream encoder of DESIGN section 5."""
    return nn.Sequential(nn.Linear(in_dim, width), nn.LayerNorm(width), nn.ReLU(),
                         nn.Linear(width, width))


def run_stream(mlp: nn.Sequential, rows: torch.Tensor, classes: int = 0) -> torch.Tensor:
    """`mlp` on raw rows [P, F] with the ReLU in place (one full-size buffer fewer); with
    `classes`, the last raw feature is a class index, one-hot encoded (`one_hot_last`)."""
    first, norm, _, last = mlp
    rows = one_hot_last(rows, classes) if classes else rows
    h = nn.functional.linear(rows, first.weight, first.bias)
    h = nn.functional.layer_norm(h, norm.normalized_shape, norm.weight, norm.bias, norm.eps)
    return nn.functional.linear(h.relu_(), last.weight, last.bias)


def one_hot_last(rows: torch.Tensor, classes: int) -> torch.Tensor:
    """Raw rows [P, F] -> [P, F - 1 + classes]: the last feature (a class index, rounded and
    clamped to [0, classes - 1]) as a one-hot."""
    features = rows.shape[1] - 1
    out = torch.zeros(rows.shape[0], features + classes, dtype=rows.dtype, device=rows.device)
    out[:, :features] = rows[:, :features]
    row_class = rows[:, features:].round().long().clamp_(0, classes - 1)
    return out.scatter_(1, row_class.add_(features), 1.0)


# On CPU (float32) the autograd-free part runs in `experiments.training.pooled_kernel`; the torch
# path below serves other devices and dtypes, and is the kernels' reference in the tests.
FUSED_ON_CPU = True

# Rows per chunk of the torch path: 16,384 rows of width 32 are 2 MiB of float32, so a
# chunk's activations stay in cache through Linear - LayerNorm - ReLU - Linear - max. Whole
# batches (up to 524,288 road rows in a minibatch) went through memory at every op and ran
# 2-3x slower on this machine.
CHUNK_ROWS = 16_384


def pooled_encoding(mlp: nn.Sequential, rows: torch.Tensor, classes: int = 0) -> torch.Tensor:
    """Max-pooled encoding [B, W] of B groups of N rows (`rows` [B, N, F], a view is fine;
    with `classes`, each row's last feature is a class index, see `run_stream`).

    Equal to the max over each group's present rows of `mlp(rows)` (a row is present unless
    it is all zeros, i.e. padding; zeros for a group without any). Under autograd, the max's
    gradient reaches only each group's winning row per channel, so the max and its winners
    are found without autograd (fused CPU kernels, or torch in cache-sized chunks), and only
    the distinct winners (at most W per group, typically far fewer than N) are run again
    with autograd. The output is the winners' recomputed values: the same numbers up to float
    rounding, and the same gradient (ties between rows aside, which get the whole gradient on
    one of them).
    """
    batch, per_group, _ = rows.shape
    train = torch.is_grad_enabled() and mlp[0].weight.requires_grad
    if FUSED_ON_CPU and rows.device.type == "cpu" and rows.dtype == torch.float32:
        best, winners = fused_pooled_max(mlp, rows, classes)
        occupied = best[:, :1] > -torch.inf
        if not train:
            return torch.where(occupied, best + mlp[-1].bias.detach(), 0.0)
        x, slot = winner_rows(rows, winners)                                       # [U, F]
    else:
        pooled, winners, occupied = _chunked_max(mlp, rows, classes, train)
        if not train:
            return pooled
        width = winners.shape[1]
        group = torch.arange(batch, device=rows.device)[:, None].expand(-1, width)
        distinct, slot = torch.unique(group * per_group + winners, return_inverse=True)
        x = rows[distinct // per_group, distinct % per_group]                     # [U, F]
    if batch == 0:
        return torch.zeros(0, mlp[-1].out_features, dtype=rows.dtype, device=rows.device)
    h = run_stream(mlp, x, classes)                                               # [U, W]
    return torch.where(occupied, h.gather(0, slot), torch.zeros((), dtype=h.dtype,
                                                                device=h.device))


def _chunked_max(mlp: nn.Sequential, rows: torch.Tensor, classes: int, train: bool):
    """The torch path of `pooled_encoding`'s search: (pooled [B, W] with zeros for empty
    groups, winners [B, W] row indices or None when not `train`, occupied [B, 1])."""
    batch, per_group, features = rows.shape
    width = mlp[-1].out_features
    pooled = torch.zeros(batch, width, dtype=rows.dtype, device=rows.device)
    winners = torch.zeros(batch, width, dtype=torch.long, device=rows.device) if train else None
    occupied = torch.zeros(batch, 1, dtype=torch.bool, device=rows.device)
    step = max(1, CHUNK_ROWS // max(per_group, 1))
    with torch.no_grad():
        for lo in range(0, batch, step):
            chunk = rows[lo : lo + step].reshape(-1, features)
            absent = chunk.abs().amax(dim=1) == 0
            h = encode_rows(mlp, chunk, absent, classes).view(-1, per_group, width)
            absent = absent.view(-1, per_group, 1)
            if train:
                top, at = h.max(dim=1)
                winners[lo : lo + step] = at
            else:
                top = h.amax(dim=1)
            occupied[lo : lo + step] = ~absent.all(dim=1)
            pooled[lo : lo + step] = top.masked_fill_(~occupied[lo : lo + step], 0.0)
    return pooled, winners, occupied


# On CPU, a chunk with fewer present rows than this share runs only its present rows through
# the MLP (partner rows are ~25 % present in self-play; road rows ~75 %, where gathering and
# scattering cost more than the MLP rows they save).
SPARSE_BELOW = 0.5


def encode_rows(mlp: nn.Sequential, rows: torch.Tensor, absent: torch.Tensor,
                classes: int = 0) -> torch.Tensor:
    """`mlp(rows)` [P, W] for rows [P, F], with -inf on the `absent` [P] rows."""
    absent_count = int(absent.sum()) if rows.device.type == "cpu" else 0
    if absent_count > (1.0 - SPARSE_BELOW) * rows.shape[0]:
        keep = (~absent).nonzero().squeeze(1)
        x = rows.index_select(0, keep)
        h = run_stream(mlp, x, classes)
        out = torch.full((rows.shape[0], h.shape[1]), -torch.inf, dtype=h.dtype)
        return out.index_copy_(0, keep, h)
    h = run_stream(mlp, rows, classes)
    # Adding -inf to padded rows: ~8x faster here than a broadcast masked_fill_.
    return h.add_(torch.where(absent, -torch.inf, 0.0)[:, None])


class Encoders(nn.Module):
    """Ego, partner and road encoders; partners and roads max-pooled; output [B, 3 * width]."""

    def __init__(self, slices: ObsSlices, width: int):
        super().__init__()
        self.slices = slices
        self.ego = stream_mlp(slices.ego_dim, width)
        self.partner = stream_mlp(slices.partner_dim, width)
        self.road = stream_mlp(slices.road_dim - 1 + ROAD_CLASSES, width)
        self.out_dim = 3 * width

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        ego, partners, roads = self.slices.split(obs)
        return torch.cat([
            run_stream(self.ego, ego),
            pooled_encoding(self.partner, partners),
            pooled_encoding(self.road, roads, classes=ROAD_CLASSES),
        ], dim=-1)


class BCNetwork(nn.Module):
    """The anchor: encoders (width 128) -> 512 -> 512 -> one linear head per action axis."""

    def __init__(self, slices: ObsSlices, action_bins: Sequence[int], width: int = 128,
                 hidden: int = 512):
        super().__init__()
        self.encoders = Encoders(slices, width)
        self.trunk = nn.Sequential(nn.Linear(self.encoders.out_dim, hidden), nn.ReLU(),
                                   nn.Linear(hidden, hidden), nn.ReLU())
        self.heads = nn.ModuleList(nn.Linear(hidden, n) for n in action_bins)

    def forward(self, obs: torch.Tensor) -> list[torch.Tensor]:
        """obs [B, D] -> logits per head [B, K_h]."""
        z = self.trunk(self.encoders(obs))
        return [head(z) for head in self.heads]


@dataclass(frozen=True)
class RLNetworkPreset:
    """Sizes of the recurrent actor-critic."""

    encoder_width: int
    shared: int
    lstm: int


RL_PRESETS = {
    # DESIGN section 6: encoders 64, shared 3x64 -> 256 -> 256, LSTM 256.
    "paper": RLNetworkPreset(encoder_width=64, shared=256, lstm=256),
    # CPU preset: encoders at width 32 (the road encoder runs on up to 128 rows per agent and
    # is most of the network's FLOPs; width 32 cuts them ~3.4x), shared trunk 3x32 -> 128 ->
    # 128 and LSTM 128 (about 4x fewer LSTM FLOPs).
    "cpu": RLNetworkPreset(encoder_width=32, shared=128, lstm=128),
}


class RecurrentActorCritic(nn.Module):
    """Encoders -> shared MLP -> LSTM -> factorised actor heads and a value head.

    Recurrent state is a pair (h, c) of [N, lstm]; `episode_start` [N] (1.0 at the first step of
    an agent's episode) zeroes the state of those agents before the step, so memory never leaks
    across episode boundaries.
    """

    def __init__(self, slices: ObsSlices, action_bins: Sequence[int], preset: str = "cpu"):
        super().__init__()
        sizes = RL_PRESETS[preset]
        self.encoders = Encoders(slices, sizes.encoder_width)
        self.shared = nn.Sequential(nn.Linear(self.encoders.out_dim, sizes.shared), nn.ReLU(),
                                    nn.Linear(sizes.shared, sizes.shared), nn.ReLU())
        # One layer over [T, N, F]: whole segments run in torch's fused loop (3x faster
        # forward + backward than stepping an LSTMCell from Python).
        self.lstm = nn.LSTM(sizes.shared, sizes.lstm)
        self.actor = nn.ModuleList(nn.Linear(sizes.lstm, n) for n in action_bins)
        self.critic = nn.Linear(sizes.lstm, 1)
        self.lstm_size = sizes.lstm
        self.register_load_state_dict_pre_hook(_rename_lstm_cell_keys)

    def initial_state(self, n: int, device: torch.device | str = "cpu"):
        zeros = torch.zeros(n, self.lstm_size, device=device)
        return zeros, zeros.clone()

    def heads(self, h: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor]:
        """LSTM output [B, lstm] -> logits per head [B, K_h], value [B].

        One matmul for every actor head and the critic (their weights concatenated); the
        parameters stay separate modules so checkpoints keep their keys.
        """
        weight = torch.cat([head.weight for head in self.actor] + [self.critic.weight])
        bias = torch.cat([head.bias for head in self.actor] + [self.critic.bias])
        out = nn.functional.linear(h, weight, bias)
        *logits, value = out.split([head.out_features for head in self.actor] + [1], dim=-1)
        return logits, value.squeeze(-1)

    def step(self, obs: torch.Tensor, state, episode_start: torch.Tensor):
        """One step for N agents: obs [N, D] -> (logits per head [N, K_h], value [N], state)."""
        keep = (1.0 - episode_start)[None, :, None]
        x = self.shared(self.encoders(obs))[None]
        _, (h, c) = self.lstm(x, (state[0][None] * keep, state[1][None] * keep))
        logits, value = self.heads(h[0])
        return logits, value, (h[0], c[0])

    def unroll(self, obs: torch.Tensor, state, episode_starts: torch.Tensor):
        """A sequence: obs [T, N, D], starts [T, N] -> logits [T, N, K_h] per head, values [T, N].

        The encoders and shared trunk run once over all T x N observations; the LSTM runs over
        segments between the steps where some agent's episode starts (its state is zeroed at
        the segment's first step), so synchronous resets cost one or two fused calls.
        """
        steps, n = obs.shape[:2]
        x = self.shared(self.encoders(obs.reshape(steps * n, -1))).reshape(steps, n, -1)
        h, c = state[0][None], state[1][None]
        keep = (1.0 - episode_starts)[..., None]
        resets = (episode_starts[1:] != 0).any(dim=1).nonzero().squeeze(1) + 1
        bounds = [0, *resets.tolist(), steps]
        # One split, not a slice per segment: a slice's backward writes its gradient into a
        # zero tensor of x's full size, so with a reset at most steps (worlds restarting on
        # their own clocks) the slices cost O(segments x T) memory traffic.
        pieces = x.split([stop - start for start, stop in itertools.pairwise(bounds)])
        outputs = []
        for start, piece in zip(bounds[:-1], pieces, strict=True):
            out, (h, c) = self.lstm(piece, (h * keep[start], c * keep[start]))
            outputs.append(out)
        h, c = h[0], c[0]
        logits, values = self.heads(torch.cat(outputs).reshape(steps * n, -1))
        return ([head.reshape(steps, n, -1) for head in logits], values.reshape(steps, n),
                (h, c))


def _rename_lstm_cell_keys(module, state_dict, prefix, *_) -> None:
    """Checkpoints written when the recurrent core was an `nn.LSTMCell` (same weights, same
    gate order) name its tensors `lstm.weight_ih`; `nn.LSTM` calls them `lstm.weight_ih_l0`."""
    for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh"):
        old = f"{prefix}lstm.{name}"
        if old in state_dict:
            state_dict[f"{old}_l0"] = state_dict.pop(old)


def parameter_count(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())
