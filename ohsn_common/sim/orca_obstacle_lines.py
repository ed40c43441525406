"""RVO2's obstacle neighbours of an agent (KdTree::queryObstacleTreeRecursive) and one
static obstacle edge's ORCA line (the obstacle part of Agent::computeNewVelocity).

Relative positions are taken from the agent at p (velocity v, radius r); the
velocity obstacle of an edge is truncated at time_horizon_obst (cut-off
centres at vertex / tau). The line goes into pts/dirs at row n; each function
returns the new number of lines. Line points are absolute velocities, as for
agent lines, but the obstacle takes none of the avoidance (no half).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ohsn_common.sim.orca import RVO_EPSILON, _det


@njit(cache=True, inline="always")
def _put(
    pts: np.ndarray, dirs: np.ndarray, n: int, px: float, py: float, dx: float, dy: float
) -> int:
    pts[n, 0], pts[n, 1] = px, py
    dirs[n, 0], dirs[n, 1] = dx, dy
    return n + 1


@njit(cache=True)
def _covered(
    r1x: float, r1y: float, r2x: float, r2y: float, inv_t: float, radius: float,
    pts: np.ndarray, dirs: np.ndarray, n: int,
) -> bool:  # fmt: skip
    """Both cut-off centres are already beyond an earlier obstacle line (by radius / tau)."""
    for j in range(n):
        a = _det(inv_t * r1x - pts[j, 0], inv_t * r1y - pts[j, 1], dirs[j, 0], dirs[j, 1])
        b = _det(inv_t * r2x - pts[j, 0], inv_t * r2y - pts[j, 1], dirs[j, 0], dirs[j, 1])
        if a - inv_t * radius >= -RVO_EPSILON and b - inv_t * radius >= -RVO_EPSILON:
            return True
    return False


@njit(cache=True)
def _leg(rx: float, ry: float, radius: float, left: bool) -> tuple[float, float]:
    """Direction of the tangent from the agent to the disc of `radius` round the vertex at
    relative position (rx, ry): the left or the right leg."""
    d2 = rx * rx + ry * ry
    leg = math.sqrt(d2 - radius * radius)
    if left:
        return (rx * leg - ry * radius) / d2, (rx * radius + ry * leg) / d2
    return (rx * leg + ry * radius) / d2, (-rx * radius + ry * leg) / d2


@njit(cache=True)
def _cutoff_circle(
    cx: float, cy: float, vx: float, vy: float, radius: float, inv_t: float,
    pts: np.ndarray, dirs: np.ndarray, n: int,
) -> int:  # fmt: skip
    """Project the velocity on the cut-off circle round (cx, cy)."""
    wx, wy = vx - cx, vy - cy
    w = math.sqrt(wx * wx + wy * wy)
    ux, uy = wx / w, wy / w
    return _put(pts, dirs, n, cx + radius * inv_t * ux, cy + radius * inv_t * uy, uy, -ux)


@njit(cache=True)
def _on_line(
    cx: float, cy: float, dx: float, dy: float, radius: float, inv_t: float,
    pts: np.ndarray, dirs: np.ndarray, n: int,
) -> int:  # fmt: skip
    """A line of direction d through the point radius / tau left of (cx, cy)."""
    return _put(pts, dirs, n, cx - radius * inv_t * dy, cy + radius * inv_t * dx, dx, dy)


@njit(cache=True)
def _project(
    o1: int, o2: int, llx: float, lly: float, rlx: float, rly: float, px: float, py: float,
    vx: float, vy: float, radius: float, inv_t: float, points: np.ndarray, o_dirs: np.ndarray,
    o_prev: np.ndarray, convex: np.ndarray, pts: np.ndarray, dirs: np.ndarray, n: int,
) -> int:  # fmt: skip
    """The velocity projected on the nearest boundary of the truncated velocity obstacle
    (legs llx/rlx, cut-off circles, cut-off line); a "foreign" leg adds no line."""
    nb = o_prev[o1]
    left_foreign = convex[o1] and _det(llx, lly, -o_dirs[nb, 0], -o_dirs[nb, 1]) >= 0.0
    if left_foreign:  # the left leg would point into the neighbouring edge
        llx, lly = -o_dirs[nb, 0], -o_dirs[nb, 1]
    right_foreign = convex[o2] and _det(rlx, rly, o_dirs[o2, 0], o_dirs[o2, 1]) <= 0.0
    if right_foreign:
        rlx, rly = o_dirs[o2, 0], o_dirs[o2, 1]
    lcx, lcy = inv_t * (points[o1, 0] - px), inv_t * (points[o1, 1] - py)
    rcx, rcy = inv_t * (points[o2, 0] - px), inv_t * (points[o2, 1] - py)
    cvx, cvy = rcx - lcx, rcy - lcy
    same = o1 == o2
    t = 0.5 if same else ((vx - lcx) * cvx + (vy - lcy) * cvy) / (cvx * cvx + cvy * cvy)
    t_left = (vx - lcx) * llx + (vy - lcy) * lly
    t_right = (vx - rcx) * rlx + (vy - rcy) * rly
    if (t < 0.0 and t_left < 0.0) or (same and t_left < 0.0 and t_right < 0.0):
        return _cutoff_circle(lcx, lcy, vx, vy, radius, inv_t, pts, dirs, n)
    if t > 1.0 and t_right < 0.0:
        return _cutoff_circle(rcx, rcy, vx, vy, radius, inv_t, pts, dirs, n)
    d_cut = d_left = d_right = math.inf
    if not (t < 0.0 or t > 1.0 or same):
        d_cut = (vx - lcx - t * cvx) ** 2 + (vy - lcy - t * cvy) ** 2
    if t_left >= 0.0:
        d_left = (vx - lcx - t_left * llx) ** 2 + (vy - lcy - t_left * lly) ** 2
    if t_right >= 0.0:
        d_right = (vx - rcx - t_right * rlx) ** 2 + (vy - rcy - t_right * rly) ** 2
    if d_cut <= d_left and d_cut <= d_right:
        return _on_line(lcx, lcy, -o_dirs[o1, 0], -o_dirs[o1, 1], radius, inv_t, pts, dirs, n)
    if d_left <= d_right:
        if left_foreign:
            return n
        return _on_line(lcx, lcy, llx, lly, radius, inv_t, pts, dirs, n)
    if right_foreign:
        return n
    return _on_line(rcx, rcy, -rlx, -rly, radius, inv_t, pts, dirs, n)


@njit(cache=True)
def obstacle_line(
    o1: int, px: float, py: float, vx: float, vy: float, radius: float, inv_t: float,
    points: np.ndarray, o_dirs: np.ndarray, o_next: np.ndarray, o_prev: np.ndarray,
    convex: np.ndarray, pts: np.ndarray, dirs: np.ndarray, n: int,
) -> int:  # fmt: skip
    """The ORCA line of the edge starting at vertex o1 (none if covered or foreign)."""
    o2 = o_next[o1]
    r1x, r1y = points[o1, 0] - px, points[o1, 1] - py
    r2x, r2y = points[o2, 0] - px, points[o2, 1] - py
    if _covered(r1x, r1y, r2x, r2y, inv_t, radius, pts, dirs, n):
        return n
    d1 = r1x * r1x + r1y * r1y
    d2 = r2x * r2x + r2y * r2y
    r_sq = radius * radius
    ex, ey = points[o2, 0] - points[o1, 0], points[o2, 1] - points[o1, 1]
    s = (-r1x * ex - r1y * ey) / (ex * ex + ey * ey)
    d_line = (-r1x - s * ex) ** 2 + (-r1y - s * ey) ** 2
    if s < 0.0 and d1 <= r_sq:  # overlapping the left vertex (ignored if non-convex)
        if convex[o1]:
            w = math.sqrt(d1)
            n = _put(pts, dirs, n, 0.0, 0.0, -r1y / w, r1x / w)
        return n
    if s > 1.0 and d2 <= r_sq:  # the right vertex: its own edge handles it unless convex
        if convex[o2] and _det(r2x, r2y, o_dirs[o2, 0], o_dirs[o2, 1]) >= 0.0:
            w = math.sqrt(d2)
            n = _put(pts, dirs, n, 0.0, 0.0, -r2y / w, r2x / w)
        return n
    if 0.0 <= s <= 1.0 and d_line <= r_sq:  # overlapping the edge itself
        return _put(pts, dirs, n, 0.0, 0.0, -o_dirs[o1, 0], -o_dirs[o1, 1])
    if s < 0.0 and d_line <= r_sq:  # seen obliquely: the left vertex alone defines the VO
        if not convex[o1]:
            return n
        llx, lly = _leg(r1x, r1y, radius, True)
        rlx, rly = _leg(r1x, r1y, radius, False)
        o2 = o1
    elif s > 1.0 and d_line <= r_sq:  # ... the right vertex alone
        if not convex[o2]:
            return n
        llx, lly = _leg(r2x, r2y, radius, True)
        rlx, rly = _leg(r2x, r2y, radius, False)
        o1 = o2
    else:  # a non-convex vertex's leg extends the cut-off line
        llx, lly = _leg(r1x, r1y, radius, True) if convex[o1] else (-o_dirs[o1, 0], -o_dirs[o1, 1])
        rlx, rly = _leg(r2x, r2y, radius, False) if convex[o2] else (o_dirs[o1, 0], o_dirs[o1, 1])
    return _project(
        o1, o2, llx, lly, rlx, rly, px, py, vx, vy, radius, inv_t, points, o_dirs, o_prev,
        convex, pts, dirs, n,
    )  # fmt: skip


@njit(cache=True)
def _insert_obstacle(
    o1: int, px: float, py: float, points: np.ndarray, nxt: np.ndarray, range_sq: float,
    nb_idx: np.ndarray, nb_d2: np.ndarray, count: int,
) -> int:  # fmt: skip
    """Agent::insertObstacleNeighbor: keep edge o1 if its segment is within range, sorted."""
    o2 = nxt[o1]
    ex, ey = points[o2, 0] - points[o1, 0], points[o2, 1] - points[o1, 1]
    r = ((px - points[o1, 0]) * ex + (py - points[o1, 1]) * ey) / (ex * ex + ey * ey)
    if r < 0.0:
        dx, dy = px - points[o1, 0], py - points[o1, 1]
    elif r > 1.0:
        dx, dy = px - points[o2, 0], py - points[o2, 1]
    else:
        dx, dy = px - (points[o1, 0] + r * ex), py - (points[o1, 1] + r * ey)
    d2 = dx * dx + dy * dy
    if d2 >= range_sq:
        return count
    slot = count
    while slot > 0 and d2 < nb_d2[slot - 1]:
        nb_d2[slot] = nb_d2[slot - 1]
        nb_idx[slot] = nb_idx[slot - 1]
        slot -= 1
    nb_d2[slot] = d2
    nb_idx[slot] = o1
    return count + 1


@njit(cache=True)
def obstacle_neighbours(
    px: float, py: float, range_sq: float, points: np.ndarray, nxt: np.ndarray,
    tree_vertex: np.ndarray, tree_left: np.ndarray, tree_right: np.ndarray,
    nb_idx: np.ndarray, nb_d2: np.ndarray,
) -> int:  # fmt: skip
    """KdTree::queryObstacleTreeRecursive for an agent at (px, py): the edges it is on the
    outer (right) side of, within range, nearest first (ties in the tree's order); returns
    how many. In-order walk with an explicit stack: phase 0 = near side, 1 = this node."""
    n_nodes = tree_vertex.shape[0]
    if n_nodes == 0:
        return 0
    stack = np.empty(2 * n_nodes, dtype=np.int64)
    phase = np.empty(2 * n_nodes, dtype=np.int64)
    stack[0] = 0
    phase[0] = 0
    top = 1
    count = 0
    while top > 0:
        top -= 1
        node, ph = stack[top], phase[top]
        o1 = tree_vertex[node]
        o2 = nxt[o1]
        ex, ey = points[o2, 0] - points[o1, 0], points[o2, 1] - points[o1, 1]
        left_of = _det(points[o1, 0] - px, points[o1, 1] - py, ex, ey)
        near = tree_left[node] if left_of >= 0.0 else tree_right[node]
        far = tree_right[node] if left_of >= 0.0 else tree_left[node]
        if ph == 0:
            stack[top], phase[top] = node, 1
            top += 1
            if near >= 0:
                stack[top], phase[top] = near, 0
                top += 1
            continue
        if left_of * left_of / (ex * ex + ey * ey) < range_sq:
            if left_of < 0.0:
                count = _insert_obstacle(o1, px, py, points, nxt, range_sq, nb_idx, nb_d2, count)
            if far >= 0:
                stack[top], phase[top] = far, 0
                top += 1
    return count
