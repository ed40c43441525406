"""The ROS 2 bridge's pure parts: CDR in and out, and the gate at the last hop to the base.

The bridge puts every ROS 2 topic on a Zenoh key (by default the topic name
without the leading slash) with CDR payloads. We decode them with rosbags'
pure-Python type system: people from `people_msgs/msg/People` (its message
definition is registered below) or `geometry_msgs/msg/PoseArray` (no ids:
a nearest-neighbour tracker assigns them), odometry from
`nav_msgs/msg/Odometry`; and our cmd_vel goes back as `geometry_msgs/msg/Twist`.
People and odometry must be in the same fixed frame (odom or map).
"""

from __future__ import annotations

import math

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from ohsn_common import bodies
from ohsn_common import messages as m
from ohsn_common.sim.config import RobotConfig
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
# Like diff_drive_controller's cmd_vel_timeout (0.5 s), less our loop tick and the transport:
# the base has a zero Twist within 0.5 s of the last fresh command.
CMD_VEL_TIMEOUT_S = 0.45
ZERO_PERIOD_S = 0.25  # while no fresh command comes, zero is repeated at the control rate
NAMES_CAP = 4096  # people_msgs names remembered (a tracker may invent a new one per person)
SENT_WINDOW = 64  # Tracks whose commands are still accepted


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
        self._names: dict[str, int] = {}  # people_msgs name -> id, the most recent NAMES_CAP
        self._tracks: dict[int, tuple[np.ndarray, float]] = {}  # PoseArray tracker: id -> (pos, t)
        self._next_id = 0

    def _id_of(self, name: str) -> int:
        i = self._names.pop(name, None)
        if i is None:
            i, self._next_id = self._next_id, self._next_id + 1
        self._names[name] = i  # the most recently seen goes last
        while len(self._names) > NAMES_CAP:
            del self._names[next(iter(self._names))]
        return i

    def people(self, raw: bytes) -> Observation:
        msg = self.ts.deserialize_cdr(raw, "people_msgs/msg/People")
        ids = np.array([self._id_of(p.name) for p in msg.people], dtype=np.int64)
        pos = np.array([[p.position.x, p.position.y] for p in msg.people], dtype=float).reshape(
            -1, 2
        )
        vel = np.array([[p.velocity.x, p.velocity.y] for p in msg.people], dtype=float).reshape(
            -1, 2
        )
        return plausible(Observation(stamp_s(msg.header), ids, pos, vel))

    def poses(self, raw: bytes) -> Observation:
        """PoseArray has no ids: associate greedily with the previous frame, difference for velocity."""
        msg = self.ts.deserialize_cdr(raw, "geometry_msgs/msg/PoseArray")
        t = stamp_s(msg.header)
        pos = np.array([[p.position.x, p.position.y] for p in msg.poses], dtype=float).reshape(
            -1, 2
        )
        pos = pos[np.all(np.isfinite(pos), axis=1)]  # a NaN pose would poison the tracker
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
        for k in np.flatnonzero(ids < 0):
            ids[k] = self._next_id
            self._next_id += 1
        self._tracks = {int(i): (pos[j], t) for j, i in enumerate(ids)}
        return plausible(Observation(t, ids, pos, vel))

    def odometry(self, raw: bytes) -> tuple[RobotState, float]:
        msg = self.ts.deserialize_cdr(raw, "nav_msgs/msg/Odometry")
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        tw = msg.twist.twist
        robot = RobotState(
            float(p.x), float(p.y), yaw_of(q), float(tw.linear.x), float(tw.angular.z)
        )
        t = stamp_s(msg.header)
        body = bodies.odom_body(robot, t)
        for f in m.ODOMETRY.fields:
            if not (math.isfinite(body[f.name]) and f.lo <= body[f.name] <= f.hi):
                raise ValueError(f"odometry {f.name} is not finite or implausible")
        return robot, t

    def twist(self, v: float, omega: float) -> bytes:
        T = self.ts.types
        vec = T["geometry_msgs/msg/Vector3"]
        msg = T["geometry_msgs/msg/Twist"](
            linear=vec(x=float(v), y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=float(omega))
        )
        return bytes(self.ts.serialize_cdr(msg, "geometry_msgs/msg/Twist"))


def plausible(obs: Observation) -> Observation:
    """Only people the protocol can carry: finite, in range, at most MAX_PEOPLE (a tracker's
    glitch drops a row, not the whole frame). A bad stamp drops the frame (ValueError)."""
    if not (math.isfinite(obs.t) and 0.0 <= obs.t <= m.T_MAX_S):
        raise ValueError("stamp outside the protocol's time range")
    pos_f, vel_f = (next(f for f in m.TRACKS.fields if f.name == n) for n in ("pos", "vel"))
    ok = np.all(np.isfinite(obs.pos) & (np.abs(obs.pos) <= pos_f.hi), axis=1) & np.all(
        np.isfinite(obs.vel) & (np.abs(obs.vel) <= vel_f.hi), axis=1
    )
    keep = np.flatnonzero(ok)[: m.MAX_PEOPLE]
    return Observation(obs.t, obs.ids[keep], obs.pos[keep], obs.vel[keep])


class CmdGate:
    """The last hop to the base, pure. A command goes out only if it is fresh (it answers a
    Tracks message this bridge sent less than CMD_VEL_TIMEOUT_S ago: same seq and t), and
    always clamped to the robot's limits; when no fresh command came for CMD_VEL_TIMEOUT_S,
    the base gets zero, repeated every ZERO_PERIOD_S."""

    def __init__(self, robot: RobotConfig | None = None) -> None:
        self.robot = robot or RobotConfig()
        self.sent: dict[int, tuple[float, float]] = {}  # tracks seq -> (t, monotonic sent)
        self.last_fresh = -math.inf
        self.last_zero = -math.inf

    def tracks_sent(self, seq: int, t: float, now: float) -> None:
        self.sent[seq] = (t, now)
        while len(self.sent) > SENT_WINDOW:
            del self.sent[next(iter(self.sent))]

    def command(self, msg: m.Message, now: float) -> tuple[float, float, bool] | None:
        """(v, omega, clamped) to send now, or None for a command that is not fresh."""
        row = self.sent.get(msg["tracks_seq"])
        if row is None or row[0] != msg["t"] or now - row[1] > CMD_VEL_TIMEOUT_S:
            return None
        rc = self.robot
        v = min(max(float(msg["v"]), rc.v_min), rc.v_max)
        w = min(max(float(msg["omega"]), -rc.omega_max), rc.omega_max)
        self.last_fresh = now
        return v, w, (v, w) != (msg["v"], msg["omega"])

    def zero_due(self, now: float) -> bool:
        """Whether to send a zero Twist now (and note that it was sent)."""
        if now - self.last_fresh < CMD_VEL_TIMEOUT_S or now - self.last_zero < ZERO_PERIOD_S:
            return False
        self.last_zero = now
        return True

    def next_due(self, now: float) -> float:
        """Seconds until zero_due may change its answer (the loop sleeps no longer)."""
        return max(
            0.0, max(self.last_fresh + CMD_VEL_TIMEOUT_S, self.last_zero + ZERO_PERIOD_S) - now
        )
