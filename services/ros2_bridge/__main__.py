"""A real robot as the source, through zenoh-bridge-ros2dds (no ROS install needed).

People (`people_msgs/msg/People`, or `geometry_msgs/msg/PoseArray` with `--ros2-poses`) and
`nav_msgs/msg/Odometry` from the bridge's keys become Tracks with their Odometry (and the
`--goal`, if given); the MPC's cmd_vel goes back as `geometry_msgs/msg/Twist`, only when it
answers a Tracks this bridge sent lately, clamped, and zero when no fresh command came.
"""

from __future__ import annotations

import argparse
import time

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common import wire
from ohsn_common.state import RobotState
from services.common import Runtime, add_common_args, run_main
from services.ros2_bridge.core import ODOM_MAX_AGE_S, CmdGate, Ros2Adapter

NAME = "ros2_bridge"


def bridge(rt: Runtime, args: argparse.Namespace) -> int:
    """Bridge keys in, OHSN keys out; cmd_vel back to the bridge as Twist."""
    ad = Ros2Adapter()
    gate = CmdGate()
    people_key = args.ros2_poses or args.ros2_people
    cmd_key = tp.key(args.robot_id, tp.CMD_VEL)
    rt.bus.subscribe([people_key, args.ros2_odom, cmd_key], rt.inbox)
    odom: tuple[RobotState, float] | None = None  # (state, arrival time)
    rt.state = "running"
    rt.bus.announce()
    rt.log.info(
        "bridging %s + %s -> tracks/odom, cmd_vel -> %s", people_key, args.ros2_odom, args.ros2_cmd
    )

    def twist(v: float, w: float) -> None:
        rt.bus.put_raw(args.ros2_cmd, ad.twist(v, w))

    def handle(r) -> None:
        nonlocal odom
        if r.key == cmd_key:
            cmd = rt.decode(r, m.VELOCITY_CMD)
            out = gate.command(cmd, r.t_recv) if cmd is not None else None
            if cmd is not None and out is None:
                rt.count("out_of_window")  # stale, or not an answer to our own tracks
            if out is not None:
                twist(out[0], out[1])
                rt.count("twists")
                if out[2]:
                    rt.count("clamped")
            return
        try:
            if r.key == args.ros2_odom:
                odom = (ad.odometry(r.payload)[0], r.t_recv)
                return
            obs = ad.poses(r.payload) if args.ros2_poses else ad.people(r.payload)
        except Exception as exc:  # a bad CDR payload from the robot: count it, keep serving
            rt.count("rejected")
            rt.warn("cdr", "undecodable ROS 2 message on %s: %s", r.key, str(exc)[:120])
            return
        body = wire.tracks_body(obs)
        if odom is None or time.monotonic() - odom[1] > ODOM_MAX_AGE_S:
            rt.count("tracks_without_odom")  # no pairing: the MPC will stop the robot
            rt.publish(tp.TRACKS, m.TRACKS, body)
            return
        if args.goal:
            rt.publish(
                tp.GOAL, m.GOAL, {"x": args.goal[0], "y": args.goal[1], "ttl_s": args.goal_ttl}
            )
        rt.publish(tp.ODOM, m.ODOMETRY, wire.odom_body(odom[0], obs.t))
        seq = rt.publish(tp.TRACKS, m.TRACKS, body)
        if seq is not None:
            gate.tracks_sent(seq, obs.t, time.monotonic())
            rt.count("tracks")

    while not rt.stop.is_set():
        rt.inbox.wait(min(0.05, gate.next_due(time.monotonic())))
        for r in rt.inbox.pop_all():
            try:
                handle(r)
            except Exception as exc:  # never die on input; the base still gets its zeros
                rt.step_failed("ros2 bridge", exc)
        if gate.zero_due(time.monotonic()):
            twist(0.0, 0.0)
            rt.count("zero_twists")
        rt.beat()
    twist(0.0, 0.0)  # leaving: the base must not keep the last command
    return 0


def main(args: argparse.Namespace) -> int:
    rt = Runtime(NAME, args)
    try:
        return bridge(rt, args)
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
