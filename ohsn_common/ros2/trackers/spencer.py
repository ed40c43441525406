"""spencer_tracking_msgs/msg/TrackedPersons (spencer-project): id, pose and twist with
covariance. SPENCER is mostly ROS 1; the ROS 2 ports keep these fields (`duration` becomes
builtin_interfaces/Duration)."""

from ohsn_common.ros2.trackers.base import detections, xy

TYPE = "spencer_tracking_msgs/msg/TrackedPersons"
MSGS = {
    "spencer_tracking_msgs/msg/TrackedPerson": """uint64 track_id
bool is_occluded
bool is_matched
uint64 detection_id
uint64[] detection_ids
builtin_interfaces/Duration age
geometry_msgs/PoseWithCovariance pose
geometry_msgs/TwistWithCovariance twist
""",
    "spencer_tracking_msgs/msg/TrackedPersons": """std_msgs/Header header
spencer_tracking_msgs/TrackedPerson[] tracks
""",
}


def decode(msg):
    tracks = msg.tracks
    pos = xy([t.pose.pose.position for t in tracks])
    vel = xy([t.twist.twist.linear for t in tracks])
    return detections(msg, pos, tuple(int(t.track_id) for t in tracks), vel)
