"""The onboard MPC service: tracks + odometry + goal + coop + horizon -> cmd_vel + plan."""

from __future__ import annotations

import argparse
import time

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.errors import OhsnError
from ohsn_common.mpc.planner import Planner, make_planner
from ohsn_common.params import ServiceParams, add_params_arg, load_params
from ohsn_common.predict.registry import DEFAULT_PREDICTOR, PREDICTORS
from services.common import Runtime, add_common_args, run_main
from services.mpc.core import Decision, MpcNode
from services.pairing import MAX_PENDING, TracksWithOdom, must_wait

NAME = "mpc"
ANSWERS = ((tp.COOP, "coop_inference"), (tp.HORIZON, "horizon_policy"))


def main(args: argparse.Namespace) -> int:
    params = load_params(args)  # a bad file fails here, before Zenoh
    rt = Runtime(NAME, args)
    node = MpcNode(planner_of(args, params), params.mpc.h_default, params.fallback)
    pairs = TracksWithOdom(rt, args.robot_id, args.lockstep, (tp.GOAL, tp.COOP, tp.HORIZON),
                           on_reset=node.planner.forget, peers=node.peers)  # fmt: skip
    waiting: list = []  # (tracks, odometry, arrival) not yet answered, oldest first
    last_pair: tuple[m.Message, m.Message, float] | None = None
    last_stop = 0.0
    last_mode = ""

    def send(d: Decision, seq: int) -> None:
        nonlocal last_mode
        if d.note:
            rt.count(d.note)
        safe = node.halt(d.cmd["t"], seq, "fallback", "brake")  # if d fails its own validation
        rt.publish(tp.CMD_VEL, m.VELOCITY_CMD, d.cmd, safe.cmd)
        rt.publish(tp.PLAN, m.MPC_PLAN, d.plan, safe.plan)
        if d.cmd["mode"] != last_mode:
            rt.log.info("mode %s -> %s", last_mode or "-", d.cmd["mode"])
            last_mode = d.cmd["mode"]

    rt.log.info("solver patterns ready in %.2f s", node.mpc.warm_up())
    rt.state = "running"
    rt.bus.announce()
    rt.log.info("ready (%s)", "lockstep" if args.lockstep else "realtime")

    def serve(now: float) -> None:
        nonlocal waiting, last_pair, last_stop
        new = list(pairs.ready())
        if new:
            last_pair = new[-1]
        waiting += new
        if not args.lockstep and len(waiting) > 1:
            rt.count("tracks_skipped", len(waiting) - 1)
            waiting = waiting[-1:]  # realtime: only the freshest tracks matter
        while len(waiting) > MAX_PENDING:  # lockstep, far behind (a replay faster than us)
            waiting.pop(0)
            rt.count("lockstep_gave_up")
        while waiting:
            tracks, odom, arrived = waiting[0]
            seq = tracks.header.seq
            tables = [(pairs.answers[t.topic], peer) for t, peer in ANSWERS]
            if args.lockstep:
                if any(
                    must_wait(tb, peer, node.peers, tracks, arrived, now) for tb, peer in tables
                ):
                    break  # the stage outputs answering this very Tracks message are on their way
                coop, hor = (tb.get(tracks) for tb, _ in tables)
                rt.count("lockstep_gave_up", (coop is None) + (hor is None))
            else:
                coop, hor = (tb.latest for tb, _ in tables)
            waiting.pop(0)
            try:
                d = node.decide(tracks, odom, pairs.goal_at(now), coop, hor, now, args.lockstep)
            except Exception as exc:  # a bug met by some input: brake, count, keep serving
                rt.step_failed("MPC step", exc)
                d = node.brake(tracks["t"], seq, odom)
            send(d, seq)
            rt.count("commands")
            if args.lockstep:
                for tb, _ in tables:
                    tb.drop_upto(seq)
        # Blind (no fresh tracks + odometry pair) and not merely waiting for a stage: stop, and
        # keep commanding zero every period. Not in lockstep: there the simulator waits for us.
        stale = node.inputs_stale(last_pair[2] if last_pair else None, now)
        blind = stale and bool(pairs.latest) and not waiting and not args.lockstep
        if blind and now - last_stop >= node.cfg.period_s:
            last_stop = now
            if last_mode != "stopped":
                rt.log.warning("tracks or odometry stale: stopping the robot")
            t, seq = (last_pair[0]["t"], last_pair[0].header.seq) if last_pair else (0.0, -1)
            send(node.stop(t, seq), seq)
            rt.count("stops")

    while not rt.stop.is_set():
        rt.inbox.wait(0.02)
        now = time.monotonic()
        try:
            serve(now)
        except Exception as exc:  # never die on input; the blind-stop rule still runs next time
            rt.step_failed("MPC loop", exc)
        rt.state = "running" if last_mode in ("", "nominal") else "degraded"
        rt.beat(now)
    rt.close()
    return 0


def planner_of(args: argparse.Namespace, params: ServiceParams) -> Planner:
    """The Stage III of the in-process methods: the same predictor and foresight by default."""
    if args.predictor == "future":
        raise OhsnError("--predictor future needs the simulator's truth; use it in `ohsn bench`")
    return make_planner(params.world(), args.predictor, not args.no_foresight, params.mpc)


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
    return p


if __name__ == "__main__":
    run_main(NAME, parser(), main)
