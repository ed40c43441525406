"""geometry_msgs/msg/PoseArray (DR-SPAAM and other detectors): positions only, no ids."""

from ohsn_common.ros2.trackers.base import detections, xy

TYPE = "geometry_msgs/msg/PoseArray"
MSGS: dict[str, str] = {}  # a standard type


def decode(msg):
    return detections(msg, xy([p.position for p in msg.poses]))
