"""The spatio-temporal graph observation of eqs 5–6, as fixed-size arrays.

Robot node (eq 5) in its own frame: speed, turn rate, goal offset and
distance, goal bearing, v_ref, radius, and the horizon chosen last step.
Pedestrian nodes (eq 6): Δp, Δv, c for the nearest N visible people (spatial
edges: visibility), each carrying the same person's previous frame (temporal
edges), all in the robot's current frame. Pure: the env and the horizon
inference core build observations with this one class.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ohsn_common.sim.config import RobotConfig
from ohsn_common.state import Observation, RobotState


@dataclass(frozen=True)
class GraphConfig:
    max_peds: int = 20  # N: nearest visible people kept as nodes
    frames: int = 2  # temporal edges: each node carries this many frames (now, previous, ...)
    pos_scale: float = 5.0  # m
    goal_scale: float = 10.0  # m
    # Context next to the paper's graph (Stage II only; the learned baselines keep the paper's
    # node): how many people are in view, crowding within 2 m, density ahead towards the goal,
    # the soonest predicted conflict at constant velocity, the share of people Stage I does not
    # trust to be cooperative, and how fast the crowd moves (observation.py).
    context: bool = False


ROBOT_FEATURES = 10  # the paper's robot node (eq 5) as we encode it
CONTEXT_FEATURES = 6
PED_FRAME_FEATURES = 5  # dx, dy, dvx, dvy, c


def robot_features(cfg: GraphConfig) -> int:
    return ROBOT_FEATURES + (CONTEXT_FEATURES if cfg.context else 0)


def context_features(
    robot: RobotState, goal: np.ndarray, obs: Observation, p_coop: np.ndarray, n_max: int
) -> np.ndarray:
    """What tells situations apart for the horizon choice (all from observations)."""
    n = len(obs)
    if n == 0:
        return np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0], dtype=np.float32)
    rel = obs.pos - robot.position
    dist = np.hypot(*rel.T)
    to_goal = goal - robot.position
    heading = to_goal / max(float(np.hypot(*to_goal)), 1e-6)
    ahead = (dist < 4.0) & ((rel @ heading) > np.cos(np.pi / 4) * dist)
    rv = obs.vel - robot.velocity
    vv = np.maximum((rv**2).sum(1), 1e-9)
    t_ca = np.clip(-(rel * rv).sum(1) / vv, 0.0, 5.0)
    d_ca = np.hypot(*(rel + rv * t_ca[:, None]).T)
    conflict = np.where(d_ca < 1.0, t_ca, 5.0).min()
    return np.array(
        [
            n / n_max,
            float((dist < 2.0).sum()) / 5.0,
            float(ahead.sum()) / 5.0,
            conflict / 5.0,
            float(np.mean(1.0 - p_coop)),
            float(np.mean(np.hypot(*obs.vel.T))),
        ],
        dtype=np.float32,
    )


def ped_features(cfg: GraphConfig) -> int:
    return PED_FRAME_FEATURES * cfg.frames + (cfg.frames - 1)  # + "seen in that frame" flags


class GraphObservation:
    def __init__(self, cfg: GraphConfig, robot_cfg: RobotConfig, h_max: int) -> None:
        self.cfg = cfg
        self.rc = robot_cfg
        self.h_max = h_max
        self.reset()

    def reset(self) -> None:
        self._past: list[dict[int, tuple[np.ndarray, np.ndarray, float]]] = []
        self.prev_h = 0

    def build(
        self, robot: RobotState, goal: np.ndarray, obs: Observation, p_coop: np.ndarray
    ) -> dict[str, np.ndarray]:
        cfg = self.cfg
        c, s = math.cos(-robot.theta), math.sin(-robot.theta)
        rot = np.array([[c, -s], [s, c]])
        g = (goal - robot.position) @ rot.T
        dist = float(np.hypot(*g))
        robot_node = np.array(
            [
                robot.v / self.rc.v_max,
                robot.omega / self.rc.omega_max,
                g[0] / cfg.goal_scale,
                g[1] / cfg.goal_scale,
                min(dist / cfg.goal_scale, 2.0),
                g[0] / max(dist, 1e-6),
                g[1] / max(dist, 1e-6),
                self.rc.v_max,
                self.rc.radius,
                self.prev_h / self.h_max,
            ],
            dtype=np.float32,
        )
        if cfg.context:
            ctx = context_features(robot, goal, obs, np.asarray(p_coop, float), cfg.max_peds)
            robot_node = np.concatenate([robot_node, ctx])
        n_max = cfg.max_peds
        peds = np.zeros((n_max, ped_features(cfg)), np.float32)
        mask = np.zeros(n_max, np.float32)
        now = {int(i): (p, v, float(pc)) for i, p, v, pc in zip(obs.ids, obs.pos, obs.vel, p_coop)}
        if len(obs):
            order = np.argsort(np.hypot(*(obs.pos - robot.position).T), kind="stable")[:n_max]
            rv = robot.velocity
            for slot, j in enumerate(order):
                pid = int(obs.ids[j])
                frames = [now, *self._past[::-1]]
                for f in range(cfg.frames):
                    rec = frames[f].get(pid) if f < len(frames) else None
                    if rec is None:
                        continue
                    p, v, pc = rec
                    base = PED_FRAME_FEATURES * f
                    peds[slot, base : base + 2] = ((p - robot.position) @ rot.T) / cfg.pos_scale
                    peds[slot, base + 2 : base + 4] = (v - rv) @ rot.T
                    peds[slot, base + 4] = pc
                    if f > 0:
                        peds[slot, PED_FRAME_FEATURES * cfg.frames + f - 1] = 1.0
                mask[slot] = 1.0
        self._past.append(now)
        if len(self._past) > cfg.frames - 1:
            self._past.pop(0)
        return {"robot": robot_node, "peds": peds, "mask": mask}

    def record_horizon(self, h: int) -> None:
        self.prev_h = int(h)
