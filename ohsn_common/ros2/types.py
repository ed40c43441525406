"""Message types and their RIHS01 hashes, from rosbags' typestore (no ROS install).

The distribution's store holds the standard messages; the trackers' own (people_msgs,
leg_tracker, hunav_msgs, spencer_tracking_msgs, vision_msgs) are registered from the .msg
texts in ohsn_common/ros2/trackers/. The hash is rosbags' `Typestore.hash_rihs01`; Humble's
rmw_zenoh writes `TypeHashNotSupported` in its place.
"""

from __future__ import annotations

from functools import cache
from typing import Any

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from ohsn_common.ros2.trackers import ADAPTERS
from ohsn_common.ros2.wire import NO_HASH

STORES = {"humble": Stores.ROS2_HUMBLE, "jazzy": Stores.ROS2_JAZZY, "kilted": Stores.ROS2_KILTED}
ODOM = "nav_msgs/msg/Odometry"
GOAL = "geometry_msgs/msg/PoseStamped"
MAP = "nav_msgs/msg/OccupancyGrid"
PATH = "nav_msgs/msg/Path"
CMD = {"Twist": "geometry_msgs/msg/Twist", "TwistStamped": "geometry_msgs/msg/TwistStamped"}


@cache
def typestore(distro: str = "jazzy") -> Any:
    """The distribution's store with every tracker type registered (one per distro)."""
    ts = get_typestore(STORES[distro])
    types: dict[str, Any] = {}
    for mod in ADAPTERS.values():
        for name, text in mod.MSGS.items():
            types.update(get_types_from_msg(text, name))
    ts.register(types)
    return ts


def type_hash(ros_type: str, distro: str = "jazzy") -> str:
    """What rmw_zenoh puts in the key for `ros_type` on `distro`."""
    return NO_HASH if distro == "humble" else str(typestore(distro).hash_rihs01(ros_type))
