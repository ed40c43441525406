"""The route the ORCA and social-force robots follow among walls (docs/buildings.md).

A robot with a localised map knows the walls near it (`Observation.walls`); this keeps
every wall it has seen in the episode and plans a shortest route on them for its disc
(maps/route.py), so a baseline heads for the route's next waypoint instead of straight
at a goal behind a wall. In the open plane nothing is ever seen and the aim is the goal
itself, so the open-plane baselines are exactly what they were.
"""

from __future__ import annotations

import numpy as np

from ohsn_common.maps.geometry import Walls
from ohsn_common.maps.route import RouteGraph, route_graph

MARGIN = 0.1  # m the route keeps from walls beyond the robot's radius


class KnownMap:
    def __init__(self, radius: float) -> None:
        self.radius = radius
        self._seen: set[tuple[float, ...]] = set()
        self._graph: RouteGraph | None = None
        self.segments = np.empty((0, 4))

    def reset(self) -> None:
        self.__init__(self.radius)  # type: ignore[misc]

    def update(self, walls: np.ndarray) -> None:
        new = {tuple(map(float, s)) for s in walls} - self._seen
        if not new:
            return
        self._seen |= new
        self.segments = np.array(sorted(self._seen), dtype=float).reshape(-1, 4)
        self._graph = route_graph(Walls(self.segments), self.radius + MARGIN)

    def aim(self, p: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The next waypoint towards the goal (the goal itself when nothing is in the way)."""
        if self._graph is None:
            return goal
        wps = self._graph.route(p, goal, start_radius=0.5 * self.radius)
        return goal if wps is None else wps[0]
