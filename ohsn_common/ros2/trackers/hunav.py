"""hunav_msgs/msg/Agents (robotics-upo/hunav_sim): id, pose, twist. Only people are kept
(type PERSON); the twist is taken as a world-frame velocity, as HuNavSim publishes it."""

import numpy as np

from ohsn_common.ros2.trackers.base import detections, xy

TYPE = "hunav_msgs/msg/Agents"
PERSON = 1
MSGS = {
    "hunav_msgs/msg/Agent": """uint8 PERSON=1
uint8 ROBOT=2
uint8 OTHER=3
uint8 BEH_REGULAR=1
uint8 BEH_IMPASSIVE=2
uint8 BEH_SURPRISED=3
uint8 BEH_SCARED=4
uint8 BEH_CURIOUS=5
uint8 BEH_THREATENING=6
uint8 BEH_NO_ACTIVE=0
uint8 BEH_ACTIVE_1=1
uint8 BEH_ACTIVE_2=2
int32 id
uint8 type
uint8 skin
uint8 behavior
string name
uint8 behavior_state
int8 group_id
geometry_msgs/Pose position
float32 yaw
geometry_msgs/Twist velocity
float32 desired_velocity
float32 radius
float32 linear_vel
float32 angular_vel
geometry_msgs/Pose[] goals
bool cyclic_goals
float32 goal_radius
geometry_msgs/Point[] closest_obs
""",
    "hunav_msgs/msg/Agents": """std_msgs/Header header
hunav_msgs/Agent[] agents
""",
}


def decode(msg):
    people = [a for a in msg.agents if int(a.type) == PERSON]
    pos = xy([a.position.position for a in people])
    vel = xy([a.velocity.linear for a in people]) if people else np.zeros((0, 2))
    return detections(msg, pos, tuple(int(a.id) for a in people), vel)
