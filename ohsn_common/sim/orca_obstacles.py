"""Static obstacles for the ORCA port: RVO2's Obstacle vertices, obstacle k-D tree and
the obstacle half of Agent::computeNewVelocity (van den Berg et al. 2011, RVO2 2.0).

Polygons follow RVO2: counter-clockwise vertices enclose a solid obstacle,
clockwise ones a bounding wall around free space, two vertices make one
segment (seen from both sides). `obstacle_vertices` turns them, once per
world, into flat arrays: each vertex is the start of one edge (point, unit
direction to the next vertex, next/prev links, convexity). RVO2's
`processObstacles` splits edges while it builds its tree; those split
vertices (convex, same direction) are part of the arrays too, because they
change the ORCA lines (a split edge is two edges), and so does the tree's
visiting order (obstacle neighbours at equal distance keep it).
`agent_velocity_obst` is `orca.agent_velocity` with obstacle lines first:
hard constraints that linearProgram3 never relaxes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from ohsn_common.errors import ConfigError
from ohsn_common.sim.orca import RVO_EPSILON, _det, _lp2, _lp3, _neighbours, _orca_u
from ohsn_common.sim.orca_obstacle_lines import obstacle_line, obstacle_neighbours


@dataclass(frozen=True, eq=False)
class ObstacleVertices:
    """RVO2's obstacle vertices as flat arrays, with its obstacle k-D tree.

    Tree node k holds the edge starting at vertex `tree_vertex[k]`; its
    children are `tree_left[k]` / `tree_right[k]` (-1: none); node 0 is the root.
    """

    points: np.ndarray  # (V, 2) float64
    dirs: np.ndarray  # (V, 2) unit direction to the next vertex
    next: np.ndarray  # (V,) int64
    prev: np.ndarray  # (V,) int64
    convex: np.ndarray  # (V,) bool
    tree_vertex: np.ndarray  # (T,) int64
    tree_left: np.ndarray  # (T,) int64
    tree_right: np.ndarray  # (T,) int64

    @property
    def empty(self) -> bool:
        return self.points.shape[0] == 0

    def __deepcopy__(self, memo: dict) -> ObstacleVertices:
        # Static geometry: a cloned crowd shares it rather than copying a map per clone.
        return self


def _left_of(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    """RVO2's leftOf: > 0 when c is left of the directed line a -> b."""
    return float((a[0] - c[0]) * (b[1] - a[1]) - (a[1] - c[1]) * (b[0] - a[0]))


def obstacle_vertices(polygons: Sequence[np.ndarray]) -> ObstacleVertices:
    """RVO2's addObstacle for each polygon, then processObstacles (the tree, with its splits)."""
    pts: list[np.ndarray] = []
    nxt: list[int] = []
    prv: list[int] = []
    convex: list[bool] = []
    dirs: list[np.ndarray] = []
    for n_poly, poly in enumerate(polygons):
        v = np.asarray(poly, dtype=float)
        if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 2 or not np.isfinite(v).all():
            raise ConfigError(f"obstacle polygon {n_poly}: need >= 2 finite (x, y) vertices")
        k, base = v.shape[0], len(pts)
        for i in range(k):
            d = v[(i + 1) % k] - v[i]
            length = math.hypot(d[0], d[1])
            if length == 0.0:
                raise ConfigError(f"obstacle polygon {n_poly}: vertex {i} repeats the next one")
            pts.append(v[i].copy())
            dirs.append(d / length)
            nxt.append(base + (i + 1) % k)
            prv.append(base + (i - 1) % k)
            convex.append(k == 2 or _left_of(v[i - 1], v[i], v[(i + 1) % k]) >= 0.0)
    tree = _build_tree(pts, dirs, nxt, prv, convex)
    return ObstacleVertices(
        points=np.array(pts, dtype=float).reshape(-1, 2),
        dirs=np.array(dirs, dtype=float).reshape(-1, 2),
        next=np.array(nxt, dtype=np.int64),
        prev=np.array(prv, dtype=np.int64),
        convex=np.array(convex, dtype=np.bool_),
        tree_vertex=np.array(tree[0], dtype=np.int64),
        tree_left=np.array(tree[1], dtype=np.int64),
        tree_right=np.array(tree[2], dtype=np.int64),
    )


