"""Stage I as a service: Tracks + Odometry -> CoopProbs (can run off-board, on a workstation)."""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common import wire
from ohsn_common.coop.infer import CoopEstimator
from services.common import Runtime, add_common_args, run_main
from services.pairing import TracksWithOdom

NAME = "coop_inference"


def main(args: argparse.Namespace) -> int:
    torch.set_num_threads(1)  # deterministic, and the MPC shares this machine in `local`
    estimator = CoopEstimator(weights=args.weights)  # fails here, with the fix, if weights are bad
    rt = Runtime(NAME, args)
    rid = args.robot_id
    pairs = TracksWithOdom(rt, rid, lockstep=args.lockstep, on_reset=estimator.reset)
    rt.state = "running"
    rt.bus.announce()
    rt.log.info("ready")
    while not rt.stop.is_set():
        rt.inbox.wait(0.05)
        for tracks, odom in pairs.ready():
            obs = wire.observation_of(tracks)
            p = estimator.step(wire.robot_of(odom), obs)
            body = {"t": obs.t, "tracks_seq": tracks.header.seq, "ids": obs.ids, "p": p}
            rt.bus.publish(tp.COOP, m.COOP_PROBS, body)
            rt.counters["published"] += 1
        rt.beat()
    rt.close()
    return 0


def parser() -> argparse.ArgumentParser:
    p = add_common_args(
        argparse.ArgumentParser(prog="python -m services.coop_inference", description=__doc__)
    )
    p.add_argument("--weights", type=Path, help="Stage I weights (default: the shipped ones)")
    p.add_argument("--lockstep", action="store_true", help="answer every Tracks message, in order")
    return p


if __name__ == "__main__":
    run_main(NAME, parser(), main)
