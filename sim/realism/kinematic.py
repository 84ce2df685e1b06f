"""WOSAC kinematic features: linear and angular speed and acceleration by central differences
(float32, in the official order of operations)."""

from __future__ import annotations

import numpy as np

from sim.realism.config import F32

# ----------------------------------------------------------------------------- kinematics


def central_diff(t: np.ndarray) -> np.ndarray:
    """(t[i+1] - t[i-1]) / 2 along the last axis, NaN at both ends; same shape, float32."""
    out = np.full(t.shape, np.nan, F32)
    out[..., 1:-1] = (t[..., 2:] - t[..., :-2]) / F32(2)
    return out


def central_and(valid: np.ndarray) -> np.ndarray:
    """valid[i-1] & valid[i+1] along the last axis, False at both ends."""
    out = np.zeros(valid.shape, bool)
    out[..., 1:-1] = valid[..., 2:] & valid[..., :-2]
    return out


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi), float32.

    A float32 copy of `sim.geometry.wrap_angle`, kept because the official metric wraps in
    float32 and equal histogram bins need its operation order.
    """
    return (a + F32(np.pi)) % F32(2 * np.pi) - F32(np.pi)


def kinematic_features(x, y, z, heading, dt_s: float):
    """Linear speed (m/s), acceleration (m/s^2), angular speed (rad/s), acceleration (rad/s^2).

    Inputs float32 [..., T]; outputs float32 [..., T] with NaN where the central difference is
    undefined (1 step at each end for speeds, 2 for accelerations). Heading differences are
    taken over two steps, wrapped at double size and halved, as in the official code.
    """
    dt = F32(dt_s)
    dx, dy, dz = central_diff(x), central_diff(y), central_diff(z)
    speed = np.sqrt(dx * dx + dy * dy + dz * dz) / dt
    accel = central_diff(speed) / dt
    dh_step = wrap_angle(central_diff(heading) * F32(2)) / F32(2)
    d2h_step = wrap_angle(central_diff(dh_step) * F32(2)) / F32(2)
    return speed, accel, dh_step / dt, d2h_step / F32(dt_s**2)


def kinematic_validity(valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validity [..., T] of speeds (both neighbours valid) and accelerations (applied twice)."""
    speed_valid = central_and(valid)
    return speed_valid, central_and(speed_valid)
