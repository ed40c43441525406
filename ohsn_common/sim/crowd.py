"""Simulated humans: ORCA agents with goals, goal changes, speed and curvature limits.

A cooperative human has the robot among its ORCA neighbours (it yields); a
non-cooperative one does not know the robot exists. Static obstacles (RVO2
polygons, pre-processed once by `orca_obstacles.obstacle_vertices`) are
optional: without them the step is exactly the open-plane one; with them a
velocity the heading limit bent into a wall is given back to ORCA's.
"""

from __future__ import annotations

import copy
import math

import numpy as np
from numba import njit

from ohsn_common.sim.config import Scenario
from ohsn_common.sim.orca import orca_velocities, preferred_velocities
from ohsn_common.sim.orca_obstacles import (
    ObstacleVertices,
    keep_obstacle_lines,
    obstacle_args,
    orca_velocities_obst,
)


@njit(cache=True)
def limit_velocities(new: np.ndarray, old: np.ndarray, v_max: np.ndarray, max_turn: float) -> None:
    """The paper's limits on ORCA output: speed <= v_pref and heading change <= max_turn."""
    c = math.cos(max_turn)
    s = math.sin(max_turn)
    for i in range(new.shape[0]):
        nx, ny = new[i, 0], new[i, 1]
        sp = math.sqrt(nx * nx + ny * ny)
        if sp > v_max[i]:
            nx *= v_max[i] / sp
            ny *= v_max[i] / sp
            sp = v_max[i]
        ox, oy = old[i, 0], old[i, 1]
        so = math.sqrt(ox * ox + oy * oy)
        if sp > 1e-6 and so > 1e-6:
            cos_a = (nx * ox + ny * oy) / (sp * so)
            if cos_a < c:
                # Rotate the old direction by max_turn towards the new one, keep the new speed.
                cross = ox * ny - oy * nx
                sg = 1.0 if cross >= 0.0 else -1.0
                ux, uy = ox / so, oy / so
                nx = sp * (ux * c - uy * sg * s)
                ny = sp * (uy * c + ux * sg * s)
        new[i, 0] = nx
        new[i, 1] = ny


class OrcaCrowd:
    """ORCA humans; the robot is agent index n in the ORCA arrays."""

    def __init__(
        self,
        scenario: Scenario,
        pos: np.ndarray,
        goals: np.ndarray,
        v_pref: np.ndarray,
        cooperative: np.ndarray,
        goal_rngs: list[np.random.Generator],
        obstacles: ObstacleVertices | None = None,
    ) -> None:
        self.scenario = scenario
        # None or empty: the open plane, through the unchanged open-plane kernel.
        self.obstacles = None if obstacles is None or obstacles.empty else obstacles
        n = pos.shape[0]
        self.n = n
        self.ids = np.arange(n, dtype=np.int64)
        self.pos = pos.astype(float).copy()
        self.vel = np.zeros((n, 2))
        self.goals = goals.astype(float).copy()
        self.v_pref = v_pref.astype(float).copy()
        self.cooperative = cooperative.astype(bool).copy()
        self.radius = np.full(n, scenario.humans.radius)
        self.present = np.ones(n, dtype=bool)
        self._goal_rngs = goal_rngs
        orca = scenario.orca
        self._orca_radius = np.append(self.radius, scenario.robot.radius) + orca.safety_space
        self._max_speed = np.append(self.v_pref, scenario.robot.v_max)
        # sees[i, j]: human i treats agent j as an ORCA neighbour.
        self._sees = np.ones((n + 1, n + 1), dtype=np.bool_)
        self._sees[:n, n] = self.cooperative
        self._agents = np.arange(n, dtype=np.int64)
        self._all_pos = np.zeros((n + 1, 2))
        self._all_vel = np.zeros((n + 1, 2))
        self._pref = np.zeros((n + 1, 2))
        self._steps_per_goal_draw = max(
            1, round(scenario.humans.goal_change_interval / scenario.dt)
        )
        self._step_count = 0

    def step(self, robot_pos: np.ndarray, robot_vel: np.ndarray) -> None:
        sc = self.scenario
        n = self.n
        self._all_pos[:n] = self.pos
        self._all_pos[n] = robot_pos
        self._all_vel[:n] = self.vel
        self._all_vel[n] = robot_vel
        preferred_velocities(self.pos, self._aim_points(), self.v_pref, sc.dt, self._pref[:n])
        new_vel = self._orca()
        orca_vel = None if self.obstacles is None else new_vel.copy()
        limit_velocities(
            new_vel, self.vel, self.v_pref, math.radians(sc.humans.max_heading_change_deg)
        )
        if orca_vel is not None and self.obstacles is not None:
            # The heading limit may turn a person into a wall ORCA steered them off.
            keep_obstacle_lines(
                new_vel, orca_vel, self._all_pos, self._all_vel, self._orca_radius,
                self._max_speed, self._agents, sc.orca.time_horizon_obst,
                *obstacle_args(self.obstacles),
            )  # fmt: skip
        self.vel = new_vel
        self.pos = self.pos + new_vel * sc.dt
        self._step_count += 1
        self._update_goals()

    def _aim_points(self) -> np.ndarray:
        """Where each human heads now: its goal in the open plane (a waypoint among walls)."""
        return self.goals

    def _new_goal(self, i: int) -> np.ndarray:
        return circle_point(self._goal_rngs[i], self.scenario)

    def _orca(self) -> np.ndarray:
        sc = self.scenario
        o = sc.orca
        args = (self._all_pos, self._all_vel, self._orca_radius, self._pref, self._max_speed)
        if self.obstacles is None:
            return orca_velocities(
                *args, self._sees, self._agents, o.neighbor_dist, o.max_neighbors,
                o.time_horizon, sc.dt,
            )  # fmt: skip
        return orca_velocities_obst(
            *args, self._sees, self._agents, o.neighbor_dist, o.max_neighbors, o.time_horizon,
            o.time_horizon_obst, sc.dt, *obstacle_args(self.obstacles),
        )  # fmt: skip

    def clone(self) -> OrcaCrowd:
        """An independent copy (random streams included) to roll forward without side effects."""
        return copy.deepcopy(self)

    def _update_goals(self) -> None:
        hc = self.scenario.humans
        draw = self._step_count % self._steps_per_goal_draw == 0
        for i in range(self.n):
            # The draw happens for every human at every tick, whatever the state, so
            # that each human's random stream does not depend on the robot's method
            # more than through arrivals.
            change = draw and self._goal_rngs[i].random() < hc.goal_change_prob
            arrived = np.hypot(*(self.goals[i] - self.pos[i])) < hc.goal_tolerance
            if change or arrived:
                self.goals[i] = self._new_goal(i)


def circle_point(rng: np.random.Generator, scenario: Scenario) -> np.ndarray:
    """A point on the circle-crossing circle, jittered."""
    sp = scenario.spawn
    a = rng.uniform(0.0, 2.0 * math.pi)
    return np.array([sp.circle_radius * math.cos(a), sp.circle_radius * math.sin(a)]) + rng.uniform(
        -sp.noise, sp.noise, 2
    )
