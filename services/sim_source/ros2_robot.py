"""The simulator as a ROS 2 robot on rmw_zenoh (`ohsn up ros2-sim`), pure: a rehearsal of a ROS
robot without ROS.

What the simulator would put on our bus for the robot's side goes out as a ROS robot's topics
instead, on rmw_zenoh's wire (typed keys, the attachment on every sample): its odometry as
`nav_msgs/msg/Odometry`, the people it sees as `people_msgs/msg/People` (id as the name, with
velocities, like a tracker that reports them) and the episode's goal as RViz's
`geometry_msgs/msg/PoseStamped` on the goal topic, re-sent with every step as our simulator
re-sends its Goal. The stack must come back with `geometry_msgs/msg/TwistStamped` on cmd_vel,
through the ROS 2 bridge, stamped with the stamp of the people message it answers ([ros2]
use_sim_time): that stamp is how a lockstep step knows its answer, as our own Tracks' seq and t
are for the plain simulator. A command without rmw_zenoh's attachment or undecodable is dropped
and counted (`rejected`, and `bad_attachment` or `bad_cdr`, as the bridge counts its inputs),
as a ROS subscriber would drop it.

The simulator's truth and episode events stay on our bus (a ROS robot has neither), so the
recorder and `ohsn view` show them. Worlds with walls are refused: their map would reach the
stack as an OccupancyGrid, whose walls are not the simulator's segments, so the episodes would
not be those of `ohsn up local`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ohsn_common import topics as tp
from ohsn_common.errors import ConfigError
from ohsn_common.ros2 import types, wire
from ohsn_common.ros2.config import Ros2Config
from ohsn_common.sim.config import Scenario

PEOPLE = "people_msgs/msg/People"
# What the bridge reads from a ROS robot; everything else the simulator says stays on our bus.
ROBOT_TOPICS = (tp.GOAL, tp.ODOM, tp.TRACKS)


def check_config(cfg: Ros2Config, sc: Scenario) -> None:
    """A simulated ROS robot needs rmw_zenoh, TwistStamped with sim time and People; an open
    plane (ConfigError, before Zenoh, with what to change)."""
    wrong = []
    if cfg.transport != "rmw_zenoh":
        wrong.append('transport = "rmw_zenoh"')
    if cfg.cmd_type != "TwistStamped" or not cfg.use_sim_time:
        wrong.append('cmd_type = "TwistStamped" and use_sim_time = true (the stamp names the step)')
    if cfg.people_type != PEOPLE:
        wrong.append(f'people_type = "{PEOPLE}"')
    if not cfg.goal_topic:
        wrong.append("a goal_topic")
    if wrong:
        raise ConfigError("sim_source --ros2-robot plays a ROS robot on rmw_zenoh: the [ros2] "
                          f"table needs {'; '.join(wrong)} (deploy/profiles/ros2-sim.toml)")  # fmt: skip
    if not sc.map.empty:
        raise ConfigError(f"sim_source --ros2-robot: {sc.name} has walls; the simulated ROS "
                          "robot plays open-plane scenarios only (its map would reach the stack "
                          "as an occupancy grid, not as the simulator's walls)")  # fmt: skip


def stamp_ns(t: float) -> int:
    """A data time as ROS's integer nanoseconds: the same on both sides of the wire."""
    return round(t * 1e9)


@dataclass(frozen=True)
class Sample:
    key: str
    payload: bytes
    attachment: bytes


@dataclass(frozen=True)
class Twist:
    """A TwistStamped from the stack: the step it answers (its stamp) and the command."""

    t_ns: int
    v: float
    omega: float


