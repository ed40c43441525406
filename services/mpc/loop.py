"""The MPC service's loop over a Runtime: pairs in, one command and plan out per pair.

The rules are the pairing helper's (`services/pairing.py`: Tracks with their Odometry,
stage outputs by `tracks_seq`, the lockstep wait) and the node's (`core.py`: fallbacks,
limits); this adds the blind stop, the service's counters and, realtime, the rehearsal of
each step before its Tracks is due (`rehearsal.py`). It needs of its runtime only an inbox,
`clock`, `publish`, `count`, `decode` and the bus's subscribe / watch_alive, so tests drive
it with scripted messages (tests/fake_runtime.py).
"""

from __future__ import annotations

import math

from ohsn_common import messages as m
from ohsn_common import topics as tp
from services.mpc.core import Decision, MpcNode
from services.mpc.rehearsal import Rehearsal
from services.pairing import Step, Steps, TracksWithOdom

ANSWERS = ((tp.COOP, "coop_inference"), (tp.HORIZON, "horizon_policy"))
WAIT_S = 0.02  # the longest the loop sleeps for input


class MpcLoop:
    def __init__(
        self, rt, node: MpcNode, robot_id: str, lockstep: bool, rehearse: bool = True
    ) -> None:
        self.rt = rt
        self.node = node
        self.lockstep = lockstep
        pairs = TracksWithOdom(rt, robot_id, lockstep,
                               (tp.GOAL, tp.COOP, tp.HORIZON, tp.MAP, tp.ROUTE),
                               on_reset=node.reset, peers=node.peers,
                               on_arrival={tp.MAP.topic: self.take_map})  # fmt: skip
        self.pairs = pairs
        self.steps = Steps(rt, pairs, ANSWERS, node.peers)
        self.last_stop = -math.inf
        self.last_mode = ""
        self.twin = node.twin() if rehearse and not lockstep else None
        self.rehearsal = Rehearsal(self.rehearse) if self.twin else None

    def run(self) -> None:
        """Serve until the runtime is told to stop; nothing an input does ends it."""
        rt = self.rt
        while not rt.stop.is_set():
            due = self.rehearsal.due_at() if self.rehearsal else None
            rt.inbox.wait(WAIT_S if due is None else min(WAIT_S, max(0.0, due - rt.clock())))
            now = rt.clock()
            try:
                self.serve(now)
            except Exception as exc:  # never die on input; the blind-stop rule still runs next time
                rt.step_failed("MPC loop", exc)
            rt.state = "running" if self.last_mode in ("", "nominal") else "degraded"
            rt.beat(now)

    def serve(self, now: float) -> None:
        for step in self.steps.due(now):
            self.answer(step, now)
        # Blind (no fresh tracks + odometry pair) and not merely waiting for a stage: stop, and
        # keep commanding zero every period. Not in lockstep: there the simulator waits for us.
        last = self.steps.last_pair
        stale = self.node.inputs_stale(last[2] if last else None, now)
        blind = stale and bool(self.pairs.latest) and not self.steps.pending and not self.lockstep
        if blind and now - self.last_stop >= self.node.cfg.period_s:
            self.last_stop = now
            if self.last_mode != "stopped":
                self.rt.log.warning("tracks or odometry stale: stopping the robot")
            t, seq = (last[0]["t"], last[0].header.seq) if last else (0.0, -1)
            self.send(self.node.stop(t, seq), seq)
            self.rt.count("stops")
        if self.rehearsal:
            self.rehearsal.run_if_due(now)

    def answer(self, step: Step, now: float) -> None:
        tracks, odom = step.tracks, step.odom
        seq = tracks.header.seq
        coop, horizon = step.answers
        goal = self.pairs.goal_at(now)
        route = self.pairs.route_at(now)
        self.node.route = route
        if self.twin is not None:  # the rehearsal follows the same route
            self.twin.route = route
        inputs: tuple | None = (tracks, odom, goal, coop, horizon, now)
        try:
            d = self.node.decide(tracks, odom, goal, coop, horizon, now, self.lockstep)
        except Exception as exc:  # a bug met by some input: brake, count, keep serving
            self.rt.step_failed("MPC step", exc)
            d = self.node.brake(tracks["t"], seq, odom)
            inputs = None  # not worth rehearsing (and not to be counted twice)
        self.node.tracks.count_into(self.rt)
        self.send(d, seq)
        self.rt.count("commands")
        if self.rehearsal:
            self.rehearsal.saw(step.arrived, inputs)

    def take_map(self, msg) -> None:
        """Each Map message, judged as it comes: taken, or dropped (the last good one stays);
        counted either way, so that a flood of maps is accounted for message by message."""
        why = self.node.take_map(msg)
        if why:
            self.rt.count("map_rejected")
            self.rt.warn("map_rejected", "dropped a Map message: %s", why)
        else:
            self.rt.count("maps")
            if self.twin is not None:  # the rehearsal plans among the same walls
                self.twin.map = self.node.map

    def rehearse(self, inputs) -> None:
        """The last step again on the twin, from decoding its inputs to encoding its outputs;
        nothing is sent, nothing of the real planner changes (rehearsal.py says why)."""
        tracks, odom, goal, coop, horizon, now = inputs
        try:
            for schema, msg in ((m.TRACKS, tracks), (m.ODOMETRY, odom)):
                h = msg.header
                m.encode(schema, msg.body, h.seq, h.stamp_ns, h.source)  # decodes it too
            assert self.twin is not None
            self.twin.tracks.reset()  # the twin sees only what it rehearses: no history to keep
            d = self.twin.decide(tracks, odom, goal, coop, horizon, now, False)
            m.encode(m.VELOCITY_CMD, d.cmd, 0, 0, self.rt.name)
            m.encode(m.MPC_PLAN, d.plan, 0, 0, self.rt.name)
        except Exception as exc:  # a bug of ours: the real step answered these very inputs
            self.rt.warn("rehearsal", "a rehearsal failed (%s: %s)", type(exc).__name__,
                         str(exc)[:200], exc_info=True)  # fmt: skip
            return
        self.rt.count("rehearsals")

    def send(self, d: Decision, seq: int) -> None:
        rt = self.rt
        if d.note:
            rt.count(d.note)
        if d.note == "stale_map" and self.node.map is None:
            rt.warn("stale_map", "stopping the robot: it is among walls (mpc.map_required) "
                    "and no Map message came")  # fmt: skip
        elif d.note == "stale_map":
            rt.warn("stale_map", "stopping the robot: the map does not cover the walls within "
                    "%.1f m of it (no Map window around it)", self.node.mpc.cfg.wall_reach)  # fmt: skip
        safe = self.node.halt(d.cmd["t"], seq, "fallback", "brake")  # if d fails its own validation
        rt.publish(tp.CMD_VEL, m.VELOCITY_CMD, d.cmd, safe.cmd)
        rt.publish(tp.PLAN, m.MPC_PLAN, d.plan, safe.plan)
        if d.cmd["mode"] != self.last_mode:
            rt.log.info("mode %s -> %s", self.last_mode or "-", d.cmd["mode"])
            self.last_mode = d.cmd["mode"]
