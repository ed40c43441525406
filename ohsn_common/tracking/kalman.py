"""The track filter's arithmetic, for every track at once (numba): an interacting multiple
model (IMM) of two constant-velocity Kalman filters.

People mostly walk straight and now and then turn or stop (in the simulator's crowds the
velocity changes by less than 0.02 m/s in half the steps and by more than 0.19 m/s in one in
ten). One constant-velocity filter must choose between smoothing the steady walk and following
the turns; two, a steady one (small process noise) and a manoeuvring one (large), mixed by how
well each explains the reports (Blom and Bar-Shalom's IMM), get both (docs/sensing.md).

Each model's state is (x, y, vx, vy). Both are isotropic: the same noise on both axes and no
coupling between them, so x and y share one 2x2 covariance of (position, velocity) and a model
carries three numbers (var_p, cov_pv, var_v). Mixing two estimates adds their spread, which
differs between the axes; it is averaged over them to keep the covariance shared (an
approximation of a few percent of the spread, itself small next to the covariances). Both the
tracker's position and its velocity are measurements (H = I per axis). A per-track Python
filter (filterpy's, say) costs tens of microseconds per track and update; this kernel does 20
tracks in a few.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

MODELS = 2  # 0: steady, 1: manoeuvring


@njit(cache=True)
def _spread(d: np.ndarray) -> tuple[float, float, float]:
    """(var_p, cov_pv, var_v) of a state difference d = (x, y, vx, vy), averaged over axes."""
    return (
        0.5 * (d[0] * d[0] + d[1] * d[1]),
        0.5 * (d[0] * d[2] + d[1] * d[3]),
        0.5 * (d[2] * d[2] + d[3] * d[3]),
    )


@njit(cache=True)
def combine(state: np.ndarray, cov: np.ndarray, mu: np.ndarray, out_s: np.ndarray,
            out_c: np.ndarray) -> None:  # fmt: skip
    """The IMM's output per track: the models' estimates weighted by their probabilities."""
    for i in range(state.shape[0]):
        out_s[i] = mu[i, 0] * state[i, 0] + mu[i, 1] * state[i, 1]
        out_c[i] = 0.0
        for j in range(MODELS):
            a, b, c = _spread(state[i, j] - out_s[i])
            out_c[i, 0] += mu[i, j] * (cov[i, j, 0] + a)
            out_c[i, 1] += mu[i, j] * (cov[i, j, 1] + b)
            out_c[i, 2] += mu[i, j] * (cov[i, j, 2] + c)


@njit(cache=True)
def predict(state: np.ndarray, cov: np.ndarray, mu: np.ndarray, active: np.ndarray, dt: float,
            q: np.ndarray, p_stay: float) -> None:  # fmt: skip
    """Every active track's models mixed (a model stays with probability p_stay per step)
    and moved on by dt at constant velocity, each covariance grown by its model's white
    acceleration of spectral density q[j] (m^2/s^3)."""
    mixed_s = np.empty((MODELS, 4))
    mixed_c = np.empty((MODELS, 3))
    for i in range(state.shape[0]):
        if not active[i]:
            continue
        for j in range(MODELS):
            cj = 0.0
            w = np.empty(MODELS)
            for m in range(MODELS):
                w[m] = (p_stay if m == j else 1.0 - p_stay) * mu[i, m]
                cj += w[m]
            w /= cj
            mixed_s[j] = w[0] * state[i, 0] + w[1] * state[i, 1]
            mixed_c[j] = 0.0
            for m in range(MODELS):
                a, b, c = _spread(state[i, m] - mixed_s[j])
                mixed_c[j, 0] += w[m] * (cov[i, m, 0] + a)
                mixed_c[j, 1] += w[m] * (cov[i, m, 1] + b)
                mixed_c[j, 2] += w[m] * (cov[i, m, 2] + c)
        mu_next = np.empty(MODELS)
        for j in range(MODELS):
            mu_next[j] = p_stay * mu[i, j] + (1.0 - p_stay) * mu[i, 1 - j]
        for j in range(MODELS):
            s = mixed_s[j]
            state[i, j, 0] = s[0] + dt * s[2]
            state[i, j, 1] = s[1] + dt * s[3]
            state[i, j, 2] = s[2]
            state[i, j, 3] = s[3]
            pp, pv, vv = mixed_c[j, 0], mixed_c[j, 1], mixed_c[j, 2]
            qj = q[j]
            cov[i, j, 0] = pp + 2.0 * dt * pv + dt * dt * vv + qj * dt * dt * dt / 3.0
            cov[i, j, 1] = pv + dt * vv + qj * dt * dt / 2.0
            cov[i, j, 2] = vv + qj * dt
            mu[i, j] = mu_next[j]


@njit(cache=True)
def update(state: np.ndarray, cov: np.ndarray, mu: np.ndarray, slots: np.ndarray,
           z: np.ndarray, r_p: float, r_v: float, gate: float, d2_out: np.ndarray) -> None:  # fmt: skip
    """Fuse report z[k] = (x, y, vx, vy) into track slots[k]: each model's Kalman update and
    the models' probabilities by their likelihoods. A report whose Mahalanobis distance d^2
    under the likelier model (written to d2_out[k]) is beyond the gate changes nothing."""
    lik = np.empty(MODELS)
    for k in range(slots.shape[0]):
        i = slots[k]
        best = math.inf
        for j in range(MODELS):
            d2, det = _innovation(state[i, j], cov[i, j], z[k], r_p, r_v)
            best = min(best, d2)
            lik[j] = math.exp(-0.5 * d2) / det  # N(y; 0, S) up to a common factor
        d2_out[k] = best
        if best > gate:
            continue
        total = 0.0
        for j in range(MODELS):
            lik[j] *= mu[i, j]
            total += lik[j]
        for j in range(MODELS):
            mu[i, j] = lik[j] / total if total > 0.0 else 1.0 / MODELS
            _correct(state[i, j], cov[i, j], z[k], r_p, r_v)


@njit(cache=True)
def _innovation(s: np.ndarray, c: np.ndarray, z: np.ndarray, r_p: float, r_v: float
                ) -> tuple[float, float]:  # fmt: skip
    """(d^2 of the report under this model, det of the 4x4 innovation covariance)."""
    a, b, cc = c[0] + r_p, c[1], c[2] + r_v
    det = a * cc - b * b
    ia, ib, ic = cc / det, -b / det, a / det
    d2 = 0.0
    for ax in range(2):
        yp = z[ax] - s[ax]
        yv = z[2 + ax] - s[2 + ax]
        d2 += yp * (ia * yp + ib * yv) + yv * (ib * yp + ic * yv)
    return d2, det  # the 4x4 S is two copies of the 2x2: det(S) = det^2, sqrt(det(S)) = det


@njit(cache=True)
def _correct(s: np.ndarray, c: np.ndarray, z: np.ndarray, r_p: float, r_v: float) -> None:
    pp, pv, vv = c[0], c[1], c[2]
    a, b, cc = pp + r_p, pv, vv + r_v
    det = a * cc - b * b
    ia, ib, ic = cc / det, -b / det, a / det  # S^-1
    k_pp = pp * ia + pv * ib  # K = P S^-1
    k_pv = pp * ib + pv * ic
    k_vp = pv * ia + vv * ib
    k_vv = pv * ib + vv * ic
    for ax in range(2):
        yp = z[ax] - s[ax]
        yv = z[2 + ax] - s[2 + ax]
        s[ax] += k_pp * yp + k_pv * yv
        s[2 + ax] += k_vp * yp + k_vv * yv
    c[0] = (1.0 - k_pp) * pp - k_pv * pv  # P <- (I - K) P
    c[1] = (1.0 - k_pp) * pv - k_pv * vv
    c[2] = -k_vp * pv + (1.0 - k_vv) * vv
