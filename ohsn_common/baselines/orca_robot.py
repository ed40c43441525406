"""The `orca` baseline: the robot runs ORCA towards its goal among the people it sees.

It assumes every person reciprocates (ORCA's premise), which non-cooperative
people violate; that is the failure mode the paper attributes to it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ohsn_common.baselines.routing import KnownMap
from ohsn_common.interfaces.policy import RobotPolicy, Truth, velocity_to_unicycle
from ohsn_common.maps.geometry import Walls
from ohsn_common.sim.config import Scenario
from ohsn_common.sim.orca import agent_velocity
from ohsn_common.sim.orca_obstacles import agent_velocity_obst, obstacle_args, obstacle_vertices
from ohsn_common.state import Command, Observation, RobotState


@dataclass(frozen=True)
class OrcaRobotConfig:
    neighbor_dist: float = 10.0
    max_neighbors: int = 10
    time_horizon: float = 5.0
    safety_space: float = 0.1  # m added to the robot's radius inside ORCA
    time_horizon_obst: float = 2.0  # s, RVO2's horizon for walls (worlds with walls only)


class OrcaRobot(RobotPolicy):
    name = "orca"

    def __init__(self, scenario: Scenario, config: OrcaRobotConfig | None = None) -> None:
        self.sc = scenario
        self.cfg = config or OrcaRobotConfig()
        self._out = np.zeros(2)
        self.map = KnownMap(scenario.robot.radius)

    def reset(self, truth: Truth | None = None) -> None:
        self.map.reset()

    def act(self, robot: RobotState, goal: np.ndarray, obs: Observation) -> Command:
        sc, cfg = self.sc, self.cfg
        n = len(obs)
        pos = np.vstack([robot.position[None, :], obs.pos])
        vel = np.vstack([robot.velocity[None, :], obs.vel])
        radius = np.concatenate(
            [[sc.robot.radius + cfg.safety_space], np.full(n, sc.humans.radius)]
        )
        if obs.walls.shape[0]:
            return self._act_walls(robot, goal, obs, pos, vel, radius)
        to_goal = goal - robot.position
        dist = float(np.hypot(*to_goal))
        pref = to_goal / dist * min(sc.robot.v_max, dist / sc.dt) if dist > 1e-9 else np.zeros(2)
        agent_velocity(
            0,
            pos,
            vel,
            radius,
            float(pref[0]),
            float(pref[1]),
            sc.robot.v_max,
            np.ones(n + 1, dtype=np.bool_),
            cfg.neighbor_dist,
            cfg.max_neighbors,
            cfg.time_horizon,
            sc.dt,
            self._out,
        )
        return velocity_to_unicycle(robot, self._out, sc.robot, sc.dt)

    def _act_walls(
        self,
        robot: RobotState,
        goal: np.ndarray,
        obs: Observation,
        pos: np.ndarray,
        vel: np.ndarray,
        radius: np.ndarray,
    ) -> Command:
        """Among walls: aim at the route's next waypoint, with the walls it sees as RVO2
        obstacles (each segment a two-vertex obstacle)."""
        sc, cfg = self.sc, self.cfg
        self.map.update(obs.walls)
        aim = self.map.aim(robot.position, goal)
        to_aim = aim - robot.position
        d_aim = float(np.hypot(*to_aim))
        dist = float(np.hypot(*(goal - robot.position)))
        speed = min(sc.robot.v_max, dist / sc.dt)
        pref = to_aim / d_aim * speed if d_aim > 1e-9 else np.zeros(2)
        walls = Walls(obs.walls, tuple(s.reshape(2, 2) for s in obs.walls))
        obst = obstacle_vertices(walls.polygons)
        o = obstacle_args(obst)
        agent_velocity_obst(
            0, pos, vel, radius, float(pref[0]), float(pref[1]), sc.robot.v_max,
            np.ones(len(obs) + 1, dtype=np.bool_), cfg.neighbor_dist, cfg.max_neighbors,
            cfg.time_horizon, cfg.time_horizon_obst, sc.dt,
            o[0], o[1], o[2], o[3], o[4], o[5], o[6], o[7], self._out,
        )  # fmt: skip
        return velocity_to_unicycle(robot, self._out, sc.robot, sc.dt)
