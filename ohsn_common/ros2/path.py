"""A ROS route (nav_msgs/msg/Path, e.g. Nav2's planner_server on /plan) -> our Route points in
the odometry frame, pure.

Nav2 publishes a path point every map cell (5 cm): points closer than SPACING_M to the last
kept are dropped (the route's corners stay, the look-ahead walks the polyline anyway), and a
route still longer than the protocol's MAX_ROUTE points keeps every n-th. The frame rule is the
map's (occupancy.map_to_odom): the odometry frame, or a fixed frame of the world.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ohsn_common import messages as m
from ohsn_common.ros2.config import Ros2Config
from ohsn_common.ros2.occupancy import map_to_odom
from ohsn_common.ros2.people import apply

SPACING_M = 0.1
MAX_POSES = 100_000  # decoded at most (a 5 km path at Nav2's 5 cm): the rest is refused


def decode_path(msg: Any, cfg: Ros2Config) -> np.ndarray:
    """A Path message (rosbags' object) -> (k, 2) route points, 2 <= k <= MAX_ROUTE (ValueError
    for an empty, non-finite or out-of-range path; FrameRejected for a frame we cannot place)."""
    ff = map_to_odom(str(msg.header.frame_id), cfg)
    poses = msg.poses
    if not 2 <= len(poses) <= MAX_POSES:
        raise ValueError(f"path of {len(poses)} poses: need 2..{MAX_POSES}")
    pts = np.array([[float(p.pose.position.x), float(p.pose.position.y)] for p in poses])
    if ff is not None:
        pts = apply(ff, pts, None)[0]
    if not (np.all(np.isfinite(pts)) and np.all(np.abs(pts) <= m.POS_MAX_M)):
        raise ValueError("path points are not finite or outside the protocol's range")
    pts = thinned(pts)
    if pts.shape[0] < 2:
        raise ValueError("path shorter than its spacing: nothing to follow")
    return pts


def thinned(pts: np.ndarray) -> np.ndarray:
    """Points at least SPACING_M apart (the last point always kept), at most MAX_ROUTE."""
    keep = [0]
    for i in range(1, len(pts) - 1):
        if math.dist(pts[i], pts[keep[-1]]) >= SPACING_M - 1e-9:  # (a grid path: round-off)
            keep.append(i)
    if len(pts) > 1 and math.dist(pts[-1], pts[keep[-1]]) > 0.0:
        keep.append(len(pts) - 1)
    out = pts[keep]
    if out.shape[0] > m.MAX_ROUTE:
        step = math.ceil((out.shape[0] - 1) / (m.MAX_ROUTE - 1))
        out = np.vstack([out[:-1:step], out[-1:]])
    return out
