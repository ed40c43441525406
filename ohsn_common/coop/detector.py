"""A model-based cooperation detector: the ceiling of what this simulator's windows reveal.

For each person and each step of their window, ORCA is replayed for them
from what the robot observed (everyone's positions and velocities at that
step, their own velocity as the preferred one) twice: with the robot among
their neighbours, and without it. A cooperative person's next observed
velocity is explained better by the first, a non-cooperative one's by the
second; the score is the summed difference of the two residuals. It knows
the crowd's model exactly (the simulator's ORCA settings), which Stage I
does not, so it bounds what a classifier of the same windows can reach.
`ohsn eval coop --detector` reports both on the same windows, by distance.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ohsn_common.sim.config import OrcaConfig
from ohsn_common.sim.orca import agent_velocity


@njit(cache=True)
def _scores(
    pos: np.ndarray,  # (S, L, A, 2) robot frame, agent 0 = robot
    vel: np.ndarray,  # (S, L, A, 2)
    mask: np.ndarray,  # (S, L, A)
    radius: float,
    neighbor_dist: float,
    max_neighbors: int,
    time_horizon: float,
    dt: float,
    max_speed: float,
) -> np.ndarray:
    s_n, L, a_n = mask.shape[0], mask.shape[1], mask.shape[2]
    out = np.zeros((s_n, a_n - 1))
    tmp = np.empty(2)
    for s in range(s_n):
        for t in range(L - 1):
            idx = np.flatnonzero(mask[s, t])
            m = idx.shape[0]
            if m < 2:
                continue
            p = np.empty((m, 2))
            v = np.empty((m, 2))
            for q in range(m):
                p[q] = pos[s, t, idx[q]]
                v[q] = vel[s, t, idx[q]]
            rad = np.full(m, radius)
            with_robot = np.ones(m, dtype=np.bool_)
            without = np.ones(m, dtype=np.bool_)
            if idx[0] == 0:
                without[0] = False
            for q in range(m):
                j = idx[q]
                if j == 0 or not mask[s, t + 1, j]:
                    continue
                speed = max(np.sqrt(v[q, 0] ** 2 + v[q, 1] ** 2), 1e-3)
                cap = min(max(speed * 1.5, 0.5), max_speed)
                agent_velocity(q, p, v, rad, v[q, 0], v[q, 1], cap, with_robot, neighbor_dist,
                               max_neighbors, time_horizon, dt, tmp)  # fmt: skip
                ra = np.sqrt(
                    (vel[s, t + 1, j, 0] - tmp[0]) ** 2 + (vel[s, t + 1, j, 1] - tmp[1]) ** 2
                )
                agent_velocity(q, p, v, rad, v[q, 0], v[q, 1], cap, without, neighbor_dist,
                               max_neighbors, time_horizon, dt, tmp)  # fmt: skip
                rb = np.sqrt(
                    (vel[s, t + 1, j, 0] - tmp[0]) ** 2 + (vel[s, t + 1, j, 1] - tmp[1]) ** 2
                )
                out[s, j - 1] += rb - ra
    return out


@njit(cache=True)
def step_evidence(
    pos: np.ndarray,  # (m, 2) agents observed at the previous step; row m-1 the robot if `robot`
    vel: np.ndarray,  # (m, 2)
    robot: bool,
    nxt: np.ndarray,  # (m, 2) each person's velocity now
    has_next: np.ndarray,  # (m,) seen now
    radius: float,
    neighbor_dist: float,
    max_neighbors: int,
    time_horizon: float,
    dt: float,
) -> np.ndarray:
    """Per agent: how much better ORCA *with* the robot explains their velocity now than ORCA
    without it (m/s; > 0: they moved as if they yield). 0 for the robot and the unseen."""
    m = pos.shape[0]
    out = np.zeros(m)
    rad = np.full(m, radius)
    with_robot = np.ones(m, dtype=np.bool_)
    without = np.ones(m, dtype=np.bool_)
    if robot:
        without[m - 1] = False
    tmp = np.empty(2)
    for q in range(m - 1 if robot else m):
        if not has_next[q]:
            continue
        speed = max(np.sqrt(vel[q, 0] ** 2 + vel[q, 1] ** 2), 1e-3)
        cap = min(max(speed * 1.5, 0.5), 2.0)
        agent_velocity(q, pos, vel, rad, vel[q, 0], vel[q, 1], cap, with_robot, neighbor_dist,
                       max_neighbors, time_horizon, dt, tmp)  # fmt: skip
        ra = np.sqrt((nxt[q, 0] - tmp[0]) ** 2 + (nxt[q, 1] - tmp[1]) ** 2)
        agent_velocity(q, pos, vel, rad, vel[q, 0], vel[q, 1], cap, without, neighbor_dist,
                       max_neighbors, time_horizon, dt, tmp)  # fmt: skip
        rb = np.sqrt((nxt[q, 0] - tmp[0]) ** 2 + (nxt[q, 1] - tmp[1]) ** 2)
        out[q] = rb - ra
    return out


def detector_scores(feats: np.ndarray, mask: np.ndarray, human_radius: float = 0.3,
                    dt: float = 0.25) -> np.ndarray:  # fmt: skip
    """(S, A-1) scores (higher: more cooperative) from Stage I's windows (their features)."""
    from ohsn_common.coop.features import POS_SCALE

    oc = OrcaConfig()
    f = feats.astype(np.float64)
    pos = np.ascontiguousarray(f[..., 0:2] * POS_SCALE)
    vel = np.ascontiguousarray(f[..., 2:4])
    return _scores(pos, vel, np.ascontiguousarray(mask), human_radius + oc.safety_space,
                   oc.neighbor_dist, oc.max_neighbors, oc.time_horizon, dt, 2.0)  # fmt: skip