class RosRobot:
    """Our messages for the robot's side -> rmw_zenoh samples; TwistStamped samples -> Twists."""

    def __init__(self, cfg: Ros2Config) -> None:
        self.cfg = cfg
        self.ts = types.typestore(cfg.distro)
        self.T = self.ts.types
        # Per topic the robot publishes (by name: a Topic holds its schema, not hashable): its
        # key, its publisher's attachment state (a GID of its own) and its CDR.
        self._pubs = {
            tp.GOAL.topic: (self._key(cfg.goal_topic, types.GOAL), wire.Writer(), self._goal),
            tp.ODOM.topic: (self._key(cfg.odom_topic, types.ODOM), wire.Writer(), self._odom),
            tp.TRACKS.topic: (self._key(cfg.people_topic, PEOPLE), wire.Writer(), self._people),
        }
        self.cmd_key = self._key(cfg.cmd_vel_topic, types.CMD["TwistStamped"])

    def _key(self, topic: str, ros_type: str) -> str:
        cfg = self.cfg
        return wire.data_key(
            cfg.domain_id, cfg.fq(topic), ros_type, types.type_hash(ros_type, cfg.distro)
        )

    def key_of(self, topic: tp.Topic) -> str:
        """The rmw_zenoh key one of ROBOT_TOPICS goes out on."""
        return self._pubs[topic.topic][0]

    def sample(self, topic: tp.Topic, body: dict, t: float) -> Sample:
        """One of ROBOT_TOPICS' bodies (`t`: the step's data time, for the goal's stamp)."""
        key, writer, encode = self._pubs[topic.topic]
        return Sample(key, encode(body, t), writer.next())

    def twist(self, payload: bytes, attachment: bytes | None) -> Twist:
        """wire.Rejected for what a ROS subscriber would drop: no well-formed attachment
        (`bad_attachment`), CDR that does not decode or values that are not finite (`bad_cdr`),
        the bridge's counters for the same faults."""
        try:
            wire.unpack_attachment(attachment)
        except ValueError as exc:
            raise wire.Rejected("bad_attachment", str(exc)) from None
        try:
            msg = self.ts.deserialize_cdr(payload, types.CMD["TwistStamped"])
        except Exception as exc:  # rosbags raises what the bytes make it raise
            raise wire.Rejected("bad_cdr", f"not a TwistStamped: {type(exc).__name__}") from None
        st = msg.header.stamp
        v, w = float(msg.twist.linear.x), float(msg.twist.angular.z)
        if not (math.isfinite(v) and math.isfinite(w)):
            raise wire.Rejected("bad_cdr", "a command that is not finite")
        return Twist(int(st.sec) * 10**9 + int(st.nanosec), v, w)

    # -- CDR ---------------------------------------------------------------------------------
    def _header(self, t: float):
        T, ns = self.T, stamp_ns(t)
        stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=self.cfg.odom_frame)

    def _point(self, x: float, y: float):
        return self.T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0)

    def _pose(self, x: float, y: float, yaw: float):
        T = self.T
        q = T["geometry_msgs/msg/Quaternion"](
            x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
        )
        return T["geometry_msgs/msg/Pose"](position=self._point(x, y), orientation=q)

    def _goal(self, body: dict, t: float) -> bytes:
        msg = self.T[types.GOAL](header=self._header(t), pose=self._pose(body["x"], body["y"], 0.0))
        return bytes(self.ts.serialize_cdr(msg, types.GOAL))

    def _odom(self, body: dict, t: float) -> bytes:
        T, cov = self.T, np.zeros(36)
        vec = T["geometry_msgs/msg/Vector3"]
        twist = T["geometry_msgs/msg/Twist"](linear=vec(x=float(body["v"]), y=0.0, z=0.0),
                                             angular=vec(x=0.0, y=0.0, z=float(body["omega"])))  # fmt: skip
        msg = T[types.ODOM](
            header=self._header(body["t"]), child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](
                pose=self._pose(body["x"], body["y"], body["theta"]), covariance=cov),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov),
        )  # fmt: skip
        return bytes(self.ts.serialize_cdr(msg, types.ODOM))

    def _people(self, body: dict, t: float) -> bytes:
        P = self.T["people_msgs/msg/Person"]
        people = [P(name=str(int(i)), position=self._point(*p), velocity=self._point(*v),
                    reliability=1.0, tagnames=[], tags=[])
                  for i, p, v in zip(body["ids"], body["pos"], body["vel"], strict=True)]  # fmt: skip
        msg = self.T[PEOPLE](header=self._header(body["t"]), people=people)
        return bytes(self.ts.serialize_cdr(msg, PEOPLE))
