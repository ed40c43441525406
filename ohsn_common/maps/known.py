"""The walls a robot has seen, and the shortest route on them (docs/buildings.md, "Routes").

A robot with a localised map knows the walls near it (`Observation.walls`); `KnownMap`
keeps every wall seen in the episode and plans a shortest route on them for the robot's
disc (maps/route.py). The ORCA and social-force robots head for the route's next waypoint
(`aim`); Stage III's planner heads for a point a look-ahead along it (`lookahead`). In the
open plane nothing is ever seen and both return the goal itself (the same object), so the
open-plane runs are exactly what they were.
"""

from __future__ import annotations

import math

import numpy as np

from ohsn_common.maps.geometry import Walls, swept_disc_hits
from ohsn_common.maps.route import RouteGraph, grown_graph, route_graph

MARGIN = 0.1  # m the route keeps from walls beyond the robot's radius
GIVEN_END_TOL_M = 0.5  # a given route (Nav2's) serves only the goal it ends at, this near
SAMPLE = 0.25  # m between the route points `lookahead` tries, walking back towards the robot


class KnownMap:
    def __init__(self, radius: float) -> None:
        self.radius = radius
        self._seen: set[tuple[float, ...]] = set()
        self._graph: RouteGraph | None = None
        self._given: np.ndarray | None = None  # a route from outside (Nav2's Path), if any
        self._last: np.ndarray | None = None  # the walls of the last update
        self.segments = np.empty((0, 4))
        self.walls = Walls(self.segments)

    def reset(self) -> None:
        self.__init__(self.radius)  # type: ignore[misc]

    @property
    def empty(self) -> bool:
        """No wall seen (a given route may still be followed: `given`)."""
        return self._graph is None

    @property
    def given(self) -> bool:
        return self._given is not None

    def follow(self, points: np.ndarray | None) -> None:
        """Take a global route from outside ((k, 2), e.g. Nav2's planner), or None: our own.
        It is used while it ends at the goal (GIVEN_END_TOL_M); the look-ahead along it still
        never cuts a corner of the walls seen."""
        self._given = None if points is None else np.asarray(points, dtype=float).reshape(-1, 2)

    def update(self, walls: np.ndarray) -> None:
        # Most steps see the walls the last one saw: nothing to do (measured: the set below
        # costs ~40 us a step for 10 segments, this test ~3 us).
        if self._last is not None and np.array_equal(walls, self._last):
            return
        self._last = np.array(walls, dtype=float)
        new = {tuple(s) for s in self._last.tolist()} - self._seen  # (tolist: floats, fast)
        if not new:
            return
        self._seen |= new
        self.segments = np.array(sorted(self._seen), dtype=float).reshape(-1, 4)
        self.walls = Walls(self.segments)
        if self._graph is None:
            self._graph = route_graph(self.walls, self.radius + MARGIN)
        else:  # the same graph, from the last one: only new walls and nodes are checked
            self._graph = grown_graph(self._graph, self.walls, np.array(sorted(new)))

    def route(self, p: np.ndarray, goal: np.ndarray) -> np.ndarray | None:
        """Waypoints after p, ending at the goal; None when nothing is known or no route."""
        given = self._given
        ends_at_goal = (
            given is not None
            and given.shape[0] >= 2
            and (math.hypot(*(given[-1] - np.asarray(goal, float))) <= GIVEN_END_TOL_M)
        )
        if ends_at_goal:
            assert given is not None
            return _rest_of(given, np.asarray(p, float), np.asarray(goal, float))
        if self._graph is None:
            return None
        return self._graph.route_to(p, goal, start_radius=0.5 * self.radius)

    def aim(self, p: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The next waypoint towards the goal (the goal itself when nothing is in the way)."""
        wps = self.route(p, goal)
        return goal if wps is None else wps[0]

    def lookahead(self, p: np.ndarray, goal: np.ndarray, distance: float) -> np.ndarray:
        """The point `distance` along the route from p, or the farthest route point before it
        that the robot's disc can reach in a straight line (so that heading for it never cuts a
        corner); the goal itself when the way to it is straight (or unknown)."""
        wps = self.route(p, goal)
        if wps is None or wps.shape[0] == 1:
            return goal
        pts = np.vstack([np.asarray(p, float)[None, :], wps])
        seg = np.hypot(*np.diff(pts, axis=0).T)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        first = float(cum[1])  # the first waypoint is visible from p by construction
        s = min(distance, float(cum[-1]))
        while s > first:
            q = _along(pts, cum, s)
            if not swept_disc_hits(pts[0], q, self.radius, self.segments):
                return q
            s -= SAMPLE
        return wps[0] if distance >= first else _along(pts, cum, distance)


def _rest_of(route: np.ndarray, p: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """The route's points after the point of it nearest p, ending at the goal itself."""
    a, b = route[:-1], route[1:]
    ab = b - a
    ll = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
    t = np.clip(np.einsum("ij,ij->i", p[None] - a, ab) / ll, 0.0, 1.0)
    d = np.hypot(*(a + t[:, None] * ab - p[None]).T)
    i = int(np.argmin(d))  # the segment the robot is on (nearest); what follows is ahead
    return np.vstack([route[i + 1 : -1], goal[None]])


def _along(pts: np.ndarray, cum: np.ndarray, s: float) -> np.ndarray:
    """The point at arc length s along the polyline pts (cum: its cumulative lengths)."""
    i = min(int(np.searchsorted(cum, s, side="right")) - 1, pts.shape[0] - 2)
    i = max(i, 0)
    length = cum[i + 1] - cum[i]
    t = 0.0 if length <= 0.0 or not math.isfinite(length) else (s - cum[i]) / length
    return pts[i] + min(max(t, 0.0), 1.0) * (pts[i + 1] - pts[i])
