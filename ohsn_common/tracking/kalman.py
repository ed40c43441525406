"""The constant-velocity Kalman filter's arithmetic, for every track at once (numba).

Each track's state is (x, y, vx, vy). The filter is isotropic: the same noise on both
axes and no coupling between them, so x and y share one 2x2 covariance of
(position, velocity) and a track carries three numbers, `cov` = (var_p, cov_pv, var_v).
Both the tracker's position and its velocity are measurements (H = I per axis). A
per-track Python filter (filterpy's KalmanFilter, say) costs tens of microseconds per
track and update; this kernel does 20 tracks in a few (docs/sensing.md, `ohsn bench-mpc`).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def predict(state: np.ndarray, cov: np.ndarray, active: np.ndarray, dt: float, q: float) -> None:
    """Every active track moved on by dt at constant velocity, its covariance grown by a white
    acceleration of spectral density q (m^2/s^3)."""
    for i in range(state.shape[0]):
        if not active[i]:
            continue
        state[i, 0] += dt * state[i, 2]
        state[i, 1] += dt * state[i, 3]
        pp, pv, vv = cov[i, 0], cov[i, 1], cov[i, 2]
        cov[i, 0] = pp + 2.0 * dt * pv + dt * dt * vv + q * dt * dt * dt / 3.0
        cov[i, 1] = pv + dt * vv + q * dt * dt / 2.0
        cov[i, 2] = vv + q * dt


@njit(cache=True)
def update(
    state: np.ndarray,
    cov: np.ndarray,
    slots: np.ndarray,
    z: np.ndarray,
    r_p: float,
    r_v: float,
    gate: float,
    d2_out: np.ndarray,
) -> None:
    """Fuse measurement z[k] = (x, y, vx, vy) into track slots[k] where its Mahalanobis
    distance d^2 (written to d2_out[k]) is within the gate; a gated one changes nothing."""
    for k in range(slots.shape[0]):
        i = slots[k]
        pp, pv, vv = cov[i, 0], cov[i, 1], cov[i, 2]
        a = pp + r_p
        b = pv
        c = vv + r_v
        det = a * c - b * b
        ia, ib, ic = c / det, -b / det, a / det  # S^-1
        d2 = 0.0
        for ax in range(2):
            yp = z[k, ax] - state[i, ax]
            yv = z[k, 2 + ax] - state[i, 2 + ax]
            d2 += yp * (ia * yp + ib * yv) + yv * (ib * yp + ic * yv)
        d2_out[k] = d2
        if d2 > gate:
            continue
        # K = P S^-1 (2x2, the same for both axes)
        k_pp = pp * ia + pv * ib
        k_pv = pp * ib + pv * ic
        k_vp = pv * ia + vv * ib
        k_vv = pv * ib + vv * ic
        for ax in range(2):
            yp = z[k, ax] - state[i, ax]
            yv = z[k, 2 + ax] - state[i, 2 + ax]
            state[i, ax] += k_pp * yp + k_pv * yv
            state[i, 2 + ax] += k_vp * yp + k_vv * yv
        # P <- (I - K) P
        cov[i, 0] = (1.0 - k_pp) * pp - k_pv * pv
        cov[i, 1] = (1.0 - k_pp) * pv - k_pv * vv
        cov[i, 2] = -k_vp * pv + (1.0 - k_vv) * vv
