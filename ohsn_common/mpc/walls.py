"""Walls in the QP: a fixed number of hard half-plane DTCBF rows per stage (docs/stage3.md).

For every stage k the W wall segments nearest the reference position p̄_{k+1} each give a
row. With q the segment's point closest to p̄_{k+1} and n the unit normal from q to p̄_{k+1},
the half-plane n·p >= n·q + r keeps a disc of radius r at p clear of the whole segment (the
segment lies behind the supporting line through q, since q is its point closest to p̄). As a
discrete-time CBF on the linear h(p) = n·p - n·q - r:

    n·p_{k+1} - (1 - γ) n·p_k >= γ (n·q + r)        (p_0 is data at k = 0)

These rows have no slack: a wall is never traded for comfort. They sit after the people's
rows of G; a stage with fewer than W walls near it pads with the row 0 >= -1, so that the
pattern depends on (h, people slots, W) only. With no walls near the robot the controller
uses today's pattern (no wall rows at all), so the open plane's QPs are unchanged.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ohsn_common.maps.geometry import ray_distance
from ohsn_common.mpc.qp import INF

W_ROWS = 4  # wall rows per stage


@njit(cache=True, inline="always")
def _closest(px: float, py: float, x0: float, y0: float, x1: float, y1: float):
    vx = x1 - x0
    vy = y1 - y0
    ll = vx * vx + vy * vy
    t = 0.0
    if ll > 0.0:
        t = min(1.0, max(0.0, ((px - x0) * vx + (py - y0) * vy) / ll))
    return x0 + t * vx, y0 + t * vy


@njit(cache=True)
def wall_rows(
    h: int, n_rows: int, x0: np.ndarray, ref_x: np.ndarray, segs: np.ndarray, r: float,
    gamma: float,
) -> np.ndarray:  # fmt: skip
    """(h, n_rows, 5) [ex, ey, fx, fy, rhs]: the row reads ex px_{k+1} + ey py_{k+1}
    + fx px_k + fy py_k >= rhs; padding rows are zeros with rhs -1."""
    out = np.zeros((h, n_rows, 5))
    out[:, :, 4] = -1.0
    m = segs.shape[0]
    if m == 0:
        return out
    d = np.empty(m)
    one_m_g = 1.0 - gamma
    for k in range(h):
        px, py = ref_x[k + 1, 0], ref_x[k + 1, 1]
        for j in range(m):
            qx, qy = _closest(px, py, segs[j, 0], segs[j, 1], segs[j, 2], segs[j, 3])
            d[j] = math.hypot(px - qx, py - qy)
        order = np.argsort(d, kind="mergesort")  # stable: the same walls for the same data
        for w in range(min(n_rows, m)):
            j = order[w]
            qx, qy = _closest(px, py, segs[j, 0], segs[j, 1], segs[j, 2], segs[j, 3])
            nx, ny = px - qx, py - qy
            nn = math.hypot(nx, ny)
            if nn < 1e-9:  # reference on the wall: push towards where the robot is
                nx, ny = x0[0] - qx, x0[1] - qy
                nn = math.hypot(nx, ny)
                if nn < 1e-9:
                    continue  # the robot on the wall itself: no direction to push; padding
            nx /= nn
            ny /= nn
            off = nx * qx + ny * qy + r
            out[k, w, 0] = nx
            out[k, w, 1] = ny
            if k == 0:
                out[k, w, 4] = off + one_m_g * (nx * x0[0] + ny * x0[1] - off)
            else:
                out[k, w, 2] = -one_m_g * nx
                out[k, w, 3] = -one_m_g * ny
                out[k, w, 4] = gamma * off
    return out


@njit(cache=True)
def fill_wall_rows(
    h: int, rows: np.ndarray, g_rows, g_cols, g_vals, h_l, h_u, kg: int, row: int
) -> np.ndarray:
    """Append the wall rows (wall_rows' output) to G from entry kg and row `row`; returns
    (nnz G, rows G) after them. The pattern is fixed: p_k's entries are written for every
    k > 0, zero or not."""
    n_rows = rows.shape[1]
    for k in range(h):
        for w in range(n_rows):
            if k > 0:
                g_rows[kg], g_cols[kg], g_vals[kg] = row, 5 * k - 3, rows[k, w, 2]
                g_rows[kg + 1], g_cols[kg + 1], g_vals[kg + 1] = row, 5 * k - 2, rows[k, w, 3]
                kg += 2
            g_rows[kg], g_cols[kg], g_vals[kg] = row, 5 * k + 2, rows[k, w, 0]
            g_rows[kg + 1], g_cols[kg + 1], g_vals[kg + 1] = row, 5 * k + 3, rows[k, w, 1]
            kg += 2
            h_l[row] = rows[k, w, 4]
            h_u[row] = INF
            row += 1
    return np.array([kg, row])


def wall_counts(h: int, n_rows: int) -> tuple[int, int]:
    """(nnz, rows) the wall rows add to G."""
    return n_rows * (2 * h + 2 * (h - 1)), n_rows * h


# Passing someone in a corridor (docs/stage3.md, "Among walls"). A person walking the robot's
# way with a wall close beside them leaves no room for their whole margin (r_r + r_i +
# d_safety): a 3 m corridor and a non-cooperative person half a metre off its middle already
# do not. Following them at their pace then beats every way past in the foresight's cost, and
# the robot timed out behind slow walkers (robot_overtaking: 30 % of episodes). There the
# margin shrinks to what the walls leave, never below r_r + r_i + d0.
PASS_REACH = 3.0  # m: a side open this far is open
PASS_BAND = 0.3  # m: a robot this close to straight behind someone may pass either side


@njit(cache=True)
def passing_room(robot_xy: np.ndarray, ux: float, uy: float, path: np.ndarray, segs: np.ndarray,
                 reach: float, centre_band: float, out: np.ndarray) -> None:  # fmt: skip
    """Into out (T+1,): for one person's predicted positions `path` (T+1, 2), the distance from
    their centre to the nearest wall across their way (unit (ux, uy)) on the side the robot is
    on now; the roomier side while the robot is within `centre_band` of straight behind or
    ahead of them; `reach` where that side is open within it."""
    lateral = ux * (robot_xy[1] - path[0, 1]) - uy * (robot_xy[0] - path[0, 0])
    for k in range(path.shape[0]):
        px, py = path[k, 0], path[k, 1]
        best = 0.0
        for side in (1.0, -1.0):  # + is the person's left
            if abs(lateral) >= centre_band and side * lateral < 0.0:
                continue
            best = max(best, ray_distance(px, py, -side * uy, side * ux, reach, segs))
        out[k] = best


@njit(cache=True)
def _pass_caps(robot_xy: np.ndarray, goal: np.ndarray, people: np.ndarray, dt: float,
               segs: np.ndarray, beside_wall: float, floor: float, same_way: float
               ) -> np.ndarray:  # fmt: skip
    n, t1 = people.shape[0], people.shape[1]
    caps = np.full((n, t1), np.inf)
    gx, gy = goal[0] - robot_xy[0], goal[1] - robot_xy[1]
    gn = max(math.hypot(gx, gy), 1e-9)
    room = np.empty(t1)
    for i in range(n):
        vx = (people[i, 1, 0] - people[i, 0, 0]) / dt
        vy = (people[i, 1, 1] - people[i, 0, 1]) / dt
        if (vx * gx + vy * gy) / gn <= same_way:
            continue  # oncoming, crossing or standing: the whole margin
        speed = math.hypot(vx, vy)
        passing_room(robot_xy, vx / speed, vy / speed, people[i], segs, PASS_REACH, PASS_BAND,
                     room)  # fmt: skip
        for k in range(t1):
            caps[i, k] = max(floor, room[k] - beside_wall)
    return caps


def pass_caps(
    robot_xy: np.ndarray,
    goal: np.ndarray,
    people: np.ndarray,  # (n, T+1, 2) predicted positions
    dt: float,
    segs: np.ndarray,
    beside_wall: float,  # m the robot's centre keeps from a wall when it passes: r_r + margins
    floor: float,  # m: the least centre distance, r_r + r_i + d0
    same_way: float,  # m/s: only people walking the robot's way at least this fast
) -> np.ndarray:
    """(n, T+1) the most centre distance the robot need keep from each predicted position:
    what the walls beside a person walking its way leave (at least `floor`); inf for everyone
    else (oncoming, crossing or standing people keep their whole margin)."""
    n, t1 = people.shape[0], people.shape[1]
    if n == 0 or t1 < 2 or segs.shape[0] == 0:
        return np.full((n, t1), np.inf)
    f8 = np.float64
    return _pass_caps(
        np.ascontiguousarray(robot_xy, dtype=f8), np.ascontiguousarray(goal, dtype=f8),
        np.ascontiguousarray(people, dtype=f8), float(dt), np.ascontiguousarray(segs, dtype=f8),
        float(beside_wall), float(floor), float(same_way),
    )  # fmt: skip
