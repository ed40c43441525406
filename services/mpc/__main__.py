"""The onboard MPC service: tracks + odometry + goal + coop + horizon -> cmd_vel + plan."""

from __future__ import annotations

import argparse

from ohsn_common.errors import OhsnError
from ohsn_common.mpc.planner import Planner, make_planner
from ohsn_common.params import ServiceParams, add_params_arg, load_params
from ohsn_common.predict.registry import DEFAULT_PREDICTOR, PREDICTORS
from services.common import Runtime, add_common_args, run_main
from services.mpc.core import MpcNode
from services.mpc.loop import MpcLoop

NAME = "mpc"


def main(args: argparse.Namespace) -> int:
    params = load_params(args)  # a bad file fails here, before Zenoh
    rt = Runtime(NAME, args)
    node = MpcNode(planner_of(args, params), params.mpc.h_default, params.fallback, params.tracking)
    loop = MpcLoop(rt, node, args.robot_id, args.lockstep, not args.no_rehearsal)  # subscribes
    rt.log.info("solver and planner warmed up in %.2f s", node.planner.warm_up())
    rt.state = "running"
    rt.bus.announce()
    rt.log.info("ready (%s)", "lockstep" if args.lockstep else "realtime")
    loop.run()
    rt.close()
    return 0


def planner_of(args: argparse.Namespace, params: ServiceParams) -> Planner:
    """The Stage III of the in-process methods: the same predictor and foresight by default,
    and the same field of view (the track filter's: a robot's [tracking], or the simulated
    sensor's), which decides whether the robot may back up."""
    if args.predictor == "future":
        raise OhsnError("--predictor future needs the simulator's truth; use it in `ohsn bench`")
    return make_planner(params.world(), args.predictor, not args.no_foresight, params.mpc,
                        fov_deg=params.tracking.fov_deg)  # fmt: skip


def parser() -> argparse.ArgumentParser:
    p = add_common_args(argparse.ArgumentParser(prog="python -m services.mpc", description=__doc__))
    p.add_argument("--lockstep", action="store_true", help="pair inputs by Tracks seq (simulation)")
    add_params_arg(p)  # the robot, people model, MPC weights and fallbacks
    p.add_argument(
        "--predictor",
        default=DEFAULT_PREDICTOR,
        choices=[x for x in PREDICTORS if x != "future"],
        help="how people are predicted (default: as the in-process methods)",
    )
    p.add_argument(
        "--no-foresight", action="store_true", help="no search: the paper's MPC with --predictor cv"
    )
    p.add_argument(
        "--no-rehearsal",
        action="store_true",
        help="realtime: do not rehearse each step before its Tracks is due (services/mpc/"
        "rehearsal.py); the same commands, later",
    )
    return p


if __name__ == "__main__":
    run_main(NAME, parser(), main)
