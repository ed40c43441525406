"""The onboard MPC service: tracks + odometry + goal + coop + horizon -> cmd_vel + plan."""

from __future__ import annotations

import argparse
import dataclasses

from ohsn_common.errors import OhsnError
from ohsn_common.interfaces.fallback import FallbackConfig
from ohsn_common.mpc.config import MpcConfig
from ohsn_common.mpc.planner import Planner, make_planner
from ohsn_common.predict.registry import DEFAULT_PREDICTOR, PREDICTORS
from services.common import Runtime, add_common_args, run_main
from services.mpc.core import MpcNode
from services.mpc.loop import MpcLoop

NAME = "mpc"


def main(args: argparse.Namespace) -> int:
    rt = Runtime(NAME, args)
    mpc_cfg = MpcConfig()
    node = MpcNode(planner_of(args, mpc_cfg), mpc_cfg.h_default, FallbackConfig())
    loop = MpcLoop(rt, node, args.robot_id, args.lockstep)  # subscribes
    rt.log.info("solver patterns ready in %.2f s", node.mpc.warm_up())
    rt.state = "running"
    rt.bus.announce()
    rt.log.info("ready (%s)", "lockstep" if args.lockstep else "realtime")
    loop.run()
    rt.close()
    return 0


def planner_of(args: argparse.Namespace, cfg: MpcConfig) -> Planner:
    """The Stage III of the in-process methods: the same predictor and foresight by default."""
    from ohsn_common.sim.config import Scenario

    if args.predictor == "future":
        raise OhsnError("--predictor future needs the simulator's truth; use it in `ohsn bench`")
    sc = Scenario()  # the protocol's robot, crowd model and time step
    sc = dataclasses.replace(sc, humans=dataclasses.replace(sc.humans, radius=args.human_radius))
    return make_planner(sc, args.predictor, not args.no_foresight, cfg)


def parser() -> argparse.ArgumentParser:
    p = add_common_args(argparse.ArgumentParser(prog="python -m services.mpc", description=__doc__))
    p.add_argument("--lockstep", action="store_true", help="pair inputs by Tracks seq (simulation)")
    p.add_argument("--human-radius", type=float, default=0.3)
    p.add_argument(
        "--predictor",
        default=DEFAULT_PREDICTOR,
        choices=[x for x in PREDICTORS if x != "future"],
        help="how people are predicted (default: as the in-process methods)",
    )
    p.add_argument(
        "--no-foresight", action="store_true", help="no search: the paper's MPC with --predictor cv"
    )
    return p


if __name__ == "__main__":
    run_main(NAME, parser(), main)