@njit(cache=True)
def _best_split(px: np.ndarray, py: np.ndarray, qx: np.ndarray, qy: np.ndarray) -> int:
    """RVO2's choice of split edge: the first edge i (p_i -> q_i) minimising
    (max, min) of the edge counts left and right of its line (split edges count twice)."""
    n = px.shape[0]
    best = 0
    min_left = n
    min_right = n
    for i in range(n):
        left = 0
        right = 0
        ex, ey = qx[i] - px[i], qy[i] - py[i]
        for j in range(n):
            if i == j:
                continue
            l1 = (px[i] - px[j]) * ey - (py[i] - py[j]) * ex
            l2 = (px[i] - qx[j]) * ey - (py[i] - qy[j]) * ex
            if l1 >= -RVO_EPSILON and l2 >= -RVO_EPSILON:
                left += 1
            elif l1 <= RVO_EPSILON and l2 <= RVO_EPSILON:
                right += 1
            else:
                left += 1
                right += 1
            if (max(left, right), min(left, right)) >= (
                max(min_left, min_right),
                min(min_left, min_right),
            ):
                break
        if (max(left, right), min(left, right)) < (
            max(min_left, min_right),
            min(min_left, min_right),
        ):
            min_left, min_right, best = left, right, i
    return best


def _split(
    i1: int, j1: int, pts: list, dirs: list, nxt: list, prv: list, convex: list
) -> tuple[int, bool]:
    """Split edge j1 where the line of edge i1 crosses it (RVO2: a new convex vertex with
    j1's direction); returns the new vertex and whether j1's start is left of i1's line."""
    i2, j2 = nxt[i1], nxt[j1]
    e, a, b = pts[i2] - pts[i1], pts[j1] - pts[i1], pts[j1] - pts[j2]
    t = (e[0] * a[1] - e[1] * a[0]) / (e[0] * b[1] - e[1] * b[0])
    new = len(pts)
    pts.append(pts[j1] + t * (pts[j2] - pts[j1]))
    dirs.append(dirs[j1].copy())
    nxt.append(j2)
    prv.append(j1)
    convex.append(True)
    nxt[j1] = new
    prv[j2] = new
    return new, _left_of(pts[i1], pts[i2], pts[j1]) > 0.0


def _partition(
    ids: list[int], pts: list, dirs: list, nxt: list, prv: list, convex: list
) -> tuple[int, list[int], list[int]]:
    """One node of RVO2's buildObstacleTreeRecursive: the split edge and both sides."""
    a = np.array([pts[k] for k in ids])
    b = np.array([pts[nxt[k]] for k in ids])
    i1 = ids[_best_split(a[:, 0].copy(), a[:, 1].copy(), b[:, 0].copy(), b[:, 1].copy())]
    left: list[int] = []
    right: list[int] = []
    for j1 in ids:
        if j1 == i1:
            continue
        l1 = _left_of(pts[i1], pts[nxt[i1]], pts[j1])
        l2 = _left_of(pts[i1], pts[nxt[i1]], pts[nxt[j1]])
        if l1 >= -RVO_EPSILON and l2 >= -RVO_EPSILON:
            left.append(j1)
        elif l1 <= RVO_EPSILON and l2 <= RVO_EPSILON:
            right.append(j1)
        else:
            new, j1_left = _split(i1, j1, pts, dirs, nxt, prv, convex)
            (left if j1_left else right).append(j1)
            (right if j1_left else left).append(new)
    return i1, left, right


