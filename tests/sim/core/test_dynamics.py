"""Dynamics kernels against numpy twins; round trips, constraint clipping and action grids."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.core import dynamics as d
from sim.core.arrays import AgentState, LastDisplacement
from sim.errors import SpicedError
from tests import sim_twins as tw

GRID = d.DELTA_LOCAL_GRID.arrays()
LOW, HIGH, BINS = GRID


def _state(rng, n):
    return {
        "x": rng.uniform(-1e3, 1e3, n), "y": rng.uniform(-1e3, 1e3, n),
        "heading": rng.uniform(-np.pi, np.pi, n), "vx": np.zeros(n), "vy": np.zeros(n),
        "speed": np.zeros(n), "prev_dx": rng.uniform(-3, 3, n), "prev_dy": np.zeros(n),
        "present": np.ones(n, np.bool_),
    }


def _named(s: dict) -> tuple[AgentState, LastDisplacement]:
    """The kernels' named tuples over the arrays of `_state` (shared, so writes show in s)."""
    return (AgentState(*(s[k] for k in AgentState._fields)),
            LastDisplacement(s["prev_dx"], s["prev_dy"]))


def test_default_grid_is_the_papers():
    grid = d.ActionGrid()
    assert grid.bins == (51, 51, 127)
    assert grid.low == (-3.5, -0.1, -math.pi / 6) and grid.high == (3.5, 0.1, math.pi / 6)
    assert grid.values(0)[25] == pytest.approx(0.0) and grid.values(2)[63] == pytest.approx(0.0)


def test_bad_grid_is_refused():
    with pytest.raises(SpicedError, match="bins"):
        d.ActionGrid(low=(0.0,), high=(1.0,), bins=(1,))
    with pytest.raises(SpicedError, match="same length"):
        d.ActionGrid(low=(0.0, 1.0), high=(1.0,), bins=(3,))


def test_delta_local_step_matches_twin():
    rng = np.random.default_rng(0)
    n = 2000
    s = _state(rng, n)
    before = {k: v.copy() for k, v in s.items()}
    actions = rng.uniform(LOW * 1.2, HIGH * 1.2, (n, 3))  # some beyond the bounds
    agents = np.arange(n, dtype=np.int64)
    skip = rng.random(n) < 0.2
    state, last = _named(s)
    d.step_delta_local(agents, actions, skip, GRID, state, last,
                       d.DeltaLocalLimits(0.1, 8.0, math.tan(0.7)))
    clipped = np.clip(actions, LOW, HIGH)
    x, y, psi, vx, vy, dx, dy = tw.delta_local_forward_np(
        before["x"], before["y"], before["heading"], clipped, before["prev_dx"])
    for name, want in [("x", x), ("y", y), ("heading", psi), ("vx", vx), ("vy", vy),
                       ("prev_dx", dx), ("prev_dy", dy)]:
        np.testing.assert_allclose(s[name][~skip], want[~skip], atol=1e-9)
        np.testing.assert_array_equal(s[name][skip], before[name][skip])  # skipped: untouched


def test_constraints_clip_in_order():
    # (1) speed change: from 1 m/s, asking 30 m/s gives 1 + 8 * 0.1 = 1.8 m/s (dx 0.18 m).
    # (2) then |dy| <= 0.18 * tan(0.7) = 0.1516 m, against the executed dx, not the asked one.
    out = d.delta_local_forward(0.0, 0.0, 0.0, 3.0, 0.5, 0.0, 0.1, 0.1, 8.0, math.tan(0.7))
    assert out[5] == pytest.approx(0.18)
    assert out[6] == pytest.approx(0.18 * math.tan(0.7))
    assert out[3] == pytest.approx(1.8) and out[4] == pytest.approx(1.8 * math.tan(0.7))
    # Standing still: no sideways motion at all.
    out = d.delta_local_forward(0.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.0, 0.1, 8.0, math.tan(0.7))
    assert out[0] == 0.0 and out[1] == 0.0 and out[2] == pytest.approx(0.2)


def test_forward_inverse_round_trip():
    rng = np.random.default_rng(1)
    n = 1000
    x0, y0, psi0 = rng.uniform(-500, 500, n), rng.uniform(-500, 500, n), rng.uniform(-3, 3, n)
    dx, dy, dpsi = rng.uniform(-3, 3, n), rng.uniform(-0.1, 0.1, n), rng.uniform(-0.5, 0.5, n)
    dy = np.clip(dy, -np.abs(dx) * math.tan(0.7), np.abs(dx) * math.tan(0.7))
    x1, y1, psi1, *_ = tw.delta_local_forward_np(x0, y0, psi0, np.stack([dx, dy, dpsi], 1),
                                                 dx)
    out = np.empty((n, 3))
    d.infer_delta_local(x0, y0, psi0, x1, y1, psi1, np.ones(n, np.bool_), LOW, HIGH, out)
    np.testing.assert_allclose(out, np.stack([dx, dy, dpsi], 1), atol=1e-9)
    twin = tw.delta_local_inverse_np(x0, y0, psi0, x1, y1, psi1)
    np.testing.assert_allclose(out, np.stack(twin, 1), atol=1e-9)


