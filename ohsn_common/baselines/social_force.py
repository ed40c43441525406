"""The `sf` baseline: Helbing–Molnár social force, mapped to unicycle commands."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ohsn_common.interfaces.policy import RobotPolicy, velocity_to_unicycle
from ohsn_common.sim.config import Scenario
from ohsn_common.state import Command, Observation, RobotState


@dataclass(frozen=True)
class SocialForceConfig:
    relaxation_s: float = 0.5  # tau: how fast the robot returns to its desired velocity
    strength: float = 2.1  # A, m/s²
    range_m: float = 0.3  # B, m
    anisotropy: float = 0.35  # lambda: weight of people behind the robot


class SocialForceRobot(RobotPolicy):
    name = "sf"

    def __init__(self, scenario: Scenario, config: SocialForceConfig | None = None) -> None:
        self.sc = scenario
        self.cfg = config or SocialForceConfig()

    def act(self, robot: RobotState, goal: np.ndarray, obs: Observation) -> Command:
        sc, cfg = self.sc, self.cfg
        p = robot.position
        v = robot.velocity
        to_goal = goal - p
        dist = float(np.hypot(*to_goal))
        e = to_goal / dist if dist > 1e-9 else np.zeros(2)
        force = (min(sc.robot.v_max, dist / cfg.relaxation_s) * e - v) / cfg.relaxation_s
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
