"""Stage II as a service: Tracks + Odometry + Goal + CoopProbs -> Horizon (workstation or robot)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from ohsn_common import bodies
from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.errors import OhsnError
from ohsn_common.mpc.policy import FixedHorizon
from ohsn_common.params import ServiceParams, add_params_arg, load_params
from ohsn_common.state import Observation
from services.common import Runtime, add_common_args, run_main
from services.pairing import Peers, Steps, TracksWithOdom
from services.track_filter import FilteredTracks

NAME = "horizon_policy"
COOP_PEER = "coop_inference"


def make_source(args: argparse.Namespace, params: ServiceParams | None = None):
    params = params or ServiceParams()
    if args.fixed is not None:
        if not 1 <= args.fixed <= params.mpc.h_max:
            raise OhsnError(f"--fixed must be a horizon in 1..{params.mpc.h_max}")
        return FixedHorizon(args.fixed)
    from ohsn_common.horizon.infer import LearnedHorizon

    return LearnedHorizon(params.robot, weights=args.weights)


def horizon_for(source, obs: Observation, odom: m.Message, goal, coop, h_default: int) -> int:
    """The horizon for one step; without a valid goal, the default (the MPC stops anyway, but in
    lockstep it waits for an answer)."""
    if goal is None:
        return h_default
    p = bodies.coop_for(obs, coop)
    return int(source.horizon(bodies.robot_of(odom), bodies.goal_of(goal), obs, np.asarray(p)))


def main(args: argparse.Namespace) -> int:
    torch.set_num_threads(1)
    params = load_params(args)
    source = make_source(args, params)
    rt = Runtime(NAME, args)
    peers = Peers([COOP_PEER])
    tracks_filter = FilteredTracks(params.tracking)

    def reset() -> None:
        source.reset()
        tracks_filter.reset()

    pairs = TracksWithOdom(rt, args.robot_id, args.lockstep, (tp.GOAL, tp.COOP),
                           on_reset=reset, peers=peers)  # fmt: skip
    steps = Steps(rt, pairs, ((tp.COOP, COOP_PEER),), peers)
    max_age = params.fallback.coop_max_age_s
    h_default = params.mpc.h_default

    def serve(now: float) -> None:
        for step in steps.due(now):
            tracks, (answer,) = step.tracks, step.answers
            if not args.lockstep:
                if answer is not None and (
                    now - answer.t_recv > max_age or not peers.ok(COOP_PEER, now)
                ):
                    answer = None
                if answer is None:
                    rt.count("coop_stale")
            coop = answer.msg if answer else None
            try:
                obs = tracks_filter.of(tracks, step.odom)
                tracks_filter.count_into(rt)
                h = horizon_for(source, obs, step.odom, pairs.goal_at(now), coop, h_default)
            except Exception as exc:  # a bug met by some input: the default horizon, keep serving
                rt.step_failed("horizon step", exc)
                h = h_default
            body = {"t": tracks["t"], "tracks_seq": tracks.header.seq, "h": h}
            rt.publish(tp.HORIZON, m.HORIZON, body, body | {"h": h_default})
            rt.count("published")

    rt.state = "running"
    rt.bus.announce()
    rt.log.info("ready (%s)", f"fixed h = {args.fixed}" if args.fixed else "learned policy")
    while not rt.stop.is_set():
        rt.inbox.wait(0.02)
        now = rt.clock()
        try:
            serve(now)
        except Exception as exc:  # never die on input
            rt.step_failed("horizon loop", exc)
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
    add_params_arg(p)  # the robot (the policy's observation), horizons, fallbacks
    return p


if __name__ == "__main__":
    run_main(NAME, parser(), main)
