"""The `sf` baseline: Helbing–Molnár social force, mapped to unicycle commands."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ohsn_common.baselines.routing import KnownMap
from ohsn_common.interfaces.policy import RobotPolicy, Truth, velocity_to_unicycle
from ohsn_common.sim.config import Scenario
from ohsn_common.state import Command, Observation, RobotState


@dataclass(frozen=True)
class SocialForceConfig:
    relaxation_s: float = 0.5  # tau: how fast the robot returns to its desired velocity
    strength: float = 2.1  # A, m/s²
    range_m: float = 0.3  # B, m
    anisotropy: float = 0.35  # lambda: weight of people behind the robot
    wall_strength: float = 5.0  # A_w, m/s²: repulsion of the nearest point of each wall
    wall_range_m: float = 0.2  # B_w, m


class SocialForceRobot(RobotPolicy):
    name = "sf"

    def __init__(self, scenario: Scenario, config: SocialForceConfig | None = None) -> None:
        self.sc = scenario
        self.cfg = config or SocialForceConfig()
        self.map = KnownMap(scenario.robot.radius)

    def reset(self, truth: Truth | None = None) -> None:
        self.map.reset()

    def act(self, robot: RobotState, goal: np.ndarray, obs: Observation) -> Command:
        sc, cfg = self.sc, self.cfg
        p = robot.position
        v = robot.velocity
        dist = float(np.hypot(*(goal - p)))
        walls = obs.walls.shape[0] > 0
        if walls:  # among walls the desired direction is the route's next waypoint
            self.map.update(obs.walls)
            to_goal = self.map.aim(p, goal) - p
        else:
            to_goal = goal - p
        d_aim = float(np.hypot(*to_goal))
        e = to_goal / d_aim if d_aim > 1e-9 else np.zeros(2)
        force = (min(sc.robot.v_max, dist / cfg.relaxation_s) * e - v) / cfg.relaxation_s
        if walls:
            force = force + wall_force(p, obs.walls, sc.robot.radius, cfg)
        if len(obs):
            diff = p - obs.pos
            d = np.hypot(diff[:, 0], diff[:, 1])
            n = diff / np.maximum(d, 1e-9)[:, None]
            r = sc.robot.radius + sc.humans.radius
            mag = cfg.strength * np.exp((r - d) / cfg.range_m)
            heading = v / max(float(np.hypot(*v)), 1e-9) if np.hypot(*v) > 1e-6 else e
            cos_phi = -(n @ heading)  # 1 when the person is straight ahead
            w = cfg.anisotropy + (1 - cfg.anisotropy) * (1 + cos_phi) / 2
            force = force + ((mag * w)[:, None] * n).sum(axis=0)
        desired = v + force * sc.dt
        speed = float(np.hypot(*desired))
        if speed > sc.robot.v_max:
            desired *= sc.robot.v_max / speed
        if not math.isfinite(speed):
            return Command(0.0, 0.0)
        return velocity_to_unicycle(robot, desired, sc.robot, sc.dt)


def wall_force(p: np.ndarray, segs: np.ndarray, r: float, cfg: SocialForceConfig) -> np.ndarray:
    """Helbing–Molnár's wall term: A_w exp((r - d) / B_w) away from each wall's nearest point."""
    a, b = segs[:, :2], segs[:, 2:]
    ab = b - a
    t = np.clip(
        np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0, 1
    )
    diff = p - (a + t[:, None] * ab)
    d = np.hypot(diff[:, 0], diff[:, 1])
    n = diff / np.maximum(d, 1e-9)[:, None]
    mag = cfg.wall_strength * np.exp((r - d) / cfg.wall_range_m)
    return (mag[:, None] * n).sum(axis=0)
