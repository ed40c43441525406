"""ORCA (optimal reciprocal collision avoidance) with RVO2's semantics, compiled with numba.

A line-by-line port of RVO2's Agent.cpp (van den Berg et al. 2011): neighbour
search, one half-plane per neighbour, linearProgram1/2/3. This module is the
open plane; static obstacles (RVO2's polygons, obstacle tree and obstacle
lines, kept hard in linearProgram3) are in `orca_obstacles.py` and
`orca_obstacle_lines.py`, whose `orca_velocities_obst` with no obstacle gives
this module's results bit for bit. The one RVO2 binding on PyPI (pyrvo) is
single precision and steps a whole simulator; it is the tests' oracle. A pure
numpy version is ~50x slower than the 0.3 ms budget of a simulator step.

Who sees whom is a matrix `sees[i, j]` ("agent i treats agent j as a
neighbour"): that is how a non-cooperative human ignores the robot. It may
also be a float weight w in [0, 1], agent i's share of the avoidance being
w/2 (RVO2's reciprocal half at w = 1, bit for bit): the `social` predictor
lets a person make room for the robot in proportion to P(cooperative).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

RVO_EPSILON = 1e-5


@njit(cache=True, inline="always")
def _det(ax: float, ay: float, bx: float, by: float) -> float:
    return ax * by - ay * bx


@njit(cache=True)
def _lp1(
    pts: np.ndarray,
    dirs: np.ndarray,
    line_no: int,
    radius: float,
    opt_x: float,
    opt_y: float,
    direction_opt: bool,
    result: np.ndarray,
) -> bool:
    """linearProgram1: optimise along line `line_no`, clipped by lines 0..line_no-1."""
    px, py = pts[line_no, 0], pts[line_no, 1]
    dx, dy = dirs[line_no, 0], dirs[line_no, 1]
    dot = px * dx + py * dy
    disc = dot * dot + radius * radius - (px * px + py * py)
    if disc < 0.0:
        return False  # the max-speed circle misses this line entirely
    sq = math.sqrt(disc)
    t_left = -dot - sq
    t_right = -dot + sq
    for i in range(line_no):
        denom = _det(dx, dy, dirs[i, 0], dirs[i, 1])
        numer = _det(dirs[i, 0], dirs[i, 1], px - pts[i, 0], py - pts[i, 1])
        if abs(denom) <= RVO_EPSILON:
            if numer < 0.0:
                return False  # parallel and on the wrong side
            continue
        t = numer / denom
        if denom >= 0.0:
            t_right = min(t_right, t)
        else:
            t_left = max(t_left, t)
        if t_left > t_right:
            return False
    if direction_opt:
        if opt_x * dx + opt_y * dy > 0.0:
            result[0] = px + t_right * dx
            result[1] = py + t_right * dy
        else:
            result[0] = px + t_left * dx
            result[1] = py + t_left * dy
    else:
        t = dx * (opt_x - px) + dy * (opt_y - py)
        if t < t_left:
            t = t_left
        elif t > t_right:
            t = t_right
        result[0] = px + t * dx
        result[1] = py + t * dy
    return True


@njit(cache=True)
def _lp2(
    pts: np.ndarray,
    dirs: np.ndarray,
    n_lines: int,
    radius: float,
    opt_x: float,
    opt_y: float,
    direction_opt: bool,
    result: np.ndarray,
) -> int:
    """linearProgram2: closest velocity to opt inside the circle and all half-planes.

    Returns the number of lines satisfied before the first infeasible one
    (n_lines when the program is feasible).
    """
    if direction_opt:
        result[0] = opt_x * radius
        result[1] = opt_y * radius
    elif opt_x * opt_x + opt_y * opt_y > radius * radius:
        n = math.sqrt(opt_x * opt_x + opt_y * opt_y)
        result[0] = opt_x / n * radius
        result[1] = opt_y / n * radius
    else:
        result[0] = opt_x
        result[1] = opt_y
    tmp = np.empty(2)
    for i in range(n_lines):
        if _det(dirs[i, 0], dirs[i, 1], pts[i, 0] - result[0], pts[i, 1] - result[1]) > 0.0:
            tmp[0] = result[0]
            tmp[1] = result[1]
            if not _lp1(pts, dirs, i, radius, opt_x, opt_y, direction_opt, result):
                result[0] = tmp[0]
                result[1] = tmp[1]
                return i
    return n_lines


@njit(cache=True)
def _lp3(
    pts: np.ndarray,
    dirs: np.ndarray,
    n_lines: int,
    n_obst: int,
    begin: int,
    radius: float,
    result: np.ndarray,
) -> None:
    """linearProgram3: minimise the largest violation when lines begin.. are infeasible.

    The first n_obst lines (static obstacles) are copied into every projected
    program unchanged, so they stay hard; only agent lines are relaxed.
    """
    distance = 0.0
    proj_pts = np.empty((max(n_lines, 1), 2))
    proj_dirs = np.empty((max(n_lines, 1), 2))
    tmp = np.empty(2)
    for i in range(begin, n_lines):
        dix, diy = dirs[i, 0], dirs[i, 1]
        if _det(dix, diy, pts[i, 0] - result[0], pts[i, 1] - result[1]) > distance:
            proj_pts[:n_obst] = pts[:n_obst]
            proj_dirs[:n_obst] = dirs[:n_obst]
            n_proj = n_obst
            for j in range(n_obst, i):
                djx, djy = dirs[j, 0], dirs[j, 1]
                determinant = _det(dix, diy, djx, djy)
                if abs(determinant) <= RVO_EPSILON:
                    if dix * djx + diy * djy > 0.0:
                        continue  # same direction: line j is implied by line i
                    qx = 0.5 * (pts[i, 0] + pts[j, 0])
                    qy = 0.5 * (pts[i, 1] + pts[j, 1])
                else:
                    s = _det(djx, djy, pts[i, 0] - pts[j, 0], pts[i, 1] - pts[j, 1]) / determinant
                    qx = pts[i, 0] + s * dix
                    qy = pts[i, 1] + s * diy
                ex, ey = djx - dix, djy - diy
                en = math.sqrt(ex * ex + ey * ey)
                proj_pts[n_proj, 0] = qx
                proj_pts[n_proj, 1] = qy
                proj_dirs[n_proj, 0] = ex / en
                proj_dirs[n_proj, 1] = ey / en
                n_proj += 1
            tmp[0] = result[0]
            tmp[1] = result[1]
            if _lp2(proj_pts, proj_dirs, n_proj, radius, -diy, dix, True, result) < n_proj:
                # Only possible through floating-point error; keep the previous answer.
                result[0] = tmp[0]
                result[1] = tmp[1]
            distance = _det(dix, diy, pts[i, 0] - result[0], pts[i, 1] - result[1])


@njit(cache=True)
def _neighbours(
    i: int,
    pos: np.ndarray,
    sees_row: np.ndarray,
    neighbor_dist: float,
    k: int,
    nb_idx: np.ndarray,
    nb_d2: np.ndarray,
) -> int:
    """Agent i's neighbours within neighbor_dist, the nearest k, nearest first, into nb_idx
    (their squared distances into nb_d2); returns how many. RVO2 inserts into a sorted
    list; the line order matters to linearProgram2."""
    count = 0
    range_sq = neighbor_dist * neighbor_dist
    for j in range(pos.shape[0]):
        if j == i or not sees_row[j]:
            continue
        rx = pos[j, 0] - pos[i, 0]
        ry = pos[j, 1] - pos[i, 1]
        d2 = rx * rx + ry * ry
        if d2 >= range_sq or k == 0:
            continue
        if count < k:
            slot = count
            count += 1
        elif d2 < nb_d2[count - 1]:
            slot = count - 1
        else:
            continue
        while slot > 0 and nb_d2[slot - 1] > d2:
            nb_d2[slot] = nb_d2[slot - 1]
            nb_idx[slot] = nb_idx[slot - 1]
            slot -= 1
        nb_d2[slot] = d2
        nb_idx[slot] = j
    return count


@njit(cache=True)
def _orca_u(
    rpx: float,
    rpy: float,
    rvx: float,
    rvy: float,
    comb_r: float,
    inv_th: float,
    dt: float,
    dirs: np.ndarray,
    m: int,
) -> tuple[float, float]:
    """One neighbour's ORCA line (relative position rp, relative velocity rv): its direction
    into dirs[m]; returns u, the smallest change of rv that leaves the velocity obstacle."""
    dist_sq = rpx * rpx + rpy * rpy
    comb_r_sq = comb_r * comb_r
    if dist_sq > comb_r_sq:
        wx = rvx - inv_th * rpx
        wy = rvy - inv_th * rpy
        w_len_sq = wx * wx + wy * wy
        dot1 = wx * rpx + wy * rpy
        if dot1 < 0.0 and dot1 * dot1 > comb_r_sq * w_len_sq:
            # Project on the cut-off circle.
            w_len = math.sqrt(w_len_sq)
            ux_, uy_ = wx / w_len, wy / w_len
            dirs[m, 0] = uy_
            dirs[m, 1] = -ux_
            s = comb_r * inv_th - w_len
            return s * ux_, s * uy_
        # Project on the nearer leg.
        leg = math.sqrt(dist_sq - comb_r_sq)
        if _det(rpx, rpy, wx, wy) > 0.0:
            dirs[m, 0] = (rpx * leg - rpy * comb_r) / dist_sq
            dirs[m, 1] = (rpx * comb_r + rpy * leg) / dist_sq
        else:
            dirs[m, 0] = -(rpx * leg + rpy * comb_r) / dist_sq
            dirs[m, 1] = -(-rpx * comb_r + rpy * leg) / dist_sq
        dot2 = rvx * dirs[m, 0] + rvy * dirs[m, 1]
        return dot2 * dirs[m, 0] - rvx, dot2 * dirs[m, 1] - rvy
    # Already overlapping: resolve within one time step.
    inv_dt = 1.0 / dt
    wx = rvx - inv_dt * rpx
    wy = rvy - inv_dt * rpy
    w_len = math.sqrt(wx * wx + wy * wy)
    if w_len < 1e-12:
        wx, wy, w_len = 1.0, 0.0, 1.0  # exactly coincident: pick any direction
    ux_, uy_ = wx / w_len, wy / w_len
    dirs[m, 0] = uy_
    dirs[m, 1] = -ux_
    s = comb_r * inv_dt - w_len
    return s * ux_, s * uy_


@njit(cache=True)
def agent_velocity(
    i: int,
    pos: np.ndarray,
    vel: np.ndarray,
    radius: np.ndarray,
    pref_x: float,
    pref_y: float,
    max_speed: float,
    sees_row: np.ndarray,
    neighbor_dist: float,
    max_neighbors: int,
    time_horizon: float,
    dt: float,
    out: np.ndarray,
) -> int:
    """New ORCA velocity of agent i into `out`; returns how many LP lines were feasible.

    Returns -1 when linearProgram2 was feasible, else the index of the first
    infeasible line (linearProgram3 was used) so tests can see which path ran.
    """
    k = min(max_neighbors, pos.shape[0])
    nb_idx = np.empty(max(k, 1), dtype=np.int64)
    nb_d2 = np.empty(max(k, 1))
    count = _neighbours(i, pos, sees_row, neighbor_dist, k, nb_idx, nb_d2)
    pts = np.empty((max(count, 1), 2))
    dirs = np.empty((max(count, 1), 2))
    inv_th = 1.0 / time_horizon
    vix, viy = vel[i, 0], vel[i, 1]
    for m in range(count):
        j = nb_idx[m]
        ux, uy = _orca_u(
            pos[j, 0] - pos[i, 0],
            pos[j, 1] - pos[i, 1],
            vix - vel[j, 0],
            viy - vel[j, 1],
            radius[i] + radius[j],
            inv_th,
            dt,
            dirs,
            m,
        )
        share = 0.5 * sees_row[j]  # RVO2's reciprocal half; a weight below 1 takes less
        pts[m, 0] = vix + share * ux
        pts[m, 1] = viy + share * uy

    fail = _lp2(pts, dirs, count, max_speed, pref_x, pref_y, False, out)
    if fail < count:
        _lp3(pts, dirs, count, 0, fail, max_speed, out)
        return fail
    return -1


@njit(cache=True)
def preferred_velocities(
    pos: np.ndarray, goals: np.ndarray, v_pref: np.ndarray, dt: float, out: np.ndarray
) -> None:
    """Towards the goal at v_pref, slowing so as not to overshoot it within one step."""
    for i in range(pos.shape[0]):
        gx = goals[i, 0] - pos[i, 0]
        gy = goals[i, 1] - pos[i, 1]
        d = math.sqrt(gx * gx + gy * gy)
        if d < 1e-9:
            out[i, 0] = 0.0
            out[i, 1] = 0.0
            continue
        speed = min(v_pref[i], d / dt)
        out[i, 0] = gx / d * speed
        out[i, 1] = gy / d * speed


@njit(cache=True)
def orca_velocities(
    pos: np.ndarray,
    vel: np.ndarray,
    radius: np.ndarray,
    pref: np.ndarray,
    max_speed: np.ndarray,
    sees: np.ndarray,
    agents: np.ndarray,
    neighbor_dist: float,
    max_neighbors: int,
    time_horizon: float,
    dt: float,
) -> np.ndarray:
    """New velocities of `agents` (indices), all computed from the same current state."""
    out = np.empty((agents.shape[0], 2))
    tmp = np.empty(2)
    for a in range(agents.shape[0]):
        i = agents[a]
        agent_velocity(
            i,
            pos,
            vel,
            radius,
            pref[i, 0],
            pref[i, 1],
            max_speed[i],
            sees[i],
            neighbor_dist,
            max_neighbors,
            time_horizon,
            dt,
            tmp,
        )
        out[a, 0] = tmp[0]
        out[a, 1] = tmp[1]
    return out
