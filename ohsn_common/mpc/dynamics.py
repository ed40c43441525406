"""The robot's motion model for planning: the world's midpoint unicycle, headings unwrapped."""

from __future__ import annotations

import math

import numpy as np


def rollout(x0: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """States (len(u) + 1, 3) from x0 under inputs u (k, 2) = (v, omega) per step."""
    x = np.empty((u.shape[0] + 1, 3))
    x[0] = x0
    for k in range(u.shape[0]):
        v, w = u[k]
        tm = x[k, 2] + 0.5 * w * dt
        x[k + 1, 0] = x[k, 0] + v * dt * math.cos(tm)
        x[k + 1, 1] = x[k, 1] + v * dt * math.sin(tm)
        x[k + 1, 2] = x[k, 2] + w * dt
    return x
