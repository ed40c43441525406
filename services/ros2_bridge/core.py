"""The ROS 2 bridge's pure parts: CDR in and out, and the gate at the last hop to the base.

Whatever the transport (services/ros2_bridge/link.py), payloads are CDR, decoded with
rosbags' pure-Python type system: people from the profile's tracker type (one adapter per
type, ohsn_common/ros2/trackers/), odometry from `nav_msgs/msg/Odometry`, goals from
`geometry_msgs/msg/PoseStamped`, the map from `nav_msgs/msg/OccupancyGrid` (its walls:
ohsn_common/ros2/occupancy.py); our cmd_vel goes back as `geometry_msgs/msg/Twist` or
`TwistStamped`. Odometry, people, goals and the map must be in the odometry frame (people may be in a
configured fixed frame): anything else is rejected (FrameRejected), never used as odom.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np

from ohsn_common import bodies
from ohsn_common import messages as m
from ohsn_common.ros2 import types
from ohsn_common.ros2.config import Ros2Config
from ohsn_common.ros2.occupancy import MAX_GRID_BYTES, RosMap, decode_grid
from ohsn_common.ros2.path import decode_path
from ohsn_common.ros2.people import FrameRejected, PeopleIn
from ohsn_common.ros2.trackers import ADAPTERS
from ohsn_common.ros2.trackers.base import stamp_s
from ohsn_common.sim.config import RobotConfig
from ohsn_common.state import Observation, RobotState

ODOM_MAX_AGE_S = 0.75  # three control periods: older odometry is not paired with new tracks
# Like diff_drive_controller's cmd_vel_timeout (0.5 s), less our loop tick and the transport:
# the base has a zero Twist within 0.5 s of the last fresh command.
CMD_VEL_TIMEOUT_S = 0.45
ZERO_PERIOD_S = 0.25  # while no fresh command comes, zero is repeated at the control rate
SENT_WINDOW = 64  # Tracks whose commands are still accepted
# At most one map conversion a second (~0.3 s for the largest map, in the bridge's loop): a
# peer flooding big maps must not starve the commands; slam_toolbox re-publishes its growing
# map every 5 s (map_update_interval), map_server once.
MAP_PERIOD_S = 1.0
# use_sim_time: how long (wall s) a people message waits for the odometry of its own time
PAIR_WAIT_S = 0.2


def yaw_of(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


class Ros2Adapter:
    """Pure: CDR in, plain values out (and the command's CDR for the base)."""

    def __init__(self, cfg: Ros2Config | None = None) -> None:
        self.cfg = cfg or Ros2Config()
        self.ts = types.typestore(self.cfg.distro)
        self.tracker = ADAPTERS[self.cfg.people_type]
        self.people_in = PeopleIn(self.cfg)

    def _frame(self, what: str, header) -> None:
        if header.frame_id.lstrip("/") != self.cfg.odom_frame:
            raise FrameRejected(f"{what} in frame {header.frame_id!r}, not {self.cfg.odom_frame!r}")

    def people(self, raw: bytes, robot: RobotState | None = None) -> Observation:
        """The profile's tracker message -> people in the odometry frame (`robot`: the latest
        odometry, for people in a frame mounted on the robot)."""
        det = self.tracker.decode(self.ts.deserialize_cdr(raw, self.cfg.people_type))
        return self.people_in.observe(det, robot)

    def odometry(self, raw: bytes) -> tuple[RobotState, float]:
        msg = self.ts.deserialize_cdr(raw, types.ODOM)
        self._frame("odometry", msg.header)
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

    def goal(self, raw: bytes) -> tuple[float, float, float]:
        """A PoseStamped (RViz's "2D Goal Pose", Nav2) -> the goal's x, y in the odometry frame
        and its stamp (s)."""
        msg = self.ts.deserialize_cdr(raw, types.GOAL)
        self._frame("goal", msg.header)
        x, y = float(msg.pose.position.x), float(msg.pose.position.y)
        f = next(f for f in m.GOAL.fields if f.name == "x")
        if not all(math.isfinite(c) and f.lo <= c <= f.hi for c in (x, y)):
            raise ValueError("goal position is not finite or out of range")
        return x, y, stamp_s(msg.header)

    def map(self, raw: bytes) -> RosMap:
        """An OccupancyGrid -> its walls in the odometry frame (ValueError / FrameRejected)."""
        if len(raw) > MAX_GRID_BYTES:  # before decoding: rosbags would copy it all first
            raise ValueError(f"map of {len(raw)} bytes, over {MAX_GRID_BYTES}")
        return decode_grid(self.ts.deserialize_cdr(raw, types.MAP), self.cfg)

    def path(self, raw: bytes) -> np.ndarray:
        """A Path (Nav2's /plan) -> route points in the odometry frame (ros2/path.py)."""
        return decode_path(self.ts.deserialize_cdr(raw, types.PATH), self.cfg)

    def command(self, v: float, omega: float, t_ns: int) -> bytes:
        """Twist, or TwistStamped (stamp = `t_ns`, frame = cmd_frame) as the profile says."""
        T = self.ts.types
        vec = T["geometry_msgs/msg/Vector3"]
        twist = T["geometry_msgs/msg/Twist"](
            linear=vec(x=float(v), y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=float(omega))
        )
        name = types.CMD[self.cfg.cmd_type]
        if self.cfg.cmd_type == "Twist":
            return bytes(self.ts.serialize_cdr(twist, name))
        stamp = T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        header = T["std_msgs/msg/Header"](stamp=stamp, frame_id=self.cfg.cmd_frame)
        return bytes(self.ts.serialize_cdr(T[name](header=header, twist=twist), name))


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

    def restart_clock(self, now: float) -> None:
        """A robot on sim time whose clock starts (or runs backwards: a simulator's new
        episode) at `now`: the timeout counts from there. Otherwise a zero would be due at once,
        stamped with the robot's current time, which a lockstep simulator takes as the answer
        to its step."""
        self.last_fresh, self.last_zero = now, -math.inf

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


class SimTimeHold:
    """use_sim_time, pure: which people message may go on as Tracks now.

    The robot's topics come through separate subscriptions and may overtake one another on the
    way here, and a lockstep simulator's odometry (and goal, at an episode's start) changes
    every step: a people message stamped t is held until odometry stamped at or after t has
    come and, after the robot's clock ran backwards (a simulator's next episode) while it had
    a goal, a goal on the new clock; PAIR_WAIT_S of wall time at most, then it goes on with
    what there is (a robot that sends its goal once, a lost sample)."""

    def __init__(self) -> None:
        self.held: tuple[Observation, float] | None = None  # people, monotonic deadline
        self.odom_t = -math.inf
        self.need_goal = False

    def clock_ran_back(self, need_goal: bool) -> None:
        """The robot's clock started again: odometry on the new clock is needed, and a goal
        if the one held was of the old clock."""
        self.odom_t, self.need_goal = -math.inf, need_goal

    def odometry(self, t: float) -> None:
        self.odom_t = t

    def goal(self) -> None:
        self.need_goal = False

    def hold(self, obs: Observation, now: float) -> Observation | None:
        """Hold `obs`; the people message it replaces (to go on at once), if one was held."""
        early = self.held[0] if self.held else None
        self.held = (obs, now + PAIR_WAIT_S)
        return early

    def release(self, now: float) -> Observation | None:
        """The held people message if it may go on at `now` (monotonic s)."""
        if self.held is None:
            return None
        obs, deadline = self.held
        if (self.odom_t >= obs.t and not self.need_goal) or now >= deadline:
            self.held = None
            return obs
        return None


class MapIntake:
    """Which ROS map to convert when, pure: the same bytes as the map converted last are not
    converted again (the publisher cache's copy of a map that also came live, a re-publish),
    at most one conversion every MAP_PERIOD_S, and of the maps that came meanwhile only the
    newest. A map that fails is not retried (its bytes are the last converted)."""

    def __init__(self, period_s: float = MAP_PERIOD_S) -> None:
        self.period_s = period_s
        self.digest = b""  # of the map converted last
        self.pending: tuple[bytes, bytes] | None = None  # (payload, digest) waiting
        self.last = -math.inf

    def offer(self, raw: bytes) -> None:
        d = hashlib.sha256(raw).digest()
        self.pending = None if d == self.digest else (raw, d)

    def due(self, now: float) -> bytes | None:
        """The map to convert at `now` (monotonic s), or None."""
        if self.pending is None or now - self.last < self.period_s:
            return None
        (raw, self.digest), self.pending = self.pending, None
        self.last = now
        return raw
