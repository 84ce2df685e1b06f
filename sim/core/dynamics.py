"""Vehicle dynamics: the delta-local model (the paper's), a classic bicycle model, their inverses,
and discrete action grids.

Delta-local action (dx, dy, dpsi): a displacement in the agent's own frame (m, m) and a heading
change (rad) over one step of `dt_s`. Two kinematic constraints apply in order, each against the
previously executed action (dx_prev, the forward displacement of the last step):
  (1) the implied forward speed dx / dt_s changes by at most `max_accel_mps2 * dt_s`;
  (2) |dy| <= |dx| * tan(`max_slip_rad`) (no sideways motion without forward motion).
The velocity is the world displacement over dt_s.

Bicycle action (accel_mps2, curvature_per_m): speed changes by accel * dt_s; the heading turns by
curvature times the distance travelled (constant acceleration over the step).

State arrays per agent (float64 [N]): x, y (m), heading (rad), vx, vy (m/s), speed (signed forward
speed, m/s), prev_dx, prev_dy (executed delta-local displacement of the last step, m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, NamedTuple, get_args

import numpy as np
from numba import njit, prange

from sim import portable_math as pm
from sim.errors import SpicedError
from sim.geometry import wrap_angle

DynamicsModel = Literal["delta_local", "bicycle"]


class ActionBins(NamedTuple):
    """An `ActionGrid` as the kernels read it (`ActionGrid.arrays`)."""

    low: np.ndarray   # float64 [D], lower bound per action axis
    high: np.ndarray  # float64 [D], upper bound per action axis
    bins: np.ndarray  # int64 [D], bins per axis


class DeltaLocalLimits(NamedTuple):
    """What `step_delta_local` needs of `DynamicsSettings`."""

    dt_s: float            # step length, s
    max_accel_mps2: float  # constraint (1)
    tan_slip: float        # constraint (2): tan(max_slip_rad)


class BicycleLimits(NamedTuple):
    """What `step_bicycle` needs of `DynamicsSettings`."""

    dt_s: float           # step length, s
    max_speed_mps: float  # speed clipped to +-this, m/s


@dataclass(frozen=True)
class ActionGrid:
    """Per-axis bounds and bin counts of an action space; bins are `linspace(low, high, n)`."""

    low: tuple[float, ...] = field(
        default=(-3.5, -0.1, -math.pi / 6),
        metadata={"description": "lower bound per action axis (delta-local: m, m, rad)"})
    high: tuple[float, ...] = field(
        default=(3.5, 0.1, math.pi / 6),
        metadata={"description": "upper bound per action axis"})
    bins: tuple[int, ...] = field(
        default=(51, 51, 127), metadata={"description": "number of bins per action axis"})

    def __post_init__(self) -> None:
        if not len(self.low) == len(self.high) == len(self.bins):
            raise SpicedError("action grid: low, high and bins must have the same length")
        widths = [h - lo for lo, h in zip(self.low, self.high, strict=True)]
        if any(n < 2 for n in self.bins) or any(w <= 0 for w in widths):
            raise SpicedError("action grid: each axis needs >= 2 bins and high > low")

    @property
    def dims(self) -> int:
        return len(self.bins)

    def arrays(self) -> ActionBins:
        """(low, high, bins) as float64, float64, int64 arrays for kernels."""
        return ActionBins(np.asarray(self.low, np.float64), np.asarray(self.high, np.float64),
                          np.asarray(self.bins, np.int64))

    def values(self, axis: int) -> np.ndarray:
        """The bin centres of one axis."""
        return np.linspace(self.low[axis], self.high[axis], self.bins[axis])


DELTA_LOCAL_GRID = ActionGrid()
BICYCLE_GRID = ActionGrid(low=(-6.0, -0.3), high=(6.0, 0.3), bins=(31, 61))


def default_grid(model: DynamicsModel) -> ActionGrid:
    return DELTA_LOCAL_GRID if model == "delta_local" else BICYCLE_GRID


@dataclass(frozen=True)
class DynamicsSettings:
    """Dynamics model choice and its kinematic limits."""

    model: DynamicsModel = field(
        default="delta_local", metadata={"description": "delta_local (paper) or bicycle"})
    dt_s: float = field(default=0.1, metadata={"description": "step length, s"})
    max_accel_mps2: float = field(
        default=8.0, metadata={"description": "constraint (1): max change of forward speed, m/s^2"})
    max_slip_rad: float = field(
        default=0.7, metadata={"description": "constraint (2): |dy| <= |dx| tan(max_slip_rad)"})
    max_speed_mps: float = field(
        default=40.0, metadata={"description": "bicycle model: speed clipped to +-this, m/s"})

    def __post_init__(self) -> None:
        if self.model not in get_args(DynamicsModel):
            raise SpicedError(f"dynamics model must be one of {', '.join(get_args(DynamicsModel))}")
        if not (self.dt_s > 0 and self.max_accel_mps2 > 0 and self.max_speed_mps > 0):
            raise SpicedError("dt_s, max_accel_mps2 and max_speed_mps must be > 0")

    def delta_local_limits(self) -> DeltaLocalLimits:
        return DeltaLocalLimits(self.dt_s, self.max_accel_mps2, float(np.tan(self.max_slip_rad)))

    def bicycle_limits(self) -> BicycleLimits:
        return BicycleLimits(self.dt_s, self.max_speed_mps)


@njit(cache=True)
def _clip(v, lo, hi):
    return min(max(v, lo), hi)


@njit(cache=True)
def delta_local_forward(x, y, psi, dx, dy, dpsi, prev_dx, dt_s, max_accel_mps2, tan_slip):
    """One delta-local step with both constraints -> (x', y', psi', vx, vy, dx_exec, dy_exec).

    The action is assumed already clipped to its bounds.
    """
    step = max_accel_mps2 * dt_s * dt_s
    dx = _clip(dx, prev_dx - step, prev_dx + step)
    lateral = abs(dx) * tan_slip
    dy = _clip(dy, -lateral, lateral)
    c, s = math.cos(psi), math.sin(psi)
    wx, wy = c * dx - s * dy, s * dx + c * dy
    return x + wx, y + wy, wrap_angle(psi + dpsi), wx / dt_s, wy / dt_s, dx, dy


@njit(cache=True)
def delta_local_inverse(x0, y0, psi0, x1, y1, psi1):
    """The unconstrained, unclipped delta-local action taking pose 0 to pose 1."""
    ex, ey = x1 - x0, y1 - y0
    c, s = math.cos(psi0), math.sin(psi0)
    return c * ex + s * ey, -s * ex + c * ey, wrap_angle(psi1 - psi0)


@njit(cache=True)
def bicycle_forward(x, y, psi, speed, accel, curvature, dt_s, max_speed_mps):
    """One bicycle step -> (x', y', psi', vx, vy, speed')."""
    new_speed = _clip(speed + accel * dt_s, -max_speed_mps, max_speed_mps)
    accel = (new_speed - speed) / dt_s
    distance = speed * dt_s + 0.5 * accel * dt_s * dt_s
    c, s = math.cos(psi), math.sin(psi)
    nx, ny = x + c * distance, y + s * distance
    return (nx, ny, wrap_angle(psi + curvature * distance), (nx - x) / dt_s, (ny - y) / dt_s,
            new_speed)


@njit(cache=True)
def bicycle_inverse(speed0, psi0, speed1, psi1, dt_s):
    """The (accel, curvature) taking (speed0, psi0) to (speed1, psi1); curvature 0 when still."""
    accel = (speed1 - speed0) / dt_s
    distance = speed0 * dt_s + 0.5 * accel * dt_s * dt_s
    if abs(distance) < 1e-6:
        return accel, 0.0
    return accel, wrap_angle(psi1 - psi0) / distance


@njit(cache=True)
def snap_to_bin(v, low, high, n):
    """Index of the bin nearest to v (after clipping to [low, high])."""
    v = _clip(v, low, high)
    return int(round((v - low) / (high - low) * (n - 1)))


@njit(cache=True)
def bin_value(index, low, high, n):
    return low + (high - low) * index / (n - 1)


@njit(cache=True)
def decode_actions(indices, low, high, bins, out):
    """Discrete actions [K, D] int -> continuous values [K, D] (bins clipped to range)."""
    for k in range(indices.shape[0]):
        for d in range(indices.shape[1]):
            i = min(max(indices[k, d], 0), bins[d] - 1)
            out[k, d] = bin_value(i, low[d], high[d], bins[d])


@njit(cache=True)
def encode_actions(values, low, high, bins, out):
    """Continuous actions [K, D] -> nearest bin indices [K, D]."""
    for k in range(values.shape[0]):
        for d in range(values.shape[1]):
            out[k, d] = snap_to_bin(values[k, d], low[d], high[d], bins[d])


@njit(cache=True)
def step_delta_local(agents, actions, skip, grid, state, last, limits):
    """Advance agents[k] by continuous actions[k] ([K, 3], clipped to the bounds of `grid`,
    `ActionBins`) in place in `state` (`AgentState`) and `last` (`LastDisplacement`); agents i
    with skip[i] ([N] bool, e.g. done) are left as they are. limits `DeltaLocalLimits`."""
    low, high = grid.low, grid.high
    x, y, heading, vx, vy, speed = state.x, state.y, state.heading, state.vx, state.vy, \
        state.speed
    prev_dx, prev_dy = last.dx, last.dy
    dt_s, max_accel_mps2, tan_slip = limits.dt_s, limits.max_accel_mps2, limits.tan_slip
    for k in range(agents.shape[0]):
        i = agents[k]
        if skip[i]:
            continue
        dx = _clip(actions[k, 0], low[0], high[0])
        dy = _clip(actions[k, 1], low[1], high[1])
        dpsi = _clip(actions[k, 2], low[2], high[2])
        nx, ny, npsi, nvx, nvy, edx, edy = delta_local_forward(
            x[i], y[i], heading[i], dx, dy, dpsi, prev_dx[i], dt_s, max_accel_mps2, tan_slip)
        x[i], y[i], heading[i], vx[i], vy[i] = nx, ny, npsi, nvx, nvy
        speed[i] = edx / dt_s
        prev_dx[i], prev_dy[i] = edx, edy


@njit(cache=True)
def step_bicycle(agents, actions, skip, grid, state, last, limits):
    """Advance agents[k] by bicycle actions[k] ([K, 2]: accel, curvature) in place, but not
    those with skip[i]; as `step_delta_local`, with limits `BicycleLimits`."""
    low, high = grid.low, grid.high
    x, y, heading, vx, vy, speed = state.x, state.y, state.heading, state.vx, state.vy, \
        state.speed
    prev_dx, prev_dy = last.dx, last.dy
    dt_s, max_speed_mps = limits.dt_s, limits.max_speed_mps
    for k in range(agents.shape[0]):
        i = agents[k]
        if skip[i]:
            continue
        accel = _clip(actions[k, 0], low[0], high[0])
        curvature = _clip(actions[k, 1], low[1], high[1])
        nx, ny, npsi, nvx, nvy, nspeed = bicycle_forward(
            x[i], y[i], heading[i], speed[i], accel, curvature, dt_s, max_speed_mps)
        prev_dx[i] = math.cos(heading[i]) * (nx - x[i]) + math.sin(heading[i]) * (ny - y[i])
        prev_dy[i] = -math.sin(heading[i]) * (nx - x[i]) + math.cos(heading[i]) * (ny - y[i])
        x[i], y[i], heading[i], vx[i], vy[i], speed[i] = nx, ny, npsi, nvx, nvy, nspeed


@njit(cache=True, parallel=True)
def infer_delta_local(x0, y0, psi0, x1, y1, psi1, ok, low, high, out):
    """Inverse delta-local actions [K, 3] from poses 0 to poses 1 ([K] each), clipped to bounds.

    Rows where ok[k] is False get NaN (the action is missing).
    """
    for k in prange(x0.shape[0]):
        if not ok[k]:
            out[k, 0] = out[k, 1] = out[k, 2] = np.nan
            continue
        dx, dy, dpsi = delta_local_inverse(x0[k], y0[k], psi0[k], x1[k], y1[k], psi1[k])
        out[k, 0] = _clip(dx, low[0], high[0])
        out[k, 1] = _clip(dy, low[1], high[1])
        out[k, 2] = _clip(dpsi, low[2], high[2])


@njit(cache=True, parallel=True)
def infer_bicycle(speed0, psi0, speed1, psi1, ok, low, high, dt_s, out):
    """Inverse bicycle actions [K, 2] (accel, curvature), clipped; NaN rows where not ok."""
    for k in prange(speed0.shape[0]):
        if not ok[k]:
            out[k, 0] = out[k, 1] = np.nan
            continue
        accel, curvature = bicycle_inverse(speed0[k], psi0[k], speed1[k], psi1[k], dt_s)
        out[k, 0] = _clip(accel, low[0], high[0])
        out[k, 1] = _clip(curvature, low[1], high[1])


def _now(v: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(v[:, :-1], np.float64).reshape(-1)


def _next(v: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(v[:, 1:], np.float64).reshape(-1)


def infer_log_actions(x: np.ndarray, y: np.ndarray, heading: np.ndarray, vx: np.ndarray,
                      vy: np.ndarray, valid: np.ndarray, model: DynamicsModel = "delta_local",
                      grid: ActionGrid | None = None, dt_s: float = 0.1
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Open-loop inverse dynamics of logged tracks [A, T] (the demonstrations' actions).

    Returns (continuous [A, T-1, D] float64 clipped to bounds, discrete [A, T-1, D] int64 nearest
    bins, ok [A, T-1] bool); steps where t or t+1 is invalid are not ok (NaN / -1).
    """
    grid = grid or default_grid(model)
    low, high, bins = grid.arrays()
    a, t = x.shape
    ok = (valid[:, :-1] & valid[:, 1:]).reshape(-1)
    out = np.empty((a * (t - 1), grid.dims), np.float64)
    if model == "delta_local":
        infer_delta_local(_now(x), _now(y), _now(heading), _next(x), _next(y), _next(heading),
                          ok, low, high, out)
    else:
        c, s = pm.cos(heading), pm.sin(heading)
        speed = c * vx + s * vy
        infer_bicycle(_now(speed), _now(heading), _next(speed), _next(heading), ok, low, high,
                      dt_s, out)
    discrete = np.full(out.shape, -1, np.int64)
    encode_actions(np.nan_to_num(out), low, high, bins, discrete)
    discrete[~ok] = -1
    return out.reshape(a, t - 1, -1), discrete.reshape(a, t - 1, -1), ok.reshape(a, t - 1)
