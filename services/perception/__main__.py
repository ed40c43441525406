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
import math
import os
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common import wire
from ohsn_common.errors import OhsnError, short_reason
from ohsn_common.sim.metrics import EpisodeRecord, summarize
from ohsn_common.sim.scenarios import load_scenario
from ohsn_common.state import Command
from services.common import Runtime, add_common_args, run_main
from services.pairing import Peers
from services.perception.sim_source import Out, SimSource

NAME = "perception"
# Lockstep: with the MPC alive and no command for the current Tracks after this long, the message
# (or its answer) was lost: step with zero, so the run resumes within 1 s. While the MPC is down
# the simulation waits for it instead, and steps as soon as it is back.
LOCKSTEP_CMD_TIMEOUT_S = 0.75
SENT_WINDOW = 64  # the Tracks messages whose answers are still accepted
LATENCY_SAMPLES = 100_000  # the latency statistics cover the most recent steps


def publish_all(rt: Runtime, outs: list[Out]) -> tuple[int, float]:
    """Publish in order; the seq and t of the Tracks message ((-1, 0) if none went out)."""
    seq, t = -1, 0.0
    for o in outs:
        s = rt.publish(o.topic, o.schema, o.body)
        if o.topic is tp.TRACKS and s is not None:
            seq, t = s, o.body["t"]
    return seq, t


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


def resume_records(path: Path | None, scenario: str, seed: int) -> list[EpisodeRecord]:
    """The episodes an earlier run of this command already wrote to `path` (a restarted
    perception continues after them instead of overwriting them)."""
    if path is None or not path.exists():
        return []
    try:
        episodes = json.loads(path.read_text())["episodes"]
        records = [EpisodeRecord(**e) for e in episodes]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise OhsnError(f"{path}: exists but cannot be resumed ({short_reason(exc)}); "
                        "move it away or choose another --results") from None  # fmt: skip
    if any(r.scenario != scenario or r.seed != seed for r in records):
        raise OhsnError(f"{path} holds episodes of another scenario or seed; "
                        "move it away or choose another --results")  # fmt: skip
    return records


def latency_stats(lat_ms, sent: int) -> dict[str, Any]:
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


class Sent:
    """The Tracks messages this source sent recently: only commands and plans answering one of
    them (same seq and t) are accepted; anything else is out of window, however well-formed."""

    def __init__(self) -> None:
        self.rows: dict[int, tuple[float, float]] = {}  # seq -> (t, monotonic time sent)
        self.count = 0

    def add(self, seq: int, t: float, now: float) -> None:
        self.rows[seq] = (t, now)
        self.count += 1
        while len(self.rows) > SENT_WINDOW:
            del self.rows[next(iter(self.rows))]

    def answers(self, msg: m.Message) -> bool:
        row = self.rows.get(msg["tracks_seq"])
        return row is not None and row[0] == msg["t"]


