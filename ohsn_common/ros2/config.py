"""The profile's [ros2] table: how the ROS 2 robot is reached and what it speaks.

Read by the strict loader like the other tables (ohsn_common/params.py); only the
ros2_bridge service looks at it. Topic names follow ROS: a relative name is put under
`namespace`, an absolute one (leading `/`) is taken as it is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from ohsn_common.messages import GOAL_TTL_MAX_S

PEOPLE_TYPES = (
    "people_msgs/msg/People",
    "geometry_msgs/msg/PoseArray",
    "leg_tracker/msg/PersonArray",
    "hunav_msgs/msg/Agents",
    "spencer_tracking_msgs/msg/TrackedPersons",
    "vision_msgs/msg/Detection3DArray",
)
PeopleType = Literal[
    "people_msgs/msg/People",
    "geometry_msgs/msg/PoseArray",
    "leg_tracker/msg/PersonArray",
    "hunav_msgs/msg/Agents",
    "spencer_tracking_msgs/msg/TrackedPersons",
    "vision_msgs/msg/Detection3DArray",
]


@dataclass(frozen=True)
class FixedFrame:
    """A fixed 2D transform from `frame` (where a tracker reports people) to `parent`: the
    odometry frame (a frame fixed in the world, e.g. a map aligned once), or "base" (a sensor
    mounted on the robot: composed with the robot's odometry pose at each message)."""

    frame: str
    parent: Literal["odom", "base"] = "odom"
    x: float = 0.0  # m, the frame's origin in the parent
    y: float = 0.0
    yaw: float = 0.0  # rad

    def __post_init__(self) -> None:
        if not self.frame:
            raise ValueError("fixed_frames: frame must be a non-empty name")
        if abs(self.yaw) > 2 * math.pi:
            raise ValueError("fixed_frames: yaw is in radians, within [-2 pi, 2 pi]")


@dataclass(frozen=True)
class Ros2Config:
    transport: Literal["bridge", "rmw_zenoh"] = "bridge"
    # humble: rmw_zenoh keys carry "TypeHashNotSupported"; jazzy / kilted: the RIHS01 hash
    distro: Literal["humble", "jazzy", "kilted"] = "jazzy"
    domain_id: int = 0  # ROS_DOMAIN_ID (rmw_zenoh's keys begin with it; the bridge ignores it)
    namespace: str = ""  # e.g. "/robot1": relative topic names go under it
    node_name: str = "ohsn_bridge"  # what `ros2 node list` shows (rmw_zenoh)
    odom_topic: str = "odom"
    people_topic: str = "people"
    people_type: PeopleType = "people_msgs/msg/People"
    cmd_vel_topic: str = "cmd_vel"
    cmd_type: Literal["Twist", "TwistStamped"] = "Twist"  # Jazzy's diff_drive_controller: Stamped
    cmd_frame: str = "base_link"  # TwistStamped's header.frame_id
    goal_topic: str = "goal_pose"  # geometry_msgs/msg/PoseStamped (RViz, Nav2); "" = none
    goal_ttl_s: float = 600.0  # how long a goal from ROS holds after it arrived
    # nav_msgs/msg/OccupancyGrid (map_server, slam_toolbox), in odom_frame or a fixed frame
    # whose parent is "odom"; re-published as our Map windows; "" = none
    map_topic: str = "map"
    # nav_msgs/msg/Path (Nav2's planner_server), in the map's frames: the MPC follows it as its
    # global route while it ends at the goal (docs/ros2.md); "" = none (the MPC routes itself)
    path_topic: str = "plan"
    odom_frame: str = "odom"  # the frame odometry, people, goals and the map must be in
    # ROS's use_sim_time: the robot's clock is its messages' stamps (a simulator's). The
    # bridge's timeouts run on it, and TwistStamped carries the stamp of the people message it
    # answers (so a lockstep simulator knows its step: `ohsn up ros2-sim`), not the wall clock.
    use_sim_time: bool = False
    fixed_frames: tuple[FixedFrame, ...] = ()  # other people frames, with their transform

    def __post_init__(self) -> None:
        if not 0 <= self.domain_id <= 232:  # ROS 2's valid domain ids
            raise ValueError("domain_id must be in 0..232")
        if not 0.05 <= self.goal_ttl_s <= GOAL_TTL_MAX_S:
            raise ValueError(f"goal_ttl_s must be in 0.05..{GOAL_TTL_MAX_S:g} s (a Goal's range)")
        for name in (self.odom_topic, self.people_topic, self.cmd_vel_topic, self.odom_frame):
            if not name.strip("/"):
                raise ValueError("topic and frame names must not be empty")
        frames = [f.frame for f in self.fixed_frames]
        if len(set(frames)) != len(frames) or self.odom_frame in frames:
            raise ValueError("fixed_frames: each frame once, and not the odometry frame")

    def fq(self, topic: str) -> str:
        """The fully qualified name without its leading slash ("robot1/odom"): the bridge's
        key and the middle of rmw_zenoh's."""
        if topic.startswith("/"):
            return topic.strip("/")
        return "/".join(p for p in (self.namespace.strip("/"), topic.strip("/")) if p)
