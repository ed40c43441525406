"""A ROS map (nav_msgs/msg/OccupancyGrid, e.g. map_server's or slam_toolbox's /map) -> our
walls in the odometry frame, pure.

The grid is read with the map files' own code (ohsn_common/maps/: `grid_free` decides free
cells as map_server's thresholds do, `grid_polygons` traces the solid cells' boundaries,
`to_world` places them by the grid's origin), so a map means the same as files or from /map.
Every peer is untrusted: a grid whose metadata do not add up, that is too large, not finite,
out of the protocol's range or without a free cell is refused (ValueError), and one in a frame
that is neither the odometry frame nor a fixed frame of the world is refused (FrameRejected),
never used as if it were odom.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ohsn_common import messages as m
from ohsn_common.maps.geometry import Walls
from ohsn_common.maps.grid import grid_polygons
from ohsn_common.maps.load import polygon_edges, to_world
from ohsn_common.maps.ros import grid_free
from ohsn_common.ros2.config import Ros2Config
from ohsn_common.ros2.people import FrameRejected, apply
from ohsn_common.ros2.trackers.base import stamp_s

# 2^23 cells (a 145 m square at 5 cm): the payload the bridge's map inbox takes (8 MiB of cells
# plus the header), and ~1 s of contour tracing on a shared 2-core machine. A bigger map is
# refused, not cut: the robot would otherwise plan among part of its walls without knowing.
MAX_CELLS = 1 << 23
MAX_GRID_BYTES = MAX_CELLS + 4096  # the CDR around the cells: header, frame name, metadata
MIN_RESOLUTION_M = 1e-3  # finer than any mapping sensor; below it the cell count explodes


@dataclass(frozen=True, eq=False)
class RosMap:
    t: float  # header stamp, s
    frame: str  # header.frame_id
    walls: Walls  # in the odometry frame


def _yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def map_to_odom(frame: str, cfg: Ros2Config):
    """The fixed frame the map is in, or None for the odometry frame itself; FrameRejected
    for an unknown frame or one mounted on the robot (a map does not move with the robot)."""
    name = frame.lstrip("/")
    if name == cfg.odom_frame:
        return None
    ff = next((f for f in cfg.fixed_frames if f.frame == name), None)
    if ff is None or ff.parent != "odom":
        raise FrameRejected(f"map in frame {frame!r}: neither {cfg.odom_frame!r} nor a [ros2] "
                            "fixed_frames entry with parent = \"odom\"")  # fmt: skip
    return ff


def decode_grid(msg: Any, cfg: Ros2Config) -> RosMap:
    """An OccupancyGrid message (rosbags' object) -> its walls in the odometry frame."""
    ff = map_to_odom(str(msg.header.frame_id), cfg)
    info = msg.info
    w, h, res = int(info.width), int(info.height), float(info.resolution)
    if not (w > 0 and h > 0 and w * h <= MAX_CELLS):
        raise ValueError(f"map of {w} x {h} cells: need 1..{MAX_CELLS} cells")
    data = np.asarray(msg.data)
    if data.shape != (w * h,):
        raise ValueError(f"map of {w} x {h} cells carries {data.size} values")
    if not (math.isfinite(res) and res >= MIN_RESOLUTION_M):
        raise ValueError(f"map resolution {res} m is not finite or under {MIN_RESOLUTION_M} m")
    p, q = info.origin.position, info.origin.orientation
    pose = [float(v) for v in (p.x, p.y, q.x, q.y, q.z, q.w)]
    if not all(math.isfinite(v) for v in pose):
        raise ValueError("map origin is not finite")
    if not (data.min() >= -1 and data.max() <= 100):
        raise ValueError("map values outside -1 (unknown) and 0..100 (occupancy %)")
    free = grid_free(data, w, h)
    if not free.any():
        raise ValueError("map without a free cell (every cell occupied or unknown)")
    polys = to_world(grid_polygons(free), res, (pose[0], pose[1], _yaw(q)))
    if ff is not None:
        polys = tuple(apply(ff, poly, None)[0] for poly in polys)
    segs = np.concatenate([np.empty((0, 4)), *(polygon_edges(poly) for poly in polys)])
    if not (np.all(np.isfinite(segs)) and np.all(np.abs(segs) <= m.POS_MAX_M)):
        raise ValueError("map walls outside the protocol's range")
    return RosMap(stamp_s(msg.header), str(msg.header.frame_id), Walls(segs, polys))
