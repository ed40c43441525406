"""The onboard MPC service: tracks + odometry + goal + coop + horizon -> cmd_vel + plan."""

from __future__ import annotations

import argparse
import dataclasses
import time

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.errors import OhsnError
from ohsn_common.mpc.config import MpcConfig
from ohsn_common.mpc.planner import Planner, make_planner
from ohsn_common.predict.registry import DEFAULT_PREDICTOR, PREDICTORS
from services.common import Runtime, add_common_args, run_main
from services.mpc.core import FallbackConfig, MpcNode, Stamped

NAME = "mpc"


def main(args: argparse.Namespace) -> int:
    rt = Runtime(NAME, args)
    rid = args.robot_id
    mpc_cfg = MpcConfig()
    node = MpcNode(planner_of(args, mpc_cfg), mpc_cfg.h_default, FallbackConfig())
    keys = {tp.key(rid, t): t for t in (tp.TRACKS, tp.ODOM, tp.GOAL, tp.COOP, tp.HORIZON)}
    beats = {tp.health_key(rid, peer): peer for peer in node.alive}
    rt.bus.subscribe([*keys, *beats], rt.inbox)

    def on_alive(service: str, alive: bool) -> None:
        node.alive[service] = alive  # a dict store: safe from Zenoh's thread

    rt.bus.watch_alive(node.alive.keys(), on_alive)
    latest: dict[str, Stamped] = {}
    pending: list[Stamped] = []  # tracks not yet answered, oldest first
    coop_by_seq: dict[int, Stamped] = {}
    horizon_by_seq: dict[int, Stamped] = {}
    odom_by_t: dict[float, Stamped] = {}  # lockstep: the odometry of each step, by its stamp
    last_stop = 0.0
    last_t = -1.0
    last_mode = ""
    rt.log.info("solver patterns ready in %.2f s", node.mpc.warm_up())
    rt.state = "running"
    rt.bus.announce()
    rt.log.info("ready (%s)", "lockstep" if args.lockstep else "realtime")
    while not rt.stop.is_set():
        rt.inbox.wait(0.02)
        now = time.monotonic()
        for r in rt.inbox.pop_all():
            if r.key in beats:
                if rt.decode(r, m.HEARTBEAT) is not None:
                    node.last_beat[beats[r.key]] = r.t_recv
                continue
            topic = keys.get(r.key)
            if topic is None:
                continue
            msg = rt.decode(r, topic.schema)
            if msg is None:
                continue
            s = Stamped(msg, r.t_recv)
            latest[topic.topic] = s
            if topic is tp.TRACKS:
                pending.append(s)
            elif topic is tp.COOP:
                coop_by_seq[msg["tracks_seq"]] = s
            elif topic is tp.HORIZON:
                horizon_by_seq[msg["tracks_seq"]] = s
            elif topic is tp.ODOM and args.lockstep:
                odom_by_t.pop(msg["t"], None)  # re-insert: the newest stamp goes last
                odom_by_t[msg["t"]] = s
        if not args.lockstep and len(pending) > 1:
            rt.counters["tracks_skipped"] += len(pending) - 1
            pending = pending[-1:]  # realtime: only the freshest tracks matter
        while pending:
            tr = pending[0]
            seq = tr.msg.header.seq
            if args.lockstep:
                # Messages on different keys may overtake each other: take the odometry of
                # this very step, not merely the latest one.
                odom = odom_by_t.get(tr.msg["t"])
                ready = seq in coop_by_seq and seq in horizon_by_seq and odom is not None
                peers_up = all(node.alive.values())
                if not ready and peers_up and now - tr.t_recv < node.cfg.lockstep_wait_s:
                    break  # wait for the stage outputs answering this very Tracks message
                coop, hor = coop_by_seq.get(seq), horizon_by_seq.get(seq)
            else:
                odom = latest.get(tp.ODOM.topic)
                coop, hor = latest.get(tp.COOP.topic), latest.get(tp.HORIZON.topic)
            pending.pop(0)
            if odom is None:
                continue
            if (
                tr.msg["t"] < last_t
            ):  # time ran backwards: a new episode, no plan to warm-start from
                node.planner.forget()
            last_t = tr.msg["t"]
            goal = latest.get(tp.GOAL.topic)
            d = node.decide(
                tr.msg, odom.msg, goal.msg if goal else None, coop, hor, now, args.lockstep
            )
            rt.bus.publish(tp.CMD_VEL, m.VELOCITY_CMD, d.cmd)
            rt.bus.publish(tp.PLAN, m.MPC_PLAN, d.plan)
            rt.counters["commands"] += 1
            if d.cmd["mode"] != last_mode:
                rt.log.info("mode %s -> %s", last_mode or "-", d.cmd["mode"])
                last_mode = d.cmd["mode"]
            for table in (coop_by_seq, horizon_by_seq):
                for k in [k for k in table if k <= seq]:
                    del table[k]
            odom_by_t.pop(tr.msg["t"], None)
            while len(odom_by_t) > 64:  # unanswered steps (a replay faster than the stages)
                del odom_by_t[next(iter(odom_by_t))]
        # Blind (no fresh tracks or odometry) and not merely waiting for a stage: stop, and keep
        # commanding zero every period. Not in lockstep: there the simulator waits for us.
        stale = node.inputs_stale(latest.get(tp.TRACKS.topic), latest.get(tp.ODOM.topic), now)
        blind = stale and bool(latest) and not pending and not args.lockstep
        if blind and now - last_stop >= node.cfg.period_s:
            last_stop = now
            tr = latest.get(tp.TRACKS.topic)
            d = node.stop(tr.msg["t"] if tr else 0.0, tr.msg.header.seq if tr else -1)
            rt.bus.publish(tp.CMD_VEL, m.VELOCITY_CMD, d.cmd)
            rt.bus.publish(tp.PLAN, m.MPC_PLAN, d.plan)
            if last_mode != "stopped":
                rt.log.warning("tracks or odometry stale: stopping the robot")
                last_mode = "stopped"
        rt.state = "running" if last_mode in ("", "nominal") else "degraded"
        rt.beat(now)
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
