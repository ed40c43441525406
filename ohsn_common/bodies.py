"""Conversions between the plain state values and message bodies (one place for each)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from ohsn_common.messages import GOAL_MAX_SKEW_S, Message
from ohsn_common.state import Command, Observation, RobotState


def tracks_body(obs: Observation) -> dict:
    return {"t": obs.t, "ids": obs.ids.astype(np.int64), "pos": obs.pos, "vel": obs.vel}


def observation_of(msg: Message) -> Observation:
    return Observation(msg["t"], msg["ids"], msg["pos"], msg["vel"])


def odom_body(robot: RobotState, t: float) -> dict:
    return {
        "t": t,
        "x": robot.x,
        "y": robot.y,
        "theta": robot.theta,
        "v": robot.v,
        "omega": robot.omega,
    }


def robot_of(msg: Message) -> RobotState:
    return RobotState(msg["x"], msg["y"], msg["theta"], msg["v"], msg["omega"])


def goal_body(goal: np.ndarray, ttl_s: float) -> dict:
    return {"x": float(goal[0]), "y": float(goal[1]), "ttl_s": float(ttl_s)}


def goal_deadline(msg: Message, t_recv: float, wall_ns: int) -> float:
    """When a goal that arrived at monotonic `t_recv` (wall clock `wall_ns`) expires, in the
    receiver's monotonic clock: ttl_s after its header stamp. A goal stamped more than
    GOAL_MAX_SKEW_S in the future is refused (-inf): clocks must agree that well."""
    age_s = (wall_ns - msg.header.stamp_ns) / 1e9
    if age_s < -GOAL_MAX_SKEW_S:
        return -math.inf
    return t_recv + msg["ttl_s"] - max(age_s, 0.0)


def goal_of(msg: Message) -> np.ndarray:
    return np.array([msg["x"], msg["y"]])


def coop_for(obs: Observation, coop: Message | None) -> np.ndarray:
    """P(cooperative) per track of `obs` from a CoopProbs message; unknown ids get 0 (conservative)."""
    if coop is None or len(obs) == 0:
        return np.zeros(len(obs))
    table = dict(zip(coop["ids"].tolist(), coop["p"].tolist()))
    return np.array([table.get(int(i), 0.0) for i in obs.ids], dtype=float)


def cmd_of(msg: Message | Mapping[str, Any]) -> Command:
    return Command(msg["v"], msg["omega"])
