"""The perception service: one swappable source publishes Tracks (+ Odometry, Goal) on the bus.

Sources (by configuration, not code):
  sim      the simulated world; consumes cmd_vel; publishes truth and episode events too
  dataset  the same world with ETH/UCY people replayed (`--scenario path/to/scene.txt`)
  replay   the perception topics of an .rrd recording, in recorded order and timing
  ros2     a real robot through zenoh-bridge-ros2dds (people, odometry in; Twist out)
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common import wire
from ohsn_common.errors import OhsnError
from ohsn_common.sim.metrics import summarize
from ohsn_common.sim.scenarios import load_scenario
from ohsn_common.state import Command
from services.common import Runtime, add_common_args, run_main
from services.perception.sim_source import Out, SimSource

NAME = "perception"
CMD_TIMEOUT_S = 5.0  # lockstep: a command this late means the MPC is gone; the robot gets zero


def publish_all(rt: Runtime, outs: list[Out]) -> int:
    """Publish in order; the seq of the Tracks message (-1 if none)."""
    seq = -1
    for o in outs:
        s = rt.bus.publish(o.topic, o.schema, o.body)
        if o.topic is tp.TRACKS:
            seq = s
    return seq


def write_results(path: Path | None, src: SimSource, extra: dict[str, Any]) -> None:
    if path is None or not src.records:
        return
    res = {
        "summary": summarize(src.records),
        "episodes": [r.to_dict() for r in src.records],
        **extra,
    }
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(res, indent=2))
    os.replace(tmp, path)


def latency_stats(lat_ms: list[float], sent: int) -> dict[str, Any]:
    if not lat_ms:
        return {"tracks_sent": sent, "answered": 0}
    a = np.asarray(lat_ms)
    return {"tracks_sent": sent, "answered": int(a.size), "loss": 1 - a.size / max(sent, 1),
            "p50_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max())}  # fmt: skip


def wait_for_peers(rt: Runtime, services: list[str], timeout: float) -> None:
    """Lockstep loses a step if a stage is not listening yet: wait for their liveliness tokens."""
    alive: set[str] = set()
    rt.bus.watch_alive(services, lambda svc, up: alive.add(svc) if up else alive.discard(svc))
    deadline = time.monotonic() + timeout
    while not rt.stop.is_set() and not set(services) <= alive and time.monotonic() < deadline:
        time.sleep(0.05)
    missing = sorted(set(services) - alive)
    if missing:
        rt.log.warning("starting without %s (not alive after %.0f s)", ", ".join(missing), timeout)
    time.sleep(0.2)  # tokens come right after subscriptions; give the routes a moment


def run_sim(rt: Runtime, args: argparse.Namespace) -> int:
    sc = load_scenario(args.scenario, args.frame_period)
    src = SimSource(sc, args.seed, args.first, None if args.forever else args.episodes)
    cmd_key, plan_key = tp.key(args.robot_id, tp.CMD_VEL), tp.key(args.robot_id, tp.PLAN)
    rt.bus.subscribe([cmd_key, plan_key], rt.inbox)
    rt.bus.announce()
    lockstep = args.clock == "lockstep"
    wait_for_peers(rt, args.wait_for.split(",") if args.wait_for else [], args.startup_wait)
    rt.state = "running"
    rt.log.info("%s episodes of %s, seed %d, %s clock", "endless" if args.forever else args.episodes,
                sc.name, args.seed, args.clock)  # fmt: skip
    seq = publish_all(rt, src.begin())
    sent_at: dict[int, float] = {seq: time.monotonic()}
    latencies: list[float] = []
    answered: set[int] = set()
    plans: dict[int, m.Message] = {}
    cmds: dict[int, m.Message] = {}
    last_cmd: tuple[m.Message, float] | None = None
    next_tick = time.monotonic() + sc.dt
    while not rt.stop.is_set() and not src.finished:
        rt.inbox.wait(0.005 if lockstep else max(0.0, min(0.01, next_tick - time.monotonic())))
        for r in rt.inbox.pop_all():
            msg = rt.decode(r, m.VELOCITY_CMD if r.key == cmd_key else m.MPC_PLAN)
            if msg is None:
                continue
            k = msg["tracks_seq"]
            if r.key == plan_key:
                plans[k] = msg
                continue
            if k in sent_at and k not in answered:
                answered.add(k)
                latencies.append((r.t_recv - sent_at[k]) * 1e3)
            cmds.setdefault(k, msg)
            last_cmd = (msg, r.t_recv)
        now = time.monotonic()
        if lockstep:
            if seq not in cmds:
                if now - sent_at[seq] < CMD_TIMEOUT_S:
                    continue
                rt.counters["cmd_timeouts"] += 1
                rt.log.warning(
                    "no command for tracks %d within %.0f s: applying zero", seq, CMD_TIMEOUT_S
                )
                cmd = Command(0.0, 0.0)
            else:
                cmd = wire.cmd_of(cmds[seq])
                deadline = now + 0.05
                while (
                    seq not in plans and time.monotonic() < deadline
                ):  # the plan follows the command
                    rt.inbox.wait(0.005)
                    for r in rt.inbox.pop_all():
                        if r.key == plan_key and (p := rt.decode(r, m.MPC_PLAN)) is not None:
                            plans[p["tracks_seq"]] = p
        else:
            if now < next_tick:
                continue
            next_tick += sc.dt
            fresh = last_cmd is not None and now - last_cmd[1] <= 3 * sc.dt
            cmd = wire.cmd_of(last_cmd[0]) if fresh else Command(0.0, 0.0)
        plan = plans.get(seq)
        stats = (
            {"horizon": plan["h"], "solve_ms": plan["solve_ms"], "fallback": not plan["ok"]}
            if plan
            else {}
        )
        n_before = len(src.records)
        outs = src.step(cmd, stats)
        for k in [k for k in cmds if k <= seq]:
            cmds.pop(k, None)
            plans.pop(k, None)
        seq_new = publish_all(rt, outs)
        if seq_new >= 0:
            seq = seq_new
            sent_at[seq] = time.monotonic()
        if len(src.records) > n_before:
            r = src.records[-1]
            rt.log.info("episode %d: %s at %.2f s", r.index, r.outcome, r.time_s)
            write_results(
                args.results,
                src,
                {"latency": latency_stats(latencies, len(sent_at)), "clock": args.clock},
            )
        rt.beat(now)
    write_results(
        args.results, src, {"latency": latency_stats(latencies, len(sent_at)), "clock": args.clock}
    )
    time.sleep(0.2)  # let the last messages (episode done) leave before the session closes
    return 0


def run_replay(rt: Runtime, args: argparse.Namespace) -> int:
    from ohsn_common.recording import PERCEPTION_TOPICS, replay

    if args.recording is None:
        raise OhsnError("--source replay needs --recording FILE.rrd")
    topics = args.topics.split(",") if args.topics else list(PERCEPTION_TOPICS)
    rt.state = "running"
    rt.bus.announce()
    n = replay(args.recording, rt.bus, args.robot_id, topics, args.speed, rt.stop)
    rt.log.info("replayed %d messages from %s", n, args.recording)
    return 0


def run_ros2(rt: Runtime, args: argparse.Namespace) -> int:
    from services.perception.ros2 import run as run_ros2_bridge

    return run_ros2_bridge(rt, args)


def main(args: argparse.Namespace) -> int:
    if args.source == "dataset" and not args.scenario.endswith((".txt", ".toml")):
        raise OhsnError(
            "--source dataset needs --scenario path/to/scene.txt (ETH/UCY) or a recorded .toml"
        )
    if args.source in ("sim", "dataset"):
        load_scenario(args.scenario, args.frame_period)  # a bad scenario fails here, before Zenoh
    rt = Runtime(NAME, args)
    try:
        if args.source in ("sim", "dataset"):
            return run_sim(rt, args)
        if args.source == "replay":
            return run_replay(rt, args)
        return run_ros2(rt, args)
    finally:
        rt.close()


def parser() -> argparse.ArgumentParser:
    p = add_common_args(argparse.ArgumentParser(prog="python -m services.perception", description=__doc__,
                                                formatter_class=argparse.RawDescriptionHelpFormatter))  # fmt: skip
    p.add_argument("--source", choices=["sim", "dataset", "replay", "ros2"], default="sim")
    p.add_argument("--clock", choices=["lockstep", "realtime"], default="lockstep")
    p.add_argument("--scenario", default="mid", help="sim/dataset: a name, .toml or ETH/UCY .txt")
    p.add_argument(
        "--frame-period", type=float, help="dataset: seconds per frame id of a .txt file"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--first", type=int, default=0, help="index of the first episode")
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--forever", action="store_true", help="keep serving episodes")
    p.add_argument("--results", type=Path, help="write episode records and metrics here (JSON)")
    p.add_argument(
        "--wait-for", default="", help="comma list of services to wait for before the first step"
    )
    p.add_argument("--startup-wait", type=float, default=60.0, help="longest wait for them, s")
    p.add_argument("--recording", type=Path, help="replay: the .rrd file")
    p.add_argument("--topics", help="replay: comma list of topics (default: the perception topics)")
    p.add_argument(
        "--speed", type=float, default=1.0, help="replay: time scale (2 = twice as fast)"
    )
    p.add_argument("--ros2-people", default="people", help="ros2: bridge key of people_msgs/People")
    p.add_argument(
        "--ros2-poses", default="", help="ros2: bridge key of geometry_msgs/PoseArray (alternative)"
    )
    p.add_argument("--ros2-odom", default="odom", help="ros2: bridge key of nav_msgs/Odometry")
    p.add_argument(
        "--ros2-cmd", default="cmd_vel", help="ros2: bridge key for the geometry_msgs/Twist output"
    )
    p.add_argument(
        "--goal",
        type=float,
        nargs=2,
        metavar=("X", "Y"),
        help="ros2: navigation goal (world frame)",
    )
    return p


if __name__ == "__main__":
    run_main(NAME, parser(), main)
