"""Shortest paths on the free space of a world with walls, for a disc of radius r.

A visibility graph (docs/buildings.md, "Routes"): around every wall end point and
polygon vertex sit 8 nodes on an octagon that circumscribes the circle of radius
r + EPS, and two nodes are joined when a disc of radius r can move straight from
one to the other without touching a wall (`swept_disc_hits`, exact). All-pairs
shortest paths over the nodes are computed once per world (scipy's Dijkstra), on the
first `route`; a query a -> b is then the best of "straight" and "a -> visible node
i -> ... -> visible node j -> b": two visibility sweeps and one (|Va|, |Vb|) minimum.
That suits the simulator's people (one world, many goals). A robot's map grows while it
drives (`maps/known.py` rebuilds the graph as walls come into view) and it has one goal:
`route_to` searches once per goal instead (one Dijkstra from the goal, cached), so a
rebuild costs no all-pairs search on the control path (6 ms for 130 nodes, measured).

Chosen over a grid + shortest path by measurement (shared 2-core machine): the
suite's 20 m room with pillars and tables gives 160 nodes, built once in ~0.3 s,
then a query takes ~0.15 ms; one scipy Dijkstra over an 8-connected 5 cm grid of
the same room (160 k cells) takes ~26 ms, and a person needs a query at every goal
change (scikit-image's MCP, the other candidate, is not installed). The path is
near the true shortest path for the disc: the octagon's corner slack is at most
(1/cos(pi/8) - 1)(r + EPS) ≈ 3 cm per vertex turned around; through a 1 m door
the route is within 9 mm of the straight line, a lower bound (16 nodes per
vertex: 2 mm, at twice the nodes).

Solid obstacles (counter-clockwise polygons) are filled: a point inside one is
not free even far from its edges; a clockwise polygon bounds the free space.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from ohsn_common.maps.geometry import (
    Walls,
    point_wall_distance,
    points_wall_distance,
    swept_disc_hits,
)

EPS = 0.02  # m of slack between a node's disc and the walls it turns around
N_AROUND = 8  # nodes per vertex


def signed_area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _inside(p: np.ndarray, poly: np.ndarray) -> bool:
    """Even-odd rule (ray to +x)."""
    x, y = float(p[0]), float(p[1])
    inside = False
    k = poly.shape[0]
    for i in range(k):
        x0, y0 = poly[i]
        x1, y1 = poly[(i + 1) % k]
        if (y0 > y) != (y1 > y) and x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
            inside = not inside
    return inside


def in_solid(p: np.ndarray, walls: Walls) -> bool:
    """p is inside a solid obstacle or outside a bounding wall."""
    for poly in walls.polygons:
        if poly.shape[0] < 3:
            continue
        if signed_area(poly) > 0.0:
            if _inside(p, poly):
                return True
        elif not _inside(p, poly):
            return True
    return False


def is_free(p: np.ndarray, walls: Walls, r: float) -> bool:
    """A disc of radius r centred at p touches no wall and is not inside an obstacle."""
    if walls.empty:
        return True
    if point_wall_distance(float(p[0]), float(p[1]), walls.segments) < r:
        return False
    return not in_solid(p, walls)


@njit(cache=True)
def _visible_from(
    p: np.ndarray, nodes: np.ndarray, r: float, segs: np.ndarray, out: np.ndarray
) -> None:
    for i in range(nodes.shape[0]):
        out[i] = not swept_disc_hits(p, nodes[i], r, segs)


@njit(cache=True)
def _edges(nodes: np.ndarray, r: float, segs: np.ndarray) -> np.ndarray:
    k = nodes.shape[0]
    w = np.zeros((k, k))
    for i in range(k):
        for j in range(i + 1, k):
            if not swept_disc_hits(nodes[i], nodes[j], r, segs):
                d = math.hypot(nodes[i, 0] - nodes[j, 0], nodes[i, 1] - nodes[j, 1])
                w[i, j] = d
                w[j, i] = d
    return w


def _candidates(walls: Walls, r: float) -> np.ndarray:
    ends = walls.segments.reshape(-1, 2)
    pts = [ends] + [p for p in walls.polygons]
    verts = np.unique(np.round(np.vstack(pts), 9), axis=0) if ends.size else np.empty((0, 2))
    rho = (r + EPS) / math.cos(math.pi / N_AROUND)
    ang = (np.arange(N_AROUND) + 0.5) * (2 * math.pi / N_AROUND)
    ring = rho * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    return (verts[:, None, :] + ring[None, :, :]).reshape(-1, 2)


GOAL_TREES = 8  # goals whose search trees a graph keeps (route_to)


@dataclass(eq=False)
class RouteGraph:
    """The visibility graph of one world for one disc radius (build with `route_graph`)."""

    walls: Walls
    radius: float
    nodes: np.ndarray  # (k, 2)
    weights: csr_matrix  # (k, k) edge lengths of the visibility graph
    _all_pairs: tuple[np.ndarray, np.ndarray] | None = None  # dist, pred: on first `route`
    _trees: dict[tuple[float, float], tuple[np.ndarray, np.ndarray]] | None = None

    @property
    def dist(self) -> np.ndarray:
        """(k, k) shortest node-to-node path lengths (inf: not connected)."""
        return self._pairs()[0]

    @property
    def pred(self) -> np.ndarray:
        """(k, k) Dijkstra predecessors."""
        return self._pairs()[1]

    def _pairs(self) -> tuple[np.ndarray, np.ndarray]:
        if self._all_pairs is None:
            if self.nodes.shape[0]:
                d, p = dijkstra(self.weights, directed=False, return_predecessors=True)
            else:
                d, p = np.empty((0, 0)), np.empty((0, 0), dtype=np.int64)
            self._all_pairs = (d, p)
        return self._all_pairs

    def _visible(self, p: np.ndarray, r: float) -> np.ndarray:
        out = np.zeros(self.nodes.shape[0], dtype=np.bool_)
        if self.nodes.shape[0]:
            _visible_from(np.asarray(p, float), self.nodes, r, self.walls.segments, out)
        return out

    def clear(self, a: np.ndarray, b: np.ndarray, r: float | None = None) -> bool:
        """The disc (of radius r, default the graph's) can move straight from a to b."""
        return not swept_disc_hits(
            np.asarray(a, float),
            np.asarray(b, float),
            self.radius if r is None else r,
            self.walls.segments,
        )

    def route(
        self, a: np.ndarray, b: np.ndarray, start_radius: float | None = None
    ) -> np.ndarray | None:
        """Waypoints after a, ending at b ((j, 2)), or None when b cannot be reached.

        `start_radius` (smaller than the graph's) is the clearance asked of the first leg
        only: someone already pushed closer to a wall than the graph's margin can still
        leave."""
        a, b = np.asarray(a, float), np.asarray(b, float)
        ra = self.radius if start_radius is None else start_radius
        if self.clear(a, b, ra):
            return b[None, :].copy()
        va = np.flatnonzero(self._visible(a, ra))
        vb = np.flatnonzero(self._visible(b, self.radius))
        if va.size == 0 or vb.size == 0:
            return None
        da = np.hypot(*(self.nodes[va] - a).T)
        db = np.hypot(*(self.nodes[vb] - b).T)
        total = da[:, None] + self.dist[np.ix_(va, vb)] + db[None, :]
        flat = int(np.argmin(total))
        if not math.isfinite(float(total.flat[flat])):
            return None
        i, j = va[flat // vb.size], vb[flat % vb.size]
        chain = [j]
        while chain[-1] != i:
            chain.append(int(self.pred[i, chain[-1]]))
        return np.vstack([self.nodes[chain[::-1]], b[None, :]])

    def route_to(
        self, a: np.ndarray, b: np.ndarray, start_radius: float | None = None
    ) -> np.ndarray | None:
        """`route`, by one search from the goal b (kept for the next query to b) instead of
        all pairs: the same shortest length, where two paths tie maybe the other one."""
        a, b = np.asarray(a, float), np.asarray(b, float)
        ra = self.radius if start_radius is None else start_radius
        if self.clear(a, b, ra):
            return b[None, :].copy()
        tree = self._tree(b)
        if tree is None:
            return None
        dist, pred = tree
        va = np.flatnonzero(self._visible(a, ra))
        if va.size == 0:
            return None
        total = np.hypot(*(self.nodes[va] - a).T) + dist[va]
        best = int(np.argmin(total))
        if not math.isfinite(float(total[best])):
            return None
        k = self.nodes.shape[0]
        chain = [int(va[best])]
        while chain[-1] != k:
            chain.append(int(pred[chain[-1]]))
        return np.vstack([self.nodes[chain[:-1]], b[None, :]])

    def _tree(self, b: np.ndarray):
        """Distances to b and the next node towards it (k: b itself), from one Dijkstra over
        the graph plus b joined to the nodes it sees; None when b sees no node."""
        key = (float(b[0]), float(b[1]))
        trees = self._trees if self._trees is not None else {}
        self._trees = trees
        if key in trees:
            return trees[key]
        vb = np.flatnonzero(self._visible(b, self.radius))
        if vb.size == 0:
            return None
        k = self.nodes.shape[0]
        db = np.maximum(np.hypot(*(self.nodes[vb] - b).T), 1e-12)  # 0 would be no edge
        w = self.weights.tocoo()
        rows = np.concatenate([w.row, np.full(vb.size, k), vb])
        cols = np.concatenate([w.col, vb, np.full(vb.size, k)])
        vals = np.concatenate([w.data, db, db])
        g = csr_matrix((vals, (rows, cols)), shape=(k + 1, k + 1))
        dist, pred = dijkstra(g, directed=False, indices=k, return_predecessors=True)
        if len(trees) >= GOAL_TREES:
            trees.pop(next(iter(trees)))
        trees[key] = (dist, pred)
        return trees[key]

    def length(self, a: np.ndarray, b: np.ndarray) -> float:
        """Shortest path length from a to b (inf when unreachable)."""
        wps = self.route(a, b)
        if wps is None:
            return math.inf
        pts = np.vstack([np.asarray(a, float)[None, :], wps])
        return float(np.sum(np.hypot(*np.diff(pts, axis=0).T)))


def route_graph(walls: Walls, r: float) -> RouteGraph:
    """Build the visibility graph of `walls` for a disc of radius r."""
    if walls.empty:
        return RouteGraph(walls, r, np.empty((0, 2)), csr_matrix((0, 0)))
    cand = _candidates(walls, r)
    nodes = np.ascontiguousarray(cand[free_mask(cand, walls, r + 0.5 * EPS)])
    return RouteGraph(walls, r, nodes, csr_matrix(_edges(nodes, r, walls.segments)))


def free_mask(pts: np.ndarray, walls: Walls, r: float) -> np.ndarray:
    """(n,) `is_free` of each point: one compiled distance sweep, then the solids' test."""
    pts = np.ascontiguousarray(pts, dtype=float).reshape(-1, 2)
    if walls.empty:
        return np.ones(pts.shape[0], dtype=bool)
    d = np.empty(pts.shape[0])
    points_wall_distance(pts, walls.segments, d)
    free = ~(d < r)
    if walls.polygons:
        for i in np.flatnonzero(free):
            free[i] = not in_solid(pts[i], walls)
    return free


@njit(cache=True)
def _edges_grown(
    nodes: np.ndarray, was: np.ndarray, old_w: np.ndarray, r: float, segs: np.ndarray,
    added: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """`_edges(nodes, r, segs)`, where `segs` are the old walls plus `added` and node i was
    old node was[i] (-1: new): an old edge stands unless an added wall cuts it (a wall only
    ever takes edges away), the rest is checked against every wall. Same pairs, same order,
    same arithmetic: the same matrix."""
    k = nodes.shape[0]
    w = np.zeros((k, k))
    for i in range(k):
        for j in range(i + 1, k):
            if was[i] >= 0 and was[j] >= 0:
                d = old_w[was[i], was[j]]
                if d > 0.0 and swept_disc_hits(nodes[i], nodes[j], r, added):
                    d = 0.0
            elif swept_disc_hits(nodes[i], nodes[j], r, segs):
                d = 0.0
            else:
                d = math.hypot(nodes[i, 0] - nodes[j, 0], nodes[i, 1] - nodes[j, 1])
            w[i, j] = d
            w[j, i] = d
    return w


def grown_graph(old: RouteGraph, walls: Walls, added: np.ndarray) -> RouteGraph:
    """`route_graph(walls, old.radius)` where `walls` are old.walls plus the segments `added`
    (no polygons): the same nodes, in the same order, and the same edges, built from the old
    graph. Only what involves a new node or a new wall is checked: a growing map's rebuild
    (maps/known.py) at a fraction of a build's cost."""
    r = old.radius
    if old.walls.polygons or walls.polygons:
        return route_graph(walls, r)
    cand = _candidates(walls, r)
    add = Walls(np.ascontiguousarray(added, dtype=float).reshape(-1, 4))
    # Which candidate was which old node: the same vertices give the same coordinates, exactly.
    k_old = old.nodes.shape[0]
    _, label = np.unique(np.vstack([old.nodes, cand]), axis=0, return_inverse=True)
    label = label.reshape(-1)
    old_of = np.full(k_old + cand.shape[0], -1, dtype=np.int64)
    old_of[label[:k_old]] = np.arange(k_old)
    was = old_of[label[k_old:]]
    # An old node only meets the new walls; a candidate that was not a node is new, or was not
    # free then and is not now (walls are only added): both are checked in full.
    old_free = was >= 0
    free = np.zeros(cand.shape[0], dtype=bool)
    free[old_free] = free_mask(cand[old_free], add, r + 0.5 * EPS)
    free[~old_free] = free_mask(cand[~old_free], walls, r + 0.5 * EPS)
    nodes = np.ascontiguousarray(cand[free])
    w = _edges_grown(nodes, np.ascontiguousarray(was[free]), old.weights.toarray(), r,
                     walls.segments, add.segments)  # fmt: skip
    return RouteGraph(walls, r, nodes, csr_matrix(w))


def path_length(points: np.ndarray) -> float:
    return float(np.sum(np.hypot(*np.diff(np.asarray(points, float), axis=0).T)))