def run_sim(rt: Runtime, args: argparse.Namespace) -> int:
    sc = load_scenario(args.scenario, args.frame_period)
    done = resume_records(args.results, sc.name, args.seed)
    first, episodes = args.first, (None if args.forever else args.episodes)
    if done:
        first = done[-1].index + 1
        episodes = None if episodes is None else max(0, args.first + episodes - first)
        rt.log.info("resuming %s: %d episodes done, next is #%d", args.results, len(done), first)
    src = SimSource(sc, args.seed, first, episodes, goal_ttl_s=args.goal_ttl)
    src.records = done
    if src.finished:
        return 0
    cmd_key, plan_key = tp.key(args.robot_id, tp.CMD_VEL), tp.key(args.robot_id, tp.PLAN)
    rt.bus.subscribe([cmd_key, plan_key], rt.inbox)
    mpc = Peers(["mpc"])
    rt.bus.watch_alive(mpc.alive, mpc.on_alive)
    rt.bus.announce()
    lockstep = args.clock == "lockstep"
    wait_for_peers(rt, args.wait_for.split(",") if args.wait_for else [], args.startup_wait)
    rt.state = "running"
    rt.log.info("%s episodes of %s, seed %d, %s clock", "endless" if args.forever else episodes,
                sc.name, args.seed, args.clock)  # fmt: skip
    sent = Sent()
    seq, t = publish_all(rt, src.begin())
    sent.add(seq, t, time.monotonic())
    latencies: deque[float] = deque(maxlen=LATENCY_SAMPLES)
    plans: dict[int, m.Message] = {}
    cmds: dict[int, m.Message] = {}
    last_cmd: tuple[m.Message, float] | None = None
    next_tick = time.monotonic() + sc.dt
    waiting_for_mpc = False

    def ingest(items) -> None:
        nonlocal last_cmd
        for r in items:
            msg = rt.decode(r, m.VELOCITY_CMD if r.key == cmd_key else m.MPC_PLAN)
            if msg is None:
                continue
            if not sent.answers(msg):
                rt.count("out_of_window")  # not an answer to anything this source sent lately
                continue
            k = msg["tracks_seq"]
            if r.key == plan_key:
                plans[k] = msg
                continue
            if k not in cmds:
                latencies.append((r.t_recv - sent.rows[k][1]) * 1e3)
                cmds[k] = msg
            last_cmd = (msg, r.t_recv)

    def results() -> None:
        stats = {"latency": latency_stats(latencies, sent.count), "clock": args.clock}
        write_results(args.results, src, stats)

    while not rt.stop.is_set() and not src.finished:
        rt.inbox.wait(0.005 if lockstep else max(0.0, min(0.01, next_tick - time.monotonic())))
        ingest(rt.inbox.pop_all())
        now = time.monotonic()
        rt.beat(now)
        if lockstep:
            if seq not in cmds:
                t_sent = sent.rows[seq][1]
                down = mpc.up_since["mpc"] < math.inf and not mpc.alive["mpc"]
                if down:  # the simulation waits for a dead MPC; the supervisor restarts it
                    if not waiting_for_mpc:
                        rt.log.warning("mpc is down: the simulation waits for it")
                    waiting_for_mpc = True
                    continue
                back = mpc.up_since["mpc"] > t_sent  # it (re)started after this Tracks went out
                if not back and now - t_sent < LOCKSTEP_CMD_TIMEOUT_S:
                    continue
                rt.count("cmd_timeouts")
                rt.warn("cmd_timeout", "no command for tracks %d (%s): stepping with zero", seq,
                        "the mpc restarted" if back else f"{LOCKSTEP_CMD_TIMEOUT_S} s")  # fmt: skip
                waiting_for_mpc = False
                cmd = Command(0.0, 0.0)
            else:
                cmd = wire.cmd_of(cmds[seq])
                deadline = now + 0.05
                while seq not in plans and time.monotonic() < deadline:  # the plan follows
                    rt.inbox.wait(0.005)
                    ingest(rt.inbox.pop_all())
        else:
            if now < next_tick:
                continue
            next_tick += sc.dt
            fresh = last_cmd is not None and now - last_cmd[1] <= 3 * sc.dt
            cmd = wire.cmd_of(last_cmd[0]) if fresh and last_cmd else Command(0.0, 0.0)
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
        for k in [k for k in plans if k <= seq]:
            plans.pop(k, None)
        seq_new, t = publish_all(rt, outs)
        if seq_new >= 0:
            seq = seq_new
            sent.add(seq, t, time.monotonic())
        if len(src.records) > n_before:
            r = src.records[-1]
            rt.log.info("episode %d: %s at %.2f s", r.index, r.outcome, r.time_s)
            results()
    results()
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
    p.add_argument("--results", type=Path,
                   help="write episode records and metrics here (JSON); if it exists, continue "
                        "after the episodes it holds")  # fmt: skip
    p.add_argument("--goal-ttl", type=float, default=2.0,
                   help="sim, ros2: how long each published goal stays valid, s (it is re-sent "
                        "every cycle)")  # fmt: skip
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
