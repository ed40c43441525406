"""A real robot as the source, over ROS 2's Zenoh wires (no ROS install needed).

The profile's [ros2] table (`--params`) says how: through zenoh-bridge-ros2dds (`transport =
"bridge"`) or straight to rmw_zenoh nodes (`"rmw_zenoh"`: typed keys, attachments, graph
tokens). People (the profile's tracker type) and `nav_msgs/msg/Odometry` become Tracks with
their Odometry; a goal comes from `/goal_pose` (or `--goal`); the map from `/map` becomes our
Map windows (converted once per new map, latched maps fetched from the publisher's cache);
the MPC's cmd_vel goes back as `Twist` or `TwistStamped`, only when it answers a Tracks this
bridge sent lately, clamped, and zero when no fresh command came. Every sample refused is
counted by its reason.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ohsn_common import bodies
from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.bus import Inbox, Received
from ohsn_common.maps.window import MapFeed, map_body
from ohsn_common.params import add_params_arg, load_params
from ohsn_common.ros2.occupancy import MAX_GRID_BYTES
from ohsn_common.ros2.people import FrameRejected
from ohsn_common.ros2.wire import Rejected
from ohsn_common.state import Observation, RobotState
from services.common import Runtime, add_common_args, run_main
from services.ros2_bridge.core import (
    ODOM_MAX_AGE_S,
    CmdGate,
    MapIntake,
    Ros2Adapter,
    SimTimeHold,
)
from services.ros2_bridge.link import Link

NAME = "ros2_bridge"


class Bridge:
    """ROS keys in, OHSN keys out; cmd_vel back to the robot."""

    def __init__(self, rt: Runtime, args: argparse.Namespace) -> None:
        params = load_params(args)
        self.rt, self.args, self.cfg = rt, args, params.ros2
        self.ad = Ros2Adapter(self.cfg)
        self.link = Link(self.cfg)
        self.gate = CmdGate(params.robot)
        self.cmd_key = tp.key(args.robot_id, tp.CMD_VEL)
        self.odom: tuple[RobotState, float] | None = None  # (state, arrival time)
        self.odom_t = -1.0  # the latest odometry's stamp (a Map's data time)
        # A map is far over the protocol's 1 MiB: its own small inbox takes it (two at most)
        self.map_inbox = Inbox(2, 4, 3 * MAX_GRID_BYTES, max_payload=MAX_GRID_BYTES)
        self.map_oversize = 0  # of map_inbox.oversize, those counted already
        self.intake = MapIntake()
        self.feed: MapFeed | None = None
        self.map_t = 0.0  # the map's own stamp (the Map's data time before any odometry)
        self.goal: tuple[float, float, float] | None = None  # ROS goal: x, y, deadline
        self.goal_t = 0.0  # the goal's own stamp
        self.route: tuple[np.ndarray, float] | None = None  # ROS path: points, deadline
        self.sim_t: float | None = None  # use_sim_time: the robot's newest stamp (None: none yet)
        self.hold = SimTimeHold()  # use_sim_time: people wait for the odometry of their time
        if self.cfg.use_sim_time:
            self.gate.restart_clock(math.inf)  # no zero before the robot's clock has started

    def clock(self, t_recv: float) -> float:
        """The clock of the bridge's timeouts (gate, odometry age, goal and path deadlines): a
        sample's arrival (monotonic s), or with [ros2] use_sim_time the robot's own, the newest
        stamp it sent, which stands still while a simulator waits for our command (ROS's
        /clock semantics), so that a slow answer is not taken for a dead planner."""
        return self.robot_time() if self.cfg.use_sim_time else t_recv

    def robot_time(self) -> float:
        """use_sim_time: the robot's clock (0 before its first stamp)."""
        return 0.0 if self.sim_t is None else self.sim_t

    def advance_sim_time(self, stamp: float) -> None:
        """use_sim_time: the robot's clock is the newest stamp of its odometry and people (a
        goal is stamped when it was set, maybe long ago: it does not move the clock). When
        the clock starts or runs backwards (a simulator's next episode), the gate's timeout
        counts from there, and the odometry and the goal of the old clock are dropped: they
        belong to another episode (a goal stamped on the new clock, come first, stays)."""
        if not self.cfg.use_sim_time:
            return
        if self.sim_t is None or stamp < self.sim_t:
            self.gate.restart_clock(stamp)
            old_goal = self.goal is not None and self.goal_t > stamp
            self.hold.clock_ran_back(need_goal=old_goal)
            self.odom = None
            if old_goal:
                self.goal = None
        self.sim_t = stamp

    def twist(self, v: float, w: float, answers_t: float | None = None) -> None:
        """cmd_vel to the base. TwistStamped's stamp is the wall clock, or with use_sim_time
        the stamp of the people message the command answers (`answers_t`; a zero: the robot's
        current time), which is how a simulator knows which of its steps it answers."""
        if self.cfg.use_sim_time:
            t_ns = round((self.robot_time() if answers_t is None else answers_t) * 1e9)
        else:
            t_ns = time.time_ns()
        key, attachment = self.link.out()
        self.rt.bus.put_raw(key, self.ad.command(v, w, t_ns), attachment)

    def on_command(self, r: Received) -> None:
        """A VelocityCmd: forwarded (clamped) only if it answers one of our own recent Tracks."""
        rt = self.rt
        cmd = rt.decode(r, m.VELOCITY_CMD)
        out = self.gate.command(cmd, self.clock(r.t_recv)) if cmd is not None else None
        if cmd is not None and out is None:
            rt.count("out_of_window")  # stale, or not an answer to our own tracks
        if cmd is not None and out is not None:
            self.twist(out[0], out[1], cmd["t"])
            rt.count("twists")
            if out[2]:
                rt.count("clamped")

    def on_robot_data(self, r: Received) -> None:
        """Odometry and goals are kept; people become Tracks, with the odometry of that instant
        (on sim time, once it has come: SimTimeHold); a map waits for its conversion
        (MapIntake)."""
        obs = self.guarded(r.key, self.take, r)
        if obs is not None and not self.cfg.use_sim_time:
            self.send_tracks(bodies.tracks_body(obs), obs.t, r.t_recv)
            return
        if obs is not None:
            self.advance_sim_time(obs.t)
            early = self.hold.hold(obs, time.monotonic())
            if early is not None:  # a newer people message came first: the older goes now
                self.send_tracks(bodies.tracks_body(early), early.t, self.robot_time())
        self.release_held()

    def release_held(self) -> None:
        """use_sim_time: the held people message as Tracks, once it may go on."""
        obs = self.hold.release(time.monotonic())
        if obs is not None:
            self.send_tracks(bodies.tracks_body(obs), obs.t, self.robot_time())

    def take(self, r: Received) -> Observation | None:
        """The sample decoded and kept; people are returned (Tracks to send)."""
        rt = self.rt
        role = self.link.classify(r.key, r.attachment).role
        if role == "odom":
            robot, t = self.ad.odometry(r.payload)
            self.advance_sim_time(t)
            self.odom, self.odom_t = (robot, self.clock(r.t_recv)), t
            self.hold.odometry(t)
        elif role == "map":
            self.intake.offer(r.payload)
        elif role == "goal":
            x, y, self.goal_t = self.ad.goal(r.payload)
            # on sim time a goal holds from its own stamp (it may come before the new clock's
            # odometry); else from its arrival
            since = self.goal_t if self.cfg.use_sim_time else r.t_recv
            self.goal = (x, y, since + self.cfg.goal_ttl_s)
            self.hold.goal()
            rt.count("goals")
        elif role == "path":
            self.route = (self.ad.path(r.payload), self.clock(r.t_recv) + self.cfg.goal_ttl_s)
            rt.count("routes")
        else:
            return self.ad.people(r.payload, self.odom[0] if self.odom else None)
        return None

    def guarded(self, key: str, fn: Callable[..., Any], *args: Any) -> Any:
        """fn(*args), or None with the refusal of the robot's sample counted by its reason."""
        rt = self.rt
        try:
            return fn(*args)
        except Rejected as exc:  # before decoding: a wrong key, type, hash or attachment
            rt.count("rejected")
            rt.count(exc.reason)
            rt.warn(exc.reason, "refused a ROS 2 sample: %s", str(exc)[:160])
        except FrameRejected as exc:
            rt.count("rejected")
            rt.count("wrong_frame")
            rt.warn("frame", "refused a ROS 2 message: %s", str(exc)[:160])
        except Exception as exc:  # a bad CDR payload from the robot: count it, keep serving
            rt.count("rejected")
            rt.count("bad_cdr")
            rt.warn("cdr", "undecodable ROS 2 message on %s: %s", key, str(exc)[:120])
        return None

    def convert_map(self, raw: bytes) -> None:
        """A new map replaces the old one; its first window goes out at once."""
        t0 = time.monotonic()
        rm = self.ad.map(raw)
        self.feed, self.map_t = MapFeed(rm.walls), rm.t
        self.rt.count("maps")
        self.rt.log.info("map %s from ROS (frame %s): %d wall segments, converted in %.2f s",
                         self.feed.map_id, rm.frame, rm.walls.segments.shape[0],
                         time.monotonic() - t0)  # fmt: skip

    def send_map(self, now: float) -> None:
        """The map's window around the robot when due (MapFeed: cut, re-cut, re-send)."""
        if self.feed is None:
            return
        # before any odometry the robot is taken at the odometry frame's origin; the window
        # is cut again once odometry shows it elsewhere
        pos = np.array([self.odom[0].x, self.odom[0].y]) if self.odom else np.zeros(2)
        win = self.feed.due(pos, now)
        if win is not None:
            t = min(max(self.odom_t if self.odom_t >= 0 else self.map_t, 0.0), m.T_MAX_S)
            self.rt.publish(tp.MAP, m.MAP, map_body(self.feed.map_id, win, t))

    def count_oversize_maps(self) -> None:
        """Maps the map inbox refused for their size: counted like any refused sample."""
        n = self.map_inbox.oversize - self.map_oversize
        if n:
            self.map_oversize += n
            self.rt.count("rejected", n)
            self.rt.count("bad_cdr", n)
            self.rt.warn("map", "refused %d ROS map(s) over %d bytes", n, MAX_GRID_BYTES)

    def send_tracks(self, body: dict, t: float, now: float) -> None:
        rt, args = self.rt, self.args
        if self.odom is None or now - self.odom[1] > ODOM_MAX_AGE_S:
            rt.count("tracks_without_odom")  # no pairing: the MPC will stop the robot
            rt.publish(tp.TRACKS, m.TRACKS, body)
            return
        if args.goal:
            rt.publish(tp.GOAL, m.GOAL, bodies.goal_body(np.asarray(args.goal), args.goal_ttl))
        elif self.goal is not None and now < self.goal[2] - 0.05:
            # re-sent with every Tracks, valid until the ROS goal's own end
            ttl = min(self.goal[2] - now, self.cfg.goal_ttl_s)  # a stamp ahead of the clock
            rt.publish(tp.GOAL, m.GOAL, bodies.goal_body(np.asarray(self.goal[:2]), ttl))
        if self.route is not None and now < self.route[1] - 0.05:  # re-sent as the goal is
            ttl = min(self.route[1] - now, self.cfg.goal_ttl_s)
            rt.publish(tp.ROUTE, m.ROUTE, {"points": self.route[0], "ttl_s": ttl})
        rt.publish(tp.ODOM, m.ODOMETRY, bodies.odom_body(self.odom[0], t))
        seq = rt.publish(tp.TRACKS, m.TRACKS, body)
        if seq is not None:
            self.gate.tracks_sent(seq, t, now)
            rt.count("tracks")

    def run(self) -> int:
        rt = self.rt
        rt.bus.subscribe([*self.link.subscriptions(), self.cmd_key], rt.inbox)
        map_sub = self.link.map_subscription()
        if map_sub is not None:
            key, cache = map_sub
            if self.link.rmw:
                rt.bus.subscribe_history(key, self.map_inbox)
            else:
                rt.bus.subscribe([key], self.map_inbox)
            if cache is not None:
                rt.bus.query_into(cache, self.map_inbox)
        for token in self.link.tokens(rt.bus.zid()):
            rt.bus.declare_token(token)  # rmw_zenoh: `ros2 node list` / `topic list` see us
        rt.state = "running"
        rt.bus.announce()
        rt.log.info("ROS 2 over %s: %s -> tracks/odom/goal, cmd_vel -> %s (%s)",
                    self.cfg.transport, ", ".join(self.link.subscriptions()), self.link.cmd_key(),
                    self.cfg.cmd_type)  # fmt: skip
        while not rt.stop.is_set():
            rt.inbox.wait(min(0.05, self.gate.next_due(self.clock(time.monotonic()))))
            for r in [*rt.inbox.pop_all(), *self.map_inbox.pop_all()]:
                try:
                    self.on_command(r) if r.key == self.cmd_key else self.on_robot_data(r)
                except Exception as exc:  # never die on input; the base still gets its zeros
                    rt.step_failed("ros2 bridge", exc)
            self.release_held()  # use_sim_time: a people message whose wait is over
            if self.gate.zero_due(self.clock(time.monotonic())):
                self.twist(0.0, 0.0)
                rt.count("zero_twists")
            raw = self.intake.due(time.monotonic())
            if raw is not None and self.link.map is not None:
                self.guarded(self.link.map.fq, self.convert_map, raw)
            try:
                self.count_oversize_maps()
                self.send_map(time.monotonic())
            except Exception as exc:  # never die on a map: the base still gets its commands
                rt.step_failed("ros2 bridge map", exc)
            rt.beat()
        self.twist(0.0, 0.0)  # leaving: the base must not keep the last command
        return 0


def main(args: argparse.Namespace) -> int:
    load_params(args)  # a bad --params file fails here, before Zenoh
    rt = Runtime(NAME, args)
    try:
        return Bridge(rt, args).run()
    finally:
        rt.close()


def parser() -> argparse.ArgumentParser:
    p = add_common_args(argparse.ArgumentParser(prog="python -m services.ros2_bridge", description=__doc__,
                                                formatter_class=argparse.RawDescriptionHelpFormatter))  # fmt: skip
    add_params_arg(p)  # [ros2]: transport, topics, types, frames; [robot]: the gate's limits
    p.add_argument(
        "--goal",
        type=float,
        nargs=2,
        metavar=("X", "Y"),
        help="navigation goal (odom frame); without it, goals come from the [ros2] goal_topic",
    )
    p.add_argument("--goal-ttl", type=float, default=2.0,
                   help="with --goal: how long each published goal stays valid, s (it is re-sent "
                        "with every Tracks)")  # fmt: skip
    return p


if __name__ == "__main__":
    run_main(NAME, parser(), main)
