"""Small geometric kernels shared by the world, the metrics and the policies."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def closest_approach_sq(dx: float, dy: float, ex: float, ey: float) -> float:
    """Squared minimum of |d + s e| over s in [0, 1]: the closest centre distance during a step
    of two points whose offset starts at d and changes by e over the step (linear motion)."""
    ee = ex * ex + ey * ey
    s = 0.0
    if ee > 1e-18:
        s = min(1.0, max(0.0, -(dx * ex + dy * ey) / ee))
    mx = dx + s * ex
    my = dy + s * ey
    return mx * mx + my * my


@njit(cache=True)
def swept_min_distances(
    a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray, out: np.ndarray
) -> None:
    """Minimum centre distance during a step between one point a and each point b.

    Both move linearly from *0 to *1 over the step, so a collision that
    happens mid-step (agents passing through each other) is not missed.
    """
    for j in range(b0.shape[0]):
        dx = a0[0] - b0[j, 0]
        dy = a0[1] - b0[j, 1]
        ex = (a1[0] - a0[0]) - (b1[j, 0] - b0[j, 0])
        ey = (a1[1] - a0[1]) - (b1[j, 1] - b0[j, 1])
        out[j] = math.sqrt(closest_approach_sq(dx, dy, ex, ey))


@njit(cache=True)
def count_swept_pair_collisions(
    p0: np.ndarray, p1: np.ndarray, radius: np.ndarray, present: np.ndarray
) -> int:
    """Number of pairs among the points that come closer than their radii during the step."""
    n = p0.shape[0]
    hits = 0
    for i in range(n):
        if not present[i]:
            continue
        for j in range(i + 1, n):
            if not present[j]:
                continue
            dx = p0[i, 0] - p0[j, 0]
            dy = p0[i, 1] - p0[j, 1]
            ex = (p1[i, 0] - p0[i, 0]) - (p1[j, 0] - p0[j, 0])
            ey = (p1[i, 1] - p0[i, 1]) - (p1[j, 1] - p0[j, 1])
            r = radius[i] + radius[j]
            if closest_approach_sq(dx, dy, ex, ey) < r * r:
                hits += 1
    return hits


def wrap_angle(a: float) -> float:
    """Angle in [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi
