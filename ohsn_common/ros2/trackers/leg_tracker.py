"""leg_tracker's PersonArray (angusleigh/leg_tracker): pose + id, no velocity. Its forks differ
(leg_tracker_ros2 adds covariance fields): a robot running one needs that fork's text here, and
on rmw_zenoh a wrong definition shows as a wrong type hash (rejected and counted)."""

from ohsn_common.ros2.trackers.base import detections, xy

TYPE = "leg_tracker/msg/PersonArray"
MSGS = {
    "leg_tracker/msg/Person": """geometry_msgs/Pose pose
uint32 id
""",
    "leg_tracker/msg/PersonArray": """std_msgs/Header header
leg_tracker/Person[] people
""",
}


def decode(msg):
    people = msg.people
    return detections(msg, xy([p.pose.position for p in people]), tuple(int(p.id) for p in people))