def _build_tree(
    pts: list, dirs: list, nxt: list, prv: list, convex: list
) -> tuple[list[int], list[int], list[int]]:
    """RVO2's obstacle tree, depth first and left first like its recursion (so split vertices
    get RVO2's numbers), with an explicit stack (a map's contours may be deep)."""
    vertex: list[int] = []
    left: list[int] = []
    right: list[int] = []
    stack: list[tuple[list[int], int, bool]] = [(list(range(len(pts))), -1, True)]
    while stack:
        ids, parent, is_left = stack.pop()
        if not ids:
            continue
        node = len(vertex)
        if parent >= 0:
            (left if is_left else right)[parent] = node
        i1, ids_left, ids_right = _partition(ids, pts, dirs, nxt, prv, convex)
        vertex.append(i1)
        left.append(-1)
        right.append(-1)
        stack.append((ids_right, node, False))
        stack.append((ids_left, node, True))
    return vertex, left, right


@njit(cache=True)
def _obstacle_lines(
    px: float, py: float, vx: float, vy: float, radius: float, max_speed: float,
    time_horizon_obst: float, extra: int, o_points: np.ndarray, o_dirs: np.ndarray,
    o_next: np.ndarray, o_prev: np.ndarray, o_convex: np.ndarray, o_tree_vertex: np.ndarray,
    o_tree_left: np.ndarray, o_tree_right: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, int]:  # fmt: skip
    """An agent's obstacle ORCA lines (RVO2's obstacle neighbours within
    time_horizon_obst * max_speed + radius), in arrays with `extra` rows to spare."""
    n_vert = o_points.shape[0]
    ob_idx = np.empty(max(n_vert, 1), dtype=np.int64)
    ob_d2 = np.empty(max(n_vert, 1))
    reach = time_horizon_obst * max_speed + radius
    n_ob = obstacle_neighbours(
        px, py, reach * reach, o_points, o_next, o_tree_vertex, o_tree_left, o_tree_right,
        ob_idx, ob_d2,
    )  # fmt: skip
    pts = np.empty((max(n_ob + extra, 1), 2))
    dirs = np.empty((max(n_ob + extra, 1), 2))
    n_obst = 0
    for m in range(n_ob):
        n_obst = obstacle_line(
            ob_idx[m], px, py, vx, vy, radius, 1.0 / time_horizon_obst,
            o_points, o_dirs, o_next, o_prev, o_convex, pts, dirs, n_obst,
        )  # fmt: skip
    return pts, dirs, n_obst


@njit(cache=True)
def agent_velocity_obst(
    i: int, pos: np.ndarray, vel: np.ndarray, radius: np.ndarray, pref_x: float, pref_y: float,
    max_speed: float, sees_row: np.ndarray, neighbor_dist: float, max_neighbors: int,
    time_horizon: float, time_horizon_obst: float, dt: float,
    o_points: np.ndarray, o_dirs: np.ndarray, o_next: np.ndarray, o_prev: np.ndarray,
    o_convex: np.ndarray, o_tree_vertex: np.ndarray, o_tree_left: np.ndarray,
    o_tree_right: np.ndarray, out: np.ndarray,
) -> int:  # fmt: skip
    """`orca.agent_velocity` among static obstacles (RVO2's computeNeighbors +
    computeNewVelocity); with no obstacle vertices it returns the same bits."""
    px, py = pos[i, 0], pos[i, 1]
    vix, viy = vel[i, 0], vel[i, 1]
    k = min(max_neighbors, pos.shape[0])
    nb_idx = np.empty(max(k, 1), dtype=np.int64)
    nb_d2 = np.empty(max(k, 1))
    count = _neighbours(i, pos, sees_row, neighbor_dist, k, nb_idx, nb_d2)
    pts, dirs, n_obst = _obstacle_lines(
        px, py, vix, viy, radius[i], max_speed, time_horizon_obst, count, o_points, o_dirs,
        o_next, o_prev, o_convex, o_tree_vertex, o_tree_left, o_tree_right,
    )  # fmt: skip
    inv_th = 1.0 / time_horizon
    for m in range(count):
        j = nb_idx[m]
        ux, uy = _orca_u(
            pos[j, 0] - px, pos[j, 1] - py, vix - vel[j, 0], viy - vel[j, 1],
            radius[i] + radius[j], inv_th, dt, dirs, n_obst + m,
        )  # fmt: skip
        share = 0.5 * sees_row[j]  # agents share the avoidance; obstacles take none of it
        pts[n_obst + m, 0] = vix + share * ux
        pts[n_obst + m, 1] = viy + share * uy
    n_lines = n_obst + count
    fail = _lp2(pts, dirs, n_lines, max_speed, pref_x, pref_y, False, out)
    if fail < n_lines:
        _lp3(pts, dirs, n_lines, n_obst, fail, max_speed, out)
        return fail
    return -1


