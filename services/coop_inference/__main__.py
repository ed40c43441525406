"""Stage I as a service: Tracks + Odometry -> CoopProbs (can run off-board, on a workstation)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from ohsn_common import bodies
from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.coop.infer import CoopEstimator
from ohsn_common.params import add_params_arg, load_params
from ohsn_common.tracking.config import TrackFilterConfig
from services.common import Runtime, add_common_args, run_main
from services.pairing import TracksWithOdom
from services.track_filter import FilteredTracks

NAME = "coop_inference"


def safe_probs(p, n: int) -> tuple[np.ndarray, bool]:
    """P(cooperative) fit for the wire: n finite values in [0, 1]. Anything else (a person a
    hundred km away makes the Transformer overflow) becomes 0 for everyone: non-cooperative is
    the conservative answer. Returns (probabilities, whether they had to be replaced)."""
    p = np.asarray(p, dtype=float)
    if p.shape != (n,) or not np.all(np.isfinite(p)):
        return np.zeros(n), True
    return np.clip(p, 0.0, 1.0), False


def main(args: argparse.Namespace) -> int:
    torch.set_num_threads(1)  # deterministic, and the MPC shares this machine in `local`
    params = load_params(args)  # a bad file fails here, before Zenoh
    estimator = CoopEstimator(weights=args.weights)  # fails here, with the fix, if weights are bad
    rt = Runtime(NAME, args)
    run_loop(rt, estimator, args.robot_id, args.lockstep, FilteredTracks(params.tracking))
    rt.close()
    return 0


def run_loop(
    rt: Runtime,
    estimator: CoopEstimator,
    robot_id: str,
    lockstep: bool,
    tracks_filter: FilteredTracks | None = None,
) -> None:
    """Answer Tracks + Odometry pairs with CoopProbs until `rt.stop` is set."""
    filtered = tracks_filter or FilteredTracks(TrackFilterConfig())

    def reset() -> None:
        estimator.reset()
        filtered.reset()

    pairs = TracksWithOdom(rt, robot_id, lockstep=lockstep, on_reset=reset)
    rt.state = "running"
    rt.bus.announce()  # subscribed (above) and warm (the estimator): peers may wait for us now
    up_since = rt.clock()
    rt.log.info("ready")

    def serve() -> None:
        for tracks, odom, arrived in pairs.ready():
            obs, robot = filtered.of(tracks, odom), bodies.robot_of(odom)
            filtered.count_into(rt)
            # Lockstep: Tracks that came before our token (a restart's backlog) only extend the
            # histories; no peer waits for those answers. (Realtime answers the newest pair:
            # the MPC takes the newest answer that is fresh enough.)
            try:
                if lockstep and arrived < up_since:
                    estimator.observe(robot, obs)
                    continue
                p = estimator.step(robot, obs)
            except Exception as exc:  # a bug met by some input: conservative answer, keep serving
                rt.step_failed("Stage I step", exc)
                p = np.zeros(len(obs))
            p, replaced = safe_probs(p, len(obs))
            if replaced:
                rt.count("nonfinite_outputs")
            body = {"t": obs.t, "tracks_seq": tracks.header.seq, "ids": obs.ids, "p": p}
            rt.publish(tp.COOP, m.COOP_PROBS, body, body | {"p": np.zeros(len(obs))})
            rt.count("published")

    while not rt.stop.is_set():
        rt.inbox.wait(0.05)
        try:
            serve()
        except Exception as exc:  # never die on input
            rt.step_failed("Stage I loop", exc)
        rt.beat(rt.clock())


def parser() -> argparse.ArgumentParser:
    p = add_common_args(
        argparse.ArgumentParser(prog="python -m services.coop_inference", description=__doc__)
    )
    p.add_argument("--weights", type=Path, help="Stage I weights (default: the shipped ones)")
    p.add_argument("--lockstep", action="store_true", help="answer every Tracks message, in order")
    add_params_arg(p)  # the track filter's [tracking]
    return p


if __name__ == "__main__":
    run_main(NAME, parser(), main)
