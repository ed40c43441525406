"""The simulator as the robot's source: Tracks, Odometry and Goal on the bus, cmd_vel consumed.

The scenario says what is simulated: a name or a .toml (the simulated crowd), or an ETH/UCY
`.txt` of recorded people replayed around the simulated robot (`--scenario path/to/scene.txt`).
It also publishes the simulator's truth and episode events, and writes the episode records
and metrics (`--results`). A real robot's source is the ros2_bridge service; a recording is
republished by `ohsn replay FILE.rrd`. With `--ros2-robot` the simulator plays a ROS 2 robot
on rmw_zenoh for the ROS 2 bridge (`ohsn up ros2-sim`: services/sim_source/ros2_robot.py).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

from ohsn_common.errors import OhsnError, short_reason
from ohsn_common.params import add_params_arg, load_params
from ohsn_common.sim.config import Scenario
from ohsn_common.sim.metrics import EpisodeRecord, summarize
from ohsn_common.sim.scenarios import DEFAULT_SCENARIO, load_scenario
from services.common import Runtime, add_common_args, run_main
from services.sim_source.core import SimSource
from services.sim_source.loop import SimLoop
from services.sim_source.ros2_robot import RosRobot, check_config

NAME = "sim_source"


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
    simulator continues after them instead of overwriting them)."""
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


def run(rt: Runtime, args: argparse.Namespace, sc: Scenario, ros: RosRobot | None = None) -> int:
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
    loop = SimLoop(rt, src, args.robot_id, args.clock == "lockstep", sc.dt, ros)  # subscribes
    rt.bus.announce()
    wait_for_peers(rt, args.wait_for.split(",") if args.wait_for else [], args.startup_wait)
    rt.state = "running"
    rt.log.info("%s episodes of %s, seed %d, %s clock%s", "endless" if args.forever else episodes,
                sc.name, args.seed, args.clock,
                f", as a ROS 2 robot (commands on {ros.cmd_key})" if ros else "")  # fmt: skip

    def results() -> None:
        write_results(args.results, src, loop.stats(args.clock))

    loop.run(on_episode=results)
    results()
    time.sleep(0.2)  # let the last messages (episode done) leave before the session closes
    return 0


def main(args: argparse.Namespace) -> int:
    sc = load_scenario(args.scenario, args.frame_period)  # a bad scenario fails here, before Zenoh
    ros = None
    if args.ros2_robot:
        cfg = load_params(args).ros2
        check_config(cfg, sc)
        ros = RosRobot(cfg)
    rt = Runtime(NAME, args)
    try:
        return run(rt, args, sc, ros)
    finally:
        rt.close()


def parser() -> argparse.ArgumentParser:
    p = add_common_args(argparse.ArgumentParser(prog="python -m services.sim_source", description=__doc__,
                                                formatter_class=argparse.RawDescriptionHelpFormatter))  # fmt: skip
    p.add_argument("--clock", choices=["lockstep", "realtime"], default="lockstep")
    p.add_argument(
        "--scenario", default=DEFAULT_SCENARIO, help="a name, a .toml or an ETH/UCY .txt"
    )
    p.add_argument(
        "--frame-period", type=float, help="ETH/UCY .txt: seconds per frame id of the file"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--first", type=int, default=0, help="index of the first episode")
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--forever", action="store_true", help="keep serving episodes")
    p.add_argument("--results", type=Path,
                   help="write episode records and metrics here (JSON); if it exists, continue "
                        "after the episodes it holds")  # fmt: skip
    p.add_argument("--goal-ttl", type=float, default=2.0,
                   help="how long each published goal stays valid, s (it is re-sent every "
                        "cycle)")  # fmt: skip
    p.add_argument(
        "--wait-for", default="", help="comma list of services to wait for before the first step"
    )
    p.add_argument("--startup-wait", type=float, default=60.0, help="longest wait for them, s")
    p.add_argument("--ros2-robot", action="store_true",
                   help="play a ROS 2 robot on rmw_zenoh as the --params file's [ros2] table says "
                        "(odometry, people, goal out; TwistStamped in), for the ROS 2 bridge")  # fmt: skip
    add_params_arg(p)  # with --ros2-robot: its [ros2] table
    return p


if __name__ == "__main__":
    run_main(NAME, parser(), main)