@njit(cache=True)
def orca_velocities_obst(
    pos: np.ndarray, vel: np.ndarray, radius: np.ndarray, pref: np.ndarray,
    max_speed: np.ndarray, sees: np.ndarray, agents: np.ndarray, neighbor_dist: float,
    max_neighbors: int, time_horizon: float, time_horizon_obst: float, dt: float,
    o_points: np.ndarray, o_dirs: np.ndarray, o_next: np.ndarray, o_prev: np.ndarray,
    o_convex: np.ndarray, o_tree_vertex: np.ndarray, o_tree_left: np.ndarray,
    o_tree_right: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """`orca.orca_velocities` among static obstacles (the `o_*` arrays of ObstacleVertices)."""
    out = np.empty((agents.shape[0], 2))
    tmp = np.empty(2)
    for a in range(agents.shape[0]):
        i = agents[a]
        agent_velocity_obst(
            i, pos, vel, radius, pref[i, 0], pref[i, 1], max_speed[i], sees[i], neighbor_dist,
            max_neighbors, time_horizon, time_horizon_obst, dt, o_points, o_dirs, o_next, o_prev,
            o_convex, o_tree_vertex, o_tree_left, o_tree_right, tmp,
        )  # fmt: skip
        out[a, 0] = tmp[0]
        out[a, 1] = tmp[1]
    return out


@njit(cache=True)
def keep_obstacle_lines(
    limited: np.ndarray, orca: np.ndarray, pos: np.ndarray, vel: np.ndarray,
    radius: np.ndarray, max_speed: np.ndarray, agents: np.ndarray, time_horizon_obst: float,
    o_points: np.ndarray, o_dirs: np.ndarray, o_next: np.ndarray, o_prev: np.ndarray,
    o_convex: np.ndarray, o_tree_vertex: np.ndarray, o_tree_left: np.ndarray,
    o_tree_right: np.ndarray,
) -> int:  # fmt: skip
    """Where a limit applied after ORCA (the crowd's heading limit) turned agents[a]'s velocity
    into one that breaks an obstacle line of its state, take ORCA's velocity back: walls stay
    hard. In place on `limited`; returns how many were taken back."""
    taken = 0
    for a in range(agents.shape[0]):
        i = agents[a]
        vx, vy = limited[a, 0], limited[a, 1]
        if vx == orca[a, 0] and vy == orca[a, 1]:
            continue
        pts, dirs, n = _obstacle_lines(
            pos[i, 0], pos[i, 1], vel[i, 0], vel[i, 1], radius[i], max_speed[i],
            time_horizon_obst, 0, o_points, o_dirs, o_next, o_prev, o_convex, o_tree_vertex,
            o_tree_left, o_tree_right,
        )  # fmt: skip
        for m in range(n):
            if _det(dirs[m, 0], dirs[m, 1], pts[m, 0] - vx, pts[m, 1] - vy) > RVO_EPSILON:
                limited[a, 0], limited[a, 1] = orca[a, 0], orca[a, 1]
                taken += 1
                break
    return taken


def obstacle_args(obst: ObstacleVertices) -> tuple[np.ndarray, ...]:
    """The `o_*` arguments of the kernels above, in order."""
    return (
        obst.points, obst.dirs, obst.next, obst.prev, obst.convex,
        obst.tree_vertex, obst.tree_left, obst.tree_right,
    )  # fmt: skip


# The open plane: no vertex, no tree.
NO_OBSTACLES = obstacle_vertices(())
