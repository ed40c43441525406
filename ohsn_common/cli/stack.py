"""The deployed stack: `ohsn up`, `certs`, `goal`, `bench-stack`, `fuzz`, `replay`."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING

from ohsn_common.cli.common import note, positive_float, positive_int, print_json
from ohsn_common.errors import OhsnError

if TYPE_CHECKING:
    from ohsn_common.cli.common import Subparsers


def _goal_ttl(text: str) -> float:
    from ohsn_common.messages import GOAL_TTL_MAX_S

    v = positive_float(text)
    if not 0.05 <= v <= GOAL_TTL_MAX_S:
        raise argparse.ArgumentTypeError(
            f"a goal's ttl is 0.05 to {GOAL_TTL_MAX_S:g} s, got {text}"
        )
    return v


def cmd_up(args: argparse.Namespace) -> int:
    from ohsn_common.launch.launcher import up

    opts = {
        "robot_id": args.robot_id, "port": args.port, "connect": args.connect, "clock": args.clock,
        "episodes": args.episodes, "forever": args.forever, "scenario": args.scenario, "seed": args.seed,
        "first": args.first, "fixed_horizon": args.fixed_horizon, "secure": args.secure,
        "offboard_listen": args.offboard_listen, "frame_period": args.frame_period,
    }  # fmt: skip
    return up(args.profile, opts)


def cmd_bench_stack(args: argparse.Namespace) -> int:
    import statistics
    import tempfile

    from ohsn_common import security
    from ohsn_common.launch.launcher import bench_stack

    opts = {
        "robot_id": "bench", "port": args.port, "connect": None, "episodes": args.episodes, "forever": False,
        "scenario": args.scenario, "seed": args.seed, "first": None, "fixed_horizon": args.fixed_horizon,
        "clock": args.clock, "no_rehearsal": args.no_rehearsal,
    }  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="ohsn-bench-certs-") as tmp:
        secure = args.secure
        if secure == "generate" or args.compare:  # throwaway certificates, gone with the directory
            security.init_certs(Path(tmp), "bench", [])
            secure = tmp if secure in (None, "generate") else secure
        if not args.compare:
            res = bench_stack(opts | {"secure": secure if args.secure else None})
            _print_bench_stack(res, args)
            return 0
        # A shared machine's load drifts: alternate the two links, compare medians of medians.
        runs: dict[str, list[float]] = {"plain": [], "mtls": []}
        every = []
        for _ in range(args.compare):
            for link in runs:
                res = bench_stack(opts | {"secure": secure if link == "mtls" else None})
                if not args.json:
                    _print_bench_stack(res, args)
                every.append(res)
                runs[link].append(res["latency"]["p50_ms"])
    plain, mtls = (statistics.median(runs[k]) for k in ("plain", "mtls"))
    if args.json:
        print_json({"runs": every, "median_p50_ms": {"plain": plain, "mtls": mtls}})
    note(f"{args.compare} alternating runs ({args.clock}): median p50 plain text {plain:.2f} ms, "
          f"mTLS {mtls:.2f} ms, difference {mtls - plain:+.2f} ms")  # fmt: skip
    return 0


def _print_bench_stack(res: dict, args: argparse.Namespace) -> None:
    lat = res["latency"]
    if args.json:
        print_json(res)
        return
    link = (
        "mTLS, inference as workstation clients"
        if res["link"] == "mtls"
        else "plain text, loopback"
    )
    print(
        f"tracks -> cmd_vel over Zenoh ({link}), 4 processes, {args.clock}: p50 {lat['p50_ms']:.2f} ms, "
        f"p99 {lat['p99_ms']:.2f} ms, max {lat['max_ms']:.2f} ms; {lat['answered']} of "
        f"{lat['tracks_sent']} tracks answered (loss {100 * lat['loss']:.2f} %); "
        "targets p50 <= 3 ms, p99 <= 10 ms (docs/design.md §6)"
    )


def cmd_certs(args: argparse.Namespace) -> int:
    from ohsn_common import security

    written = security.init_certs(args.dir, args.robot_id, args.host, args.days, args.force)
    hosts = ", ".join(dict.fromkeys([*security.DEFAULT_HOSTS, *args.host]))
    print(f"wrote {len(written)} files to {args.dir}: a CA and certificates for robot "
          f"{args.robot_id!r}, valid {args.days} days; the robot's names: {hosts}")  # fmt: skip
    d, tls = args.dir, "--connect tls/ROBOT:7448"
    for role, use in (
        ("robot", f"ohsn up robot --secure {d}"),
        ("workstation", f"ohsn up workstation --secure {d} {tls}"),
        ("operator", f"ohsn goal X Y --secure {d} {tls}"),
        ("viewer", f"ohsn view --secure {d} {tls}"),
    ):
        print(f"  {role:<11}  copy ca.pem {role}.pem {role}.key  ->  {use}")
    print("  ca.key signs certificates: keep it off the robot and the workstation")
    return 0


def cmd_goal(args: argparse.Namespace) -> int:
    """The operator's goal: a client of the robot's router (with --secure: the operator's
    certificate, the only off-board identity the router accepts goals from)."""
    import time

    from ohsn_common import messages as m
    from ohsn_common import security
    from ohsn_common import topics as tp
    from ohsn_common.bus import Bus, zenoh_config
    from ohsn_common.launch.links import plan

    link = plan(False, True, None, {"connect": args.connect, "secure": args.secure, "port": 1})
    settings = None
    if args.secure:
        certs = security.CertDir(args.secure)
        settings = security.zenoh_settings(certs, "operator", args.robot_id, listener=False)
    bus = Bus("operator", args.robot_id, zenoh_config("workstation", [args.connect], [], settings))
    try:
        for i in range(args.count):  # a few times: a put before the route exists is lost
            bus.publish(tp.GOAL, m.GOAL, {"x": args.x, "y": args.y, "ttl_s": args.ttl})
            if i + 1 < args.count:
                time.sleep(1.0 / args.rate)
    finally:
        bus.close()
    print(f"sent goal ({args.x}, {args.y}) to robot {args.robot_id} {args.count} times via "
          f"{link.offboard}; it holds for {args.ttl:g} s")  # fmt: skip
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    import threading

    from ohsn_common.bus import Bus, zenoh_config
    from ohsn_common.replay import read_raw, replay

    topics = args.topics.split(",") if args.topics else None
    n_rows = len(read_raw(args.file, topics))  # a bad file fails here, with its reason
    conf = zenoh_config(args.zenoh, [args.connect] if args.connect else None)
    bus = Bus("replay", args.robot_id, conf)
    stop = threading.Event()
    try:
        print(
            f"replaying up to {n_rows} messages from {args.file} at {args.speed}x onto "
            f"ohsn/{args.robot_id}/..." + ("" if args.control else " (control topics left out)")
        )
        n = replay(args.file, bus, args.robot_id, topics, args.speed, stop, args.control)
    except KeyboardInterrupt:
        n = -1
    finally:
        bus.close()
    print(f"replayed {n if n >= 0 else 'part of the'} messages")
    return 0


def cmd_fuzz(args: argparse.Namespace) -> int:
    from ohsn_common import busy, fuzz

    if args.connect and not args.robot_id:
        raise OhsnError("--connect needs --robot-id (the stack to attach to)")
    if args.ros2:
        from ohsn_common.ros2 import fuzz as ros_fuzz

        if args.connect:
            raise OhsnError("--ros2 starts its own stack (the bridge on rmw_zenoh): drop --connect")
        with busy.BusyLoad(busy.default_count() if args.load < 0 else args.load):
            res = ros_fuzz.run({"count": args.count, "rate": args.rate, "seed": args.seed,
                                "settle_s": args.settle, "drain_s": args.drain})  # fmt: skip
        print(json.dumps(res, indent=2) if args.json else ros_fuzz.format_report(res), flush=True)
        return 0 if res["ok"] else 1
    opts = {"count": args.count, "rate": args.rate, "seed": args.seed, "settle_s": args.settle,
            "connect": args.connect, "robot_id": args.robot_id,
            "services": args.services.split(",") if args.services else None,
            "load": busy.default_count() if args.load < 0 else args.load,
            "drain_s": args.drain}  # fmt: skip
    res = fuzz.run(opts)
    print(json.dumps(res, indent=2) if args.json else fuzz.format_report(res), flush=True)
    return 0 if res["ok"] else 1


def add_up(sub: Subparsers) -> None:
    u = sub.add_parser(
        "up", help="start a deploy profile's services (local: the whole stack + simulator)"
    )
    u.add_argument("profile", help="local | robot | workstation | path/to/profile.toml")
    u.add_argument("--robot-id", default="robot1")
    u.add_argument("--port", type=int, default=7447, help="the local router's port")
    u.add_argument("--connect", help="Zenoh endpoint of a remote router (workstation -> robot)")
    u.add_argument("--clock", choices=["lockstep", "realtime"], help="override the profile's clock")
    u.add_argument("--episodes", type=positive_int, default=3)
    u.add_argument("--forever", action="store_true", help="keep serving episodes until Ctrl-C")
    u.add_argument("--scenario")
    u.add_argument("--frame-period", type=positive_float, metavar="S", help="for a .txt scenario")
    u.add_argument("--seed", type=int)
    u.add_argument("--first", type=int, help="index of the first episode")
    u.add_argument("--fixed-horizon", type=int, help="run the horizon service with a fixed horizon")
    u.add_argument(
        "--secure",
        type=Path,
        metavar="DIR",
        help="mTLS + ACL with the certificates of `ohsn certs init`",
    )
    u.add_argument(
        "--offboard-listen",
        metavar="ENDPOINT",
        help="with --secure: the router's mTLS endpoint (default: the profile's, tls/0.0.0.0:7448)",
    )
    u.set_defaults(func=cmd_up)


def add_certs(sub: Subparsers) -> None:
    c = sub.add_parser("certs", help="certificates for the authenticated off-board link")
    c.add_argument("action", choices=["init"])
    c.add_argument("dir", type=Path, help="where to write ca.pem, robot.pem, workstation.pem, ...")
    c.add_argument("--robot-id", required=True, help="the robot these certificates are for")
    c.add_argument(
        "--host",
        action="append",
        default=[],
        help="an address or DNS name the workstation dials the robot by (repeatable)",
    )
    c.add_argument("--days", type=positive_int, default=825, help="validity")
    c.add_argument("--force", action="store_true", help="overwrite certificates in DIR")
    c.set_defaults(func=cmd_certs)


def add_goal(sub: Subparsers) -> None:
    g = sub.add_parser("goal", help="send a navigation goal as the operator")
    g.add_argument("x", type=float)
    g.add_argument("y", type=float)
    g.add_argument("--robot-id", default="robot1")
    g.add_argument(
        "--connect", default="tcp/127.0.0.1:7447", help="the robot's router (tls/ROBOT:7448)"
    )
    g.add_argument("--secure", type=Path, metavar="DIR", help="the operator's certificates")
    g.add_argument("--count", type=positive_int, default=4, help="how many times to send it")
    g.add_argument("--rate", type=float, default=2.0, help="sends per second")
    g.add_argument(
        "--ttl",
        type=_goal_ttl,
        default=300.0,
        metavar="S",
        help="seconds the goal stays valid after it is sent (the robot stops when it expires; "
        "at most 600)",
    )
    g.set_defaults(func=cmd_goal)


def add_bench_stack(sub: Subparsers) -> None:
    bs = sub.add_parser(
        "bench-stack", help="tracks -> cmd_vel latency across the service processes"
    )
    bs.add_argument("--episodes", type=positive_int, default=4)
    bs.add_argument("--scenario", default="high")
    bs.add_argument("--seed", type=int, default=0)
    bs.add_argument("--port", type=int, default=7457)
    bs.add_argument("--fixed-horizon", type=int, help="fixed horizon instead of the learned policy")
    bs.add_argument(
        "--no-rehearsal",
        action="store_true",
        help="the MPC does not rehearse its steps (to measure what rehearsing gains)",
    )
    bs.add_argument(
        "--clock",
        choices=["realtime", "lockstep"],
        default="realtime",
        help="lockstep: each command waits for the stage outputs of its own Tracks message",
    )
    bs.add_argument(
        "--secure",
        nargs="?",
        const="generate",
        metavar="DIR",
        help="inference as workstation clients over mTLS + ACL (no DIR: throwaway certificates)",
    )
    bs.add_argument(
        "--compare",
        type=positive_int,
        metavar="N",
        help="N rounds alternating plain text and mTLS; prints both medians",
    )
    bs.add_argument("--json", action="store_true")
    bs.set_defaults(func=cmd_bench_stack)


def add_fuzz(sub: Subparsers) -> None:
    fz = sub.add_parser(
        "fuzz", help="hostile traffic on every subscribed key; crashes, counts, RSS, command rate"
    )
    fz.add_argument("--count", type=positive_int, default=1000, help="hostile messages per key")
    fz.add_argument(
        "--rate", type=positive_float, default=4000.0, help="messages per second, all keys"
    )
    fz.add_argument("--seed", type=int, default=0)
    fz.add_argument(
        "--settle", type=float, default=10.0, help="s of normal running before the flood"
    )
    fz.add_argument("--robot-id", help="attach to this robot id (with --connect) instead of "
                    "starting `ohsn up local --clock realtime`")  # fmt: skip
    fz.add_argument("--connect", help="Zenoh endpoint of the stack to attach to")
    fz.add_argument("--services", help="attach: the services expected (default: all six)")
    fz.add_argument("--load", type=positive_int, nargs="?", const=-1, default=0, metavar="N",
                    help="N busy processes beside the stack for the whole run, a slow host "
                    "(--load alone: one per core)")  # fmt: skip
    fz.add_argument("--drain", type=positive_float, default=60.0, metavar="S",
                    help="s the services get to empty their inboxes after the flood before the "
                    "counts are checked (past it, the backlog is reported)")  # fmt: skip
    fz.add_argument("--ros2", action="store_true", help="flood the ROS 2 side instead: a stack "
                    "with the bridge on rmw_zenoh driving a stand-in ROS robot; --count hostile "
                    "samples in all (no attachment, bad attachment, wrong type hash, garbage, "
                    "truncated CDR, wrong frame)")  # fmt: skip
    fz.add_argument("--json", action="store_true", help="the report as JSON on stdout")
    fz.set_defaults(func=cmd_fuzz)


def add_replay(sub: Subparsers) -> None:
    rp = sub.add_parser("replay", help="republish a recording's payloads onto Zenoh")
    rp.add_argument("file", type=Path)
    rp.add_argument("--speed", type=float, default=1.0)
    rp.add_argument("--topics", help="comma list, e.g. perception/tracks,state/odom (default: all)")
    rp.add_argument("--robot-id", default="robot1")
    rp.add_argument("--zenoh", default="local")
    rp.add_argument("--connect", help="Zenoh endpoint (default: the local router)")
    rp.add_argument(
        "--control",
        action="store_true",
        help="also republish control/cmd_vel, goal and mpc/plan (refused while an MPC is alive "
        "on the robot id; recorded goals have expired and move nothing)",
    )
    rp.set_defaults(func=cmd_replay)
