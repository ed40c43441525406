"""ORCA humans among walls: each follows a shortest route on the free space (maps/route.py).

ORCA alone only avoids what is near; behind a wall a person heading straight for
its goal pushes against the wall forever. So every person here keeps the
waypoints of its route and heads for the furthest one it can walk to in a
straight line (a disc of its radius clears every wall on the way); when even the
current waypoint is out of reach (ORCA pushed it aside), it plans again from
where it stands. New goals are drawn where the scenario sends people (a flow's
boxes, or the circle) and only where they are free and reachable.
"""

from __future__ import annotations

import copy

import numpy as np
from numba import njit

from ohsn_common.maps.geometry import Walls, swept_disc_hits
from ohsn_common.maps.route import RouteGraph, is_free
from ohsn_common.sim.config import Scenario
from ohsn_common.sim.crowd import OrcaCrowd, circle_point
from ohsn_common.sim.orca_obstacles import ObstacleVertices

GOAL_DRAWS = 200  # tries for a free, reachable goal before the old one is kept


def draw_in_box(rng: np.random.Generator, box: tuple[float, ...]) -> np.ndarray:
    return np.array([rng.uniform(box[0], box[2]), rng.uniform(box[1], box[3])])


@njit(cache=True)
def count_wall_contacts(
    h0: np.ndarray, h1: np.ndarray, radius: np.ndarray, present: np.ndarray, segs: np.ndarray
) -> int:
    """People whose disc, moving h0 -> h1, touched a wall."""
    hits = 0
    for i in range(h0.shape[0]):
        if present[i] and swept_disc_hits(h0[i], h1[i], radius[i], segs):
            hits += 1
    return hits


class RoutedCrowd(OrcaCrowd):
    """OrcaCrowd whose people aim at route waypoints; `flow[i]` is person i's flow (-1: circle)."""

    def __init__(
        self,
        scenario: Scenario,
        pos: np.ndarray,
        goals: np.ndarray,
        v_pref: np.ndarray,
        cooperative: np.ndarray,
        goal_rngs: list[np.random.Generator],
        walls: Walls,
        graph: RouteGraph,
        flow: np.ndarray,
        obstacles: ObstacleVertices | None = None,
    ) -> None:
        super().__init__(scenario, pos, goals, v_pref, cooperative, goal_rngs, obstacles)
        self.walls = walls
        self.graph = graph
        self.flow = flow.astype(np.int64)
        self.leg = np.zeros(self.n, dtype=np.int64)  # 0: to the flow's goal box, 1: back
        self._routes: list[np.ndarray] = [self._plan(i) for i in range(self.n)]
        self._aim = self.goals.copy()

    # -- routes -------------------------------------------------------------------
    def _plan(self, i: int) -> np.ndarray:
        wps = self.graph.route(self.pos[i], self.goals[i], start_radius=self.radius[i])
        return self.goals[i][None, :].copy() if wps is None else wps

    def _aim_points(self) -> np.ndarray:
        # A waypoint is skipped only when the next one is in reach with ORCA's radius
        # (radius + safety_space: ORCA will not walk a line closer to a wall than that); a
        # route is planned again only when the disc itself cannot reach its waypoint (pushed
        # off it). Checking both with ORCA's radius re-planned at every step anyone stood
        # near a wall (measured: 10x the open plane's step).
        r, r_orca, segs, pos = self.radius, self._orca_radius, self.walls.segments, self.pos
        for i in range(self.n):
            wps = self._routes[i]
            if swept_disc_hits(pos[i], wps[0], r[i], segs):  # pushed off the route: plan again
                wps = self._routes[i] = self._plan(i)
            while wps.shape[0] > 1 and not swept_disc_hits(pos[i], wps[1], r_orca[i], segs):
                wps = self._routes[i] = wps[1:]
            self._aim[i] = wps[0]
        return self._aim

    # -- goals --------------------------------------------------------------------
    def _target_box(self, i: int) -> tuple[float, ...]:
        f = self.scenario.layout.flows[self.flow[i]]
        return f.goal if self.leg[i] == 0 else f.start

    def _draw_point(self, i: int) -> np.ndarray:
        rng = self._goal_rngs[i]
        if self.flow[i] < 0:
            return circle_point(rng, self.scenario)
        return draw_in_box(rng, self._target_box(i))

    def _new_goal(self, i: int) -> np.ndarray:
        hc = self.scenario.humans
        if self.flow[i] >= 0 and np.hypot(*(self.goals[i] - self.pos[i])) < hc.goal_tolerance:
            self.leg[i] = 1 - self.leg[i]  # arrived: walk back
        clearance = self.radius[i] + self.scenario.layout.clearance
        for _ in range(GOAL_DRAWS):
            g = self._draw_point(i)
            if not is_free(g, self.walls, clearance):
                continue
            wps = self.graph.route(self.pos[i], g, start_radius=self.radius[i])
            if wps is not None:
                self._routes[i] = wps
                return g
        return self.goals[i]

    def clone(self) -> RoutedCrowd:
        # The walls and the graph are shared, read-only: copying them per roll-out would
        # cost more than the roll-out.
        memo: dict[int, object] = {id(self.walls): self.walls, id(self.graph): self.graph}
        if self.obstacles is not None:
            memo[id(self.obstacles)] = self.obstacles
        return copy.deepcopy(self, memo)


def route_lengths(crowd: RoutedCrowd) -> np.ndarray:
    """Remaining route length of each person (for diagnostics and tests)."""
    out = np.empty(crowd.n)
    for i in range(crowd.n):
        pts = np.vstack([crowd.pos[i][None, :], crowd._routes[i]])
        out[i] = float(np.sum(np.hypot(*np.diff(pts, axis=0).T)))
    return out if crowd.n else np.zeros(0)
