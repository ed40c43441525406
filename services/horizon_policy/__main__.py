"""Stage II as a service: Tracks + Odometry + Goal + CoopProbs -> Horizon (workstation or robot)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common import wire
from ohsn_common.mpc.policy import FixedHorizon
from ohsn_common.sim.config import RobotConfig
from services.common import Runtime, add_common_args, run_main
from services.mpc.core import FallbackConfig
from services.pairing import TracksWithOdom

NAME = "horizon_policy"


def make_source(args: argparse.Namespace):
    if args.fixed:
        return FixedHorizon(args.fixed)
    from ohsn_common.horizon.infer import LearnedHorizon

    return LearnedHorizon(RobotConfig(), weights=args.weights)


def main(args: argparse.Namespace) -> int:
    torch.set_num_threads(1)
    source = make_source(args)
    rt = Runtime(NAME, args)
    pairs = TracksWithOdom(
        rt, args.robot_id, lockstep=args.lockstep, extra=(tp.GOAL, tp.COOP), on_reset=source.reset
    )
    coop_alive = {"coop_inference": True}
    rt.bus.watch_alive(coop_alive, lambda svc, alive: coop_alive.__setitem__(svc, alive))
    max_age = FallbackConfig().coop_max_age_s
    waiting: list = []
    rt.state = "running"
    rt.bus.announce()
    rt.log.info("ready (%s)", f"fixed h = {args.fixed}" if args.fixed else "learned policy")
    while not rt.stop.is_set():
        rt.inbox.wait(0.02)
        waiting.extend(pairs.ready())
        if not args.lockstep:
            waiting = waiting[-1:]
        now = time.monotonic()
        while waiting:
            tracks, odom = waiting[0]
            seq = tracks.header.seq
            answer = pairs.answers[tp.COOP.topic].get(seq)
            if args.lockstep:
                waited = now - pairs.latest_recv.get(tp.TRACKS.topic, now)
                if (
                    answer is None
                    and coop_alive["coop_inference"]
                    and waited < FallbackConfig().lockstep_wait_s
                ):
                    break  # the coop estimate for exactly this step is on its way
                coop = answer[0] if answer else None
            else:
                fresh = now - pairs.latest_recv.get(tp.COOP.topic, -1e9) <= max_age
                coop = (
                    pairs.latest.get(tp.COOP.topic)
                    if fresh and coop_alive["coop_inference"]
                    else None
                )
                if coop is None:
                    rt.counters["coop_stale"] += 1
            waiting.pop(0)
            goal = pairs.latest.get(tp.GOAL.topic)
            if goal is None:
                continue
            obs = wire.observation_of(tracks)
            p = wire.coop_for(obs, coop)
            h = source.horizon(wire.robot_of(odom), wire.goal_of(goal), obs, np.asarray(p))
            rt.bus.publish(tp.HORIZON, m.HORIZON, {"t": obs.t, "tracks_seq": seq, "h": int(h)})
            rt.counters["published"] += 1
        rt.beat(now)
    rt.close()
    return 0


def parser() -> argparse.ArgumentParser:
    p = add_common_args(
        argparse.ArgumentParser(prog="python -m services.horizon_policy", description=__doc__)
    )
    p.add_argument(
        "--weights", type=Path, help="horizon policy weights (default: the shipped ones)"
    )
    p.add_argument(
        "--fixed", type=int, help="publish this fixed horizon instead of the learned policy"
    )
    p.add_argument("--lockstep", action="store_true")
    return p


if __name__ == "__main__":
    run_main(NAME, parser(), main)
