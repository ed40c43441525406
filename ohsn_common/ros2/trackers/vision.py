"""vision_msgs/msg/Detection3DArray (ros-perception/vision_msgs 4.x, Humble on): a string id
per detection and its box centre. An empty id means the detector does not track: then the
whole message is taken as id-less detections (our tracker assigns ids)."""

from ohsn_common.ros2.trackers.base import detections, xy

TYPE = "vision_msgs/msg/Detection3DArray"
MSGS = {
    "vision_msgs/msg/ObjectHypothesis": """string class_id
float64 score
""",
    "vision_msgs/msg/ObjectHypothesisWithPose": """vision_msgs/ObjectHypothesis hypothesis
geometry_msgs/PoseWithCovariance pose
""",
    "vision_msgs/msg/BoundingBox3D": """geometry_msgs/Pose center
geometry_msgs/Vector3 size
""",
    "vision_msgs/msg/Detection3D": """std_msgs/Header header
vision_msgs/ObjectHypothesisWithPose[] results
vision_msgs/BoundingBox3D bbox
string id
""",
    "vision_msgs/msg/Detection3DArray": """std_msgs/Header header
vision_msgs/Detection3D[] detections
""",
}


def decode(msg):
    dets = msg.detections
    pos = xy([d.bbox.center.position for d in dets])
    keys = tuple(str(d.id) for d in dets)
    return detections(msg, pos, keys if all(keys) else None)
