"""The robot's motion model, one place for the simulator and the planners: a unicycle integrated
with the heading at the step's midpoint (the world wraps the heading, plans keep it unwrapped)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ohsn_common.sim.geometry import wrap_angle


def rollout(x0: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """States (len(u) + 1, 3) from x0 under inputs u (k, 2) = (v, omega) per step."""
    # One kernel signature (float64, C order) whatever the caller holds: a second numba
    # compile at a first real step is a stall (see Planner.warm_up).
    x0 = np.ascontiguousarray(x0, dtype=np.float64)
    return _rollout(x0, np.ascontiguousarray(u, dtype=np.float64).reshape(-1, 2), float(dt))


@njit(cache=True)
def _rollout(x0: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    # Compiled: the MPC rolls out 3-4 plans a step, and the Python loop cost 13-42 us each.
    # The same operations in the same order as the loop it replaced: the results are bitwise
    # equal (tests/test_mpc.py), so the simulator and the planners move alike.
    x = np.empty((u.shape[0] + 1, 3))
    x[0] = x0
    for k in range(u.shape[0]):
        v, w = u[k, 0], u[k, 1]
        tm = x[k, 2] + 0.5 * w * dt
        x[k + 1, 0] = x[k, 0] + v * dt * math.cos(tm)
        x[k + 1, 1] = x[k, 1] + v * dt * math.sin(tm)
        x[k + 1, 2] = x[k, 2] + w * dt
    return x


def unicycle_step(x: float, y: float, theta: float, v: float, w: float, dt: float):
    """One step of `rollout` from (x, y, theta), the heading wrapped to (-pi, pi]."""
    x1, y1, th1 = rollout(np.array([x, y, theta]), np.array([[v, w]]), dt)[1]
    return float(x1), float(y1), wrap_angle(float(th1))


def braking_speed(v: float, accel_max: float, dt: float) -> float:
    """The speed after one step of the hardest braking the robot may do (a non-finite speed, from
    a broken tracker say, counts as stopped)."""
    if not math.isfinite(v):
        return 0.0
    return math.copysign(max(abs(v) - accel_max * dt, 0.0), v)