def test_bicycle_step_matches_twin_and_inverts():
    rng = np.random.default_rng(2)
    n = 500
    s = _state(rng, n)
    s["speed"] = rng.uniform(-2, 20, n)
    before = {k: v.copy() for k, v in s.items()}
    grid = d.BICYCLE_GRID.arrays()
    low, high = grid.low, grid.high
    actions = rng.uniform(low, high, (n, 2))
    d.step_bicycle(np.arange(n, dtype=np.int64), actions, np.zeros(n, np.bool_), grid,
                   *_named(s), d.BicycleLimits(0.1, 40.0))
    want = tw.bicycle_forward_np(before["x"], before["y"], before["heading"], before["speed"],
                                 actions[:, 0], actions[:, 1])
    for got, w in zip([s["x"], s["y"], s["heading"], s["vx"], s["vy"], s["speed"]], want,
                      strict=True):
        np.testing.assert_allclose(got, w, atol=1e-9)
    out = np.empty((n, 2))
    d.infer_bicycle(before["speed"], before["heading"], s["speed"], s["heading"],
                    np.ones(n, np.bool_), low, high, 0.1, out)
    moving = np.abs(before["speed"] + s["speed"]) > 0.1
    np.testing.assert_allclose(out[moving], actions[moving], atol=1e-6)


def test_snap_and_decode_match_twin():
    rng = np.random.default_rng(3)
    values = rng.uniform(LOW * 1.3, HIGH * 1.3, (3000, 3))
    idx = np.empty((3000, 3), np.int64)
    d.encode_actions(values, LOW, HIGH, BINS, idx)
    for k in range(0, 3000, 7):
        for a in range(3):
            assert idx[k, a] == tw.snap_np(values[k, a], LOW[a], HIGH[a], BINS[a])
    decoded = np.empty((3000, 3))
    d.decode_actions(idx, LOW, HIGH, BINS, decoded)
    spacing = (HIGH - LOW) / (BINS - 1)
    inside = np.clip(values, LOW, HIGH)
    assert (np.abs(decoded - inside) <= spacing / 2 + 1e-12).all()


def test_infer_log_actions_marks_missing_steps():
    t = np.arange(6) * 0.1
    x = np.tile(10 * t, (2, 1)).astype(np.float32)
    y = np.zeros((2, 6), np.float32)
    heading = np.zeros((2, 6), np.float32)
    valid = np.ones((2, 6), bool)
    valid[1, 3] = False
    cont, disc, ok = d.infer_log_actions(x, y, heading, x * 0, y, valid)
    assert ok[0].all() and ok[1].tolist() == [True, True, False, False, True]
    np.testing.assert_allclose(cont[0, :, 0], 1.0, atol=1e-6)
    assert (disc[0, :, 0] == 32).all()  # 1.0 m is bin (1 + 3.5) / 0.14 = 32.1 -> 32
    assert (disc[1, 2] == -1).all() and np.isnan(cont[1, 2]).all()


@settings(max_examples=300, deadline=None)
@given(st.floats(-3.5, 3.5), st.floats(-3.5, 3.5), st.floats(-0.1, 0.1), st.floats(-0.5, 0.5),
       st.floats(-np.pi, np.pi))
def test_constraints_always_hold(prev_dx, dx, dy, dpsi, psi):
    out = d.delta_local_forward(0.0, 0.0, psi, dx, dy, dpsi, prev_dx, 0.1, 8.0, math.tan(0.7))
    dx_exec, dy_exec = out[5], out[6]
    assert abs(dx_exec - prev_dx) <= 8.0 * 0.1 * 0.1 + 1e-12
    assert abs(dy_exec) <= abs(dx_exec) * math.tan(0.7) + 1e-12
    # Within the limits the action is executed as asked.
    if abs(dx - prev_dx) <= 0.08 and abs(dy) <= abs(dx) * math.tan(0.7):
        assert dx_exec == dx and dy_exec == dy
    assert math.hypot(out[0], out[1]) == pytest.approx(math.hypot(dx_exec, dy_exec), abs=1e-12)
