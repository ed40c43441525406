"""A real robot as the perception source, through zenoh-bridge-ros2dds (no ROS install needed).

The bridge puts every ROS 2 topic on a Zenoh key (by default the topic name
without the leading slash) with CDR payloads. We decode them with rosbags'
pure-Python type system: people from `people_msgs/msg/People` (its message
definition is registered below) or `geometry_msgs/msg/PoseArray` (no ids:
a nearest-neighbour tracker assigns them), odometry from
`nav_msgs/msg/Odometry`; and our cmd_vel goes back as `geometry_msgs/msg/Twist`.
People and odometry must be in the same fixed frame (odom or map).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common import wire
from ohsn_common.state import Observation, RobotState

PERSON_MSG = """string name
geometry_msgs/Point position
geometry_msgs/Point velocity
float64 reliability
string[] tagnames
string[] tags
"""
PEOPLE_MSG = """std_msgs/Header header
people_msgs/Person[] people
"""
TRACK_GATE_M = (
    1.0  # PoseArray association: a pose farther than this from every track starts a new one
)
ODOM_MAX_AGE_S = 0.75  # three control periods: older odometry is not paired with new tracks


def typestore():
    ts = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    types.update(get_types_from_msg(PERSON_MSG, "people_msgs/msg/Person"))
    types.update(get_types_from_msg(PEOPLE_MSG, "people_msgs/msg/People"))
    ts.register(types)
    return ts


def stamp_s(header) -> float:
    return float(header.stamp.sec) + 1e-9 * float(header.stamp.nanosec)


def yaw_of(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


class Ros2Adapter:
    """Pure: CDR in, plain values out (and Twist CDR for the base)."""

    def __init__(self) -> None:
        self.ts = typestore()
        self._names: dict[str, int] = {}
        self._tracks: dict[int, tuple[np.ndarray, float]] = {}  # PoseArray tracker: id -> (pos, t)
        self._next_id = 0

    def _id_of(self, name: str) -> int:
        if name not in self._names:
            self._names[name] = len(self._names)
        return self._names[name]

    def people(self, raw: bytes) -> Observation:
        msg = self.ts.deserialize_cdr(raw, "people_msgs/msg/People")
        ids = np.array([self._id_of(p.name) for p in msg.people], dtype=np.int64)
        pos = np.array([[p.position.x, p.position.y] for p in msg.people], dtype=float).reshape(
            -1, 2
        )
        vel = np.array([[p.velocity.x, p.velocity.y] for p in msg.people], dtype=float).reshape(
            -1, 2
        )
        return Observation(stamp_s(msg.header), ids, pos, vel)

    def poses(self, raw: bytes) -> Observation:
        """PoseArray has no ids: associate greedily with the previous frame, difference for velocity."""
        msg = self.ts.deserialize_cdr(raw, "geometry_msgs/msg/PoseArray")
        t = stamp_s(msg.header)
        pos = np.array([[p.position.x, p.position.y] for p in msg.poses], dtype=float).reshape(
            -1, 2
        )
        ids = np.full(len(pos), -1, dtype=np.int64)
        vel = np.zeros_like(pos)
        free = dict(self._tracks)
        pairs = sorted(
            (
                (float(np.hypot(*(pos[j] - p0))), j, i)
                for i, (p0, _) in free.items()
                for j in range(len(pos))
            ),
        )
        for d, j, i in pairs:
            if d > TRACK_GATE_M or ids[j] >= 0 or i not in free:
                continue
            p0, t0 = free.pop(i)
            ids[j] = i
            vel[j] = (pos[j] - p0) / max(t - t0, 1e-3)
        for j in np.flatnonzero(ids < 0):
            ids[j] = self._next_id
            self._next_id += 1
        self._tracks = {int(i): (pos[j], t) for j, i in enumerate(ids)}
        return Observation(t, ids, pos, vel)

    def odometry(self, raw: bytes) -> tuple[RobotState, float]:
        msg = self.ts.deserialize_cdr(raw, "nav_msgs/msg/Odometry")
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        tw = msg.twist.twist
        return RobotState(
            float(p.x), float(p.y), yaw_of(q), float(tw.linear.x), float(tw.angular.z)
        ), stamp_s(msg.header)

    def twist(self, v: float, omega: float) -> bytes:
        T = self.ts.types
        vec = T["geometry_msgs/msg/Vector3"]
        msg = T["geometry_msgs/msg/Twist"](
            linear=vec(x=float(v), y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=float(omega))
        )
        return bytes(self.ts.serialize_cdr(msg, "geometry_msgs/msg/Twist"))


def run(rt, args: argparse.Namespace) -> int:
    """Bridge keys in, OHSN keys out; cmd_vel back to the bridge as Twist."""
    ad = Ros2Adapter()
    people_key = args.ros2_poses or args.ros2_people
    cmd_key = tp.key(args.robot_id, tp.CMD_VEL)
    rt.bus.subscribe([people_key, args.ros2_odom, cmd_key], rt.inbox)
    odom: tuple[RobotState, float] | None = None  # (state, arrival time)
    rt.state = "running"
    rt.bus.announce()
    rt.log.info(
        "bridging %s + %s -> tracks/odom, cmd_vel -> %s", people_key, args.ros2_odom, args.ros2_cmd
    )
    while not rt.stop.is_set():
        rt.inbox.wait(0.05)
        for r in rt.inbox.pop_all():
            try:
                if r.key == cmd_key:
                    cmd = rt.decode(r, m.VELOCITY_CMD)
                    if cmd is not None:
                        rt.bus.put_raw(args.ros2_cmd, ad.twist(cmd["v"], cmd["omega"]))
                        rt.counters["twists"] += 1
                    continue
                if r.key == args.ros2_odom:
                    odom = (ad.odometry(r.payload)[0], r.t_recv)
                    continue
                obs = ad.poses(r.payload) if args.ros2_poses else ad.people(r.payload)
            except Exception as exc:  # a bad CDR payload from the robot: count it, keep serving
                rt.counters["rejected"] += 1
                rt.log.warning("undecodable ROS 2 message on %s: %s", r.key, str(exc)[:120])
                continue
            if odom is None or time.monotonic() - odom[1] > ODOM_MAX_AGE_S:
                rt.counters["tracks_without_odom"] += 1  # no pairing: the MPC will stop the robot
                rt.bus.publish(tp.TRACKS, m.TRACKS, wire.tracks_body(obs))
                continue
            if args.goal:
                rt.bus.publish(tp.GOAL, m.GOAL, {"x": args.goal[0], "y": args.goal[1]})
            rt.bus.publish(tp.ODOM, m.ODOMETRY, wire.odom_body(odom[0], obs.t))
            rt.bus.publish(tp.TRACKS, m.TRACKS, wire.tracks_body(obs))
            rt.counters["tracks"] += 1
        rt.beat()
    return 0
