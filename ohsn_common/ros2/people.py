"""A tracker's message -> an Observation in the odometry frame: the frame is checked (the
odometry frame, or a configured fixed transform; anything else is rejected, never used as
if it were odom), ids made stable ints, velocities estimated where the tracker gives none,
ids made up where it has none, and only people the protocol can carry kept."""

from __future__ import annotations

import math

import numpy as np

from ohsn_common import messages as m
from ohsn_common.association import IdMap, NearestNeighbourTracker, VelocityEstimator
from ohsn_common.ros2.config import FixedFrame, Ros2Config
from ohsn_common.ros2.trackers import Detections
from ohsn_common.state import Observation, RobotState

POS_MAX = next(f for f in m.TRACKS.fields if f.name == "pos").hi


class FrameRejected(ValueError):
    """People in a frame we cannot put into the odometry frame."""


def rot(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


def to_odom(
    det: Detections, cfg: Ros2Config, robot: RobotState | None
) -> tuple[np.ndarray, np.ndarray | None]:
    """(pos, vel) of `det` in the odometry frame; FrameRejected if its frame is unknown (or
    mounted on the robot while no odometry came yet)."""
    frame = det.frame.lstrip("/")  # tf2 names have no leading slash; ROS 1 habits add one
    if frame == cfg.odom_frame:
        return det.pos, det.vel
    ff = next((f for f in cfg.fixed_frames if f.frame == frame), None)
    if ff is None:
        raise FrameRejected(f"people in frame {det.frame!r}: neither {cfg.odom_frame!r} nor "
                            "a [ros2] fixed_frames entry")  # fmt: skip
    pos, vel = apply(ff, det.pos, det.vel)
    if ff.parent == "odom":
        return pos, vel
    if robot is None:
        raise FrameRejected(f"people in robot frame {frame!r} before any odometry")
    r = rot(robot.theta)
    rel = pos @ r.T  # the person relative to the robot, in odom axes
    world = rel + np.array([robot.x, robot.y])
    if vel is None:
        return world, None
    # a moving frame: the robot's own motion is added (v along its heading, omega x r)
    v_robot = robot.v * np.array([math.cos(robot.theta), math.sin(robot.theta)])
    spin = robot.omega * np.stack([-rel[:, 1], rel[:, 0]], axis=1)
    return world, vel @ r.T + v_robot + spin


def apply(ff: FixedFrame, pos: np.ndarray, vel: np.ndarray | None):
    r = rot(ff.yaw)
    return pos @ r.T + np.array([ff.x, ff.y]), None if vel is None else vel @ r.T


class PeopleIn:
    """Per people topic: the id map, the velocity estimator, the id-less tracker."""

    def __init__(self, cfg: Ros2Config) -> None:
        self.cfg = cfg
        self.ids = IdMap()
        self.est = VelocityEstimator()
        self.nn = NearestNeighbourTracker()

    def observe(self, det: Detections, robot: RobotState | None) -> Observation:
        pos, vel = to_odom(det, self.cfg, robot)
        # a NaN or absurd pose would poison the estimators: only what Tracks can carry goes in
        finite = np.all(np.isfinite(pos) & (np.abs(pos) <= POS_MAX), axis=1)
        pos = pos[finite]
        if det.keys is None:
            ids, vel = self.nn.step(det.t, pos)
        else:
            keys = [k for k, ok in zip(det.keys, finite, strict=True) if ok]
            ids = np.array([self.ids.of(k) for k in keys], dtype=np.int64)
            vel = self.est.update(det.t, ids, pos) if vel is None else vel[finite]
        return plausible(Observation(det.t, ids, pos, vel))


def plausible(obs: Observation) -> Observation:
    """Only people the protocol can carry: finite, in range, at most MAX_PEOPLE (a tracker's
    glitch drops a row, not the whole frame). A bad stamp drops the frame (ValueError)."""
    if not (math.isfinite(obs.t) and 0.0 <= obs.t <= m.T_MAX_S):
        raise ValueError("stamp outside the protocol's time range")
    pos_f, vel_f = (next(f for f in m.TRACKS.fields if f.name == n) for n in ("pos", "vel"))
    ok = np.all(np.isfinite(obs.pos) & (np.abs(obs.pos) <= pos_f.hi), axis=1) & np.all(
        np.isfinite(obs.vel) & (np.abs(obs.vel) <= vel_f.hi), axis=1
    )
    keep = np.flatnonzero(ok)[: m.MAX_PEOPLE]
    return Observation(obs.t, obs.ids[keep], obs.pos[keep], obs.vel[keep])
