"""people_msgs/msg/People (ros-perception/people, ros2 branch): name, position, velocity."""

from ohsn_common.ros2.trackers.base import detections, xy

TYPE = "people_msgs/msg/People"
MSGS = {
    "people_msgs/msg/Person": """string name
geometry_msgs/Point position
geometry_msgs/Point velocity
float64 reliability
string[] tagnames
string[] tags
""",
    "people_msgs/msg/People": """std_msgs/Header header
people_msgs/Person[] people
""",
}


def decode(msg):
    people = msg.people
    keys = tuple(str(p.name) for p in people)
    return detections(msg, xy([p.position for p in people]), keys, xy([p.velocity for p in people]))
