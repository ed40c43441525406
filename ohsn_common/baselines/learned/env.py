"""The navigation environment of the learned baselines: the policy drives (v, omega) itself.

Observation: the same spatio-temporal graph as Stage II (robot node, nearest
N visible people with their previous frame), with no cooperation attribute
(c = 0 everywhere: these methods treat people alike) and, for GST-RL,
constant-velocity predictions of each person over the next 5 steps.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ohsn_common.baselines.learned.config import NavEnvConfig, NavRewardConfig
from ohsn_common.interfaces.graph import ROBOT_FEATURES, GraphObservation, ped_features
from ohsn_common.sim.config import RobotConfig
from ohsn_common.sim.scenarios import BUILTIN, make_episode
from ohsn_common.sim.world import StepInfo, World
from ohsn_common.state import Command, Observation, RobotState


def action_to_command(a: np.ndarray, rc: RobotConfig) -> Command:
    """[-1, 1]^2 -> (v, omega) within the robot's limits (the world still applies accel limits)."""
    a = np.clip(np.asarray(a, dtype=float), -1.0, 1.0)
    v = rc.v_min + (a[0] + 1.0) / 2.0 * (rc.v_max - rc.v_min)
    return Command(float(v), float(a[1] * rc.omega_max))


class NavObservation:
    """Graph observation without cooperation, plus constant-velocity predictions (GST-RL)."""

    def __init__(self, cfg: NavEnvConfig, rc: RobotConfig, dt: float) -> None:
        self.graph = GraphObservation(cfg.graph, rc, 10)
        self.k = cfg.prediction_steps
        self.dt = dt

    def reset(self) -> None:
        self.graph.reset()

    def build(self, robot: RobotState, goal: np.ndarray, obs: Observation) -> dict[str, np.ndarray]:
        o = self.graph.build(robot, goal, obs, np.zeros(len(obs)))
        if self.k:
            scale = self.graph.cfg.pos_scale
            rel = o["peds"][:, 0:2] * scale  # robot frame, m
            vel = o["peds"][:, 2:4] + np.array([robot.v, 0.0], np.float32)  # absolute, robot frame
            steps = np.arange(1, self.k + 1, dtype=np.float32)[None, :, None] * self.dt
            pred = (rel[:, None, :] + steps * vel[:, None, :]) / scale
            o["pred"] = (pred * o["mask"][:, None, None]).reshape(len(rel), -1).astype(np.float32)
        return o


def nav_reward(
    cfg: NavRewardConfig, info: StepInfo, d_goal_before: float, d_goal_after: float, cmd: Command,
    surface_dist: float, dt: float, pred_intrusion_step: int | None,
) -> float:  # fmt: skip
    """Terminal, discomfort, potential, spin, backward, and (GST-RL) predicted intrusion."""
    if info.collision or info.wall_collision:  # a wall hit ends the episode as badly
        return cfg.collision
    if info.success:
        return cfg.success
    r = cfg.timeout if info.timeout else 0.0
    if surface_dist < cfg.discomfort_dist:
        r += (surface_dist - cfg.discomfort_dist) * cfg.discomfort_factor * dt
    r += cfg.potential * (d_goal_before - d_goal_after)
    r -= cfg.spin * cmd.omega**2
    r -= cfg.backward * max(0.0, -cmd.v)
    if pred_intrusion_step is not None:
        r += cfg.collision / 2.0**pred_intrusion_step  # sooner predicted contact costs more
    return float(r)


def predicted_intrusion(
    o: dict[str, np.ndarray], k: int, scale: float, radius: float
) -> int | None:
    """First prediction step (1..k) at which some person's predicted disc covers the robot now."""
    if "pred" not in o or not o["mask"].any():
        return None
    pred = o["pred"].reshape(len(o["mask"]), k, 2) * scale
    d = np.hypot(pred[..., 0], pred[..., 1])
    hit = (d < radius) & (o["mask"][:, None] > 0)
    steps = np.flatnonzero(hit.any(axis=0))
    return int(steps[0]) + 1 if steps.size else None


class NavEnv(gym.Env):
    # gymnasium.Env declares metadata an instance attribute (no ClassVar); override it alike.
    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012

    def __init__(self, cfg: NavEnvConfig, episode_seed: int = 7000) -> None:
        super().__init__()
        self.cfg = cfg
        self.scenarios = [BUILTIN[s] for s in cfg.scenarios]
        sc0 = self.scenarios[0]
        self.rc = sc0.robot
        self.dt = sc0.dt
        self.human_radius = sc0.humans.radius
        self.builder = NavObservation(cfg, self.rc, self.dt)
        self.episode_seed = episode_seed
        n, f = cfg.graph.max_peds, ped_features(cfg.graph)
        space: dict[str, spaces.Space[Any]] = {
            "robot": spaces.Box(-np.inf, np.inf, (ROBOT_FEATURES,), np.float32),
            "peds": spaces.Box(-np.inf, np.inf, (n, f), np.float32),
            "mask": spaces.Box(0.0, 1.0, (n,), np.float32),
        }
        if cfg.prediction_steps:
            space["pred"] = spaces.Box(-np.inf, np.inf, (n, 2 * cfg.prediction_steps), np.float32)
        self.observation_space = spaces.Dict(space)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._counter = 0
        self.world: World | None = None

    def _observe(self) -> dict[str, np.ndarray]:
        w = self.world
        assert w is not None
        self._o = self.builder.build(w.robot, w.goal, w.observe())
        return self._o

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._counter = int(self.np_random.integers(0, 2**31 - 1))
        opts = options or {}
        sc = self.scenarios[int(opts.get("scenario", self._counter % len(self.scenarios)))]
        index = int(opts.get("episode", self._counter))
        self._counter += 1
        self.world = World(make_episode(sc, self.episode_seed, index))
        self.builder.reset()
        return self._observe(), {"scenario": sc.name, "episode": index}

    def step(self, action):
        w = self.world
        assert w is not None, "call reset() first"
        cfg = self.cfg.reward
        cmd = action_to_command(action, self.rc)
        intr = None
        if cfg.predicted_intrusion:
            intr = predicted_intrusion(self._o, self.cfg.prediction_steps, self.cfg.graph.pos_scale,
                                       self.rc.radius + self.human_radius)  # fmt: skip
        d0 = float(np.hypot(*(w.robot.position - w.goal)))
        info = w.step(cmd)
        d1 = float(np.hypot(*(w.robot.position - w.goal)))
        surf = w.surface_distances()
        r = nav_reward(
            cfg, info, d0, d1, cmd, float(surf.min()) if surf.size else np.inf, self.dt, intr
        )
        return self._observe(), r, info.done, False, {"outcome": info.outcome}
