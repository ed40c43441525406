"""A real robot as the source, through zenoh-bridge-ros2dds (no ROS install needed).

People (`people_msgs/msg/People`, or `geometry_msgs/msg/PoseArray` with `--ros2-poses`) and
`nav_msgs/msg/Odometry` from the bridge's keys become Tracks with their Odometry (and the
`--goal`, if given); the MPC's cmd_vel goes back as `geometry_msgs/msg/Twist`, only when it
answers a Tracks this bridge sent lately, clamped, and zero when no fresh command came.
"""

from __future__ import annotations

import argparse
import time

from ohsn_common import bodies
from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.state import RobotState
from services.common import Runtime, add_common_args, run_main
from services.ros2_bridge.core import ODOM_MAX_AGE_S, CmdGate, Ros2Adapter

NAME = "ros2_bridge"


class Bridge:
    """Bridge keys in, OHSN keys out; cmd_vel back to the bridge as Twist."""

    def __init__(self, rt: Runtime, args: argparse.Namespace) -> None:
        self.rt, self.args = rt, args
        self.ad = Ros2Adapter()
        self.gate = CmdGate()
        self.people_key = args.ros2_poses or args.ros2_people
        self.cmd_key = tp.key(args.robot_id, tp.CMD_VEL)
        self.odom: tuple[RobotState, float] | None = None  # (state, arrival time)

    def twist(self, v: float, w: float) -> None:
        self.rt.bus.put_raw(self.args.ros2_cmd, self.ad.twist(v, w))

    def on_command(self, r) -> None:
        """A VelocityCmd: forwarded (clamped) only if it answers one of our own recent Tracks."""
        rt = self.rt
        cmd = rt.decode(r, m.VELOCITY_CMD)
        out = self.gate.command(cmd, r.t_recv) if cmd is not None else None
        if cmd is not None and out is None:
            rt.count("out_of_window")  # stale, or not an answer to our own tracks
        if out is not None:
            self.twist(out[0], out[1])
            rt.count("twists")
            if out[2]:
                rt.count("clamped")

    def on_robot_data(self, r) -> None:
        """Odometry is kept; people become Tracks, sent with the odometry of the same instant."""
        rt, args = self.rt, self.args
        try:
            if r.key == args.ros2_odom:
                self.odom = (self.ad.odometry(r.payload)[0], r.t_recv)
                return
            obs = self.ad.poses(r.payload) if args.ros2_poses else self.ad.people(r.payload)
        except Exception as exc:  # a bad CDR payload from the robot: count it, keep serving
            rt.count("rejected")
            rt.warn("cdr", "undecodable ROS 2 message on %s: %s", r.key, str(exc)[:120])
            return
        body = bodies.tracks_body(obs)
        if self.odom is None or time.monotonic() - self.odom[1] > ODOM_MAX_AGE_S:
            rt.count("tracks_without_odom")  # no pairing: the MPC will stop the robot
            rt.publish(tp.TRACKS, m.TRACKS, body)
            return
        if args.goal:
            rt.publish(
                tp.GOAL, m.GOAL, {"x": args.goal[0], "y": args.goal[1], "ttl_s": args.goal_ttl}
            )
        rt.publish(tp.ODOM, m.ODOMETRY, bodies.odom_body(self.odom[0], obs.t))
        seq = rt.publish(tp.TRACKS, m.TRACKS, body)
        if seq is not None:
            self.gate.tracks_sent(seq, obs.t, time.monotonic())
            rt.count("tracks")

    def run(self) -> int:
        rt, args = self.rt, self.args
        rt.bus.subscribe([self.people_key, args.ros2_odom, self.cmd_key], rt.inbox)
        rt.state = "running"
        rt.bus.announce()
        rt.log.info("bridging %s + %s -> tracks/odom, cmd_vel -> %s", self.people_key,
                    args.ros2_odom, args.ros2_cmd)  # fmt: skip
        while not rt.stop.is_set():
            rt.inbox.wait(min(0.05, self.gate.next_due(time.monotonic())))
            for r in rt.inbox.pop_all():
                try:
                    self.on_command(r) if r.key == self.cmd_key else self.on_robot_data(r)
                except Exception as exc:  # never die on input; the base still gets its zeros
                    rt.step_failed("ros2 bridge", exc)
            if self.gate.zero_due(time.monotonic()):
                self.twist(0.0, 0.0)
                rt.count("zero_twists")
            rt.beat()
        self.twist(0.0, 0.0)  # leaving: the base must not keep the last command
        return 0


def main(args: argparse.Namespace) -> int:
    rt = Runtime(NAME, args)
    try:
        return Bridge(rt, args).run()
    finally:
        rt.close()


def parser() -> argparse.ArgumentParser:
    p = add_common_args(argparse.ArgumentParser(prog="python -m services.ros2_bridge", description=__doc__,
                                                formatter_class=argparse.RawDescriptionHelpFormatter))  # fmt: skip
    p.add_argument("--ros2-people", default="people", help="bridge key of people_msgs/People")
    p.add_argument(
        "--ros2-poses", default="", help="bridge key of geometry_msgs/PoseArray (alternative)"
    )
    p.add_argument("--ros2-odom", default="odom", help="bridge key of nav_msgs/Odometry")
    p.add_argument(
        "--ros2-cmd", default="cmd_vel", help="bridge key for the geometry_msgs/Twist output"
    )
    p.add_argument(
        "--goal", type=float, nargs=2, metavar=("X", "Y"), help="navigation goal (world frame)"
    )
    p.add_argument("--goal-ttl", type=float, default=2.0,
                   help="with --goal: how long each published goal stays valid, s (it is re-sent "
                        "with every Tracks)")  # fmt: skip
    return p


if __name__ == "__main__":
    run_main(NAME, parser(), main)
