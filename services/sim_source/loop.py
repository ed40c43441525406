"""The simulator's loop over a Runtime: publish a step, take the MPC's command, step again.

Lockstep: the next step waits for the command answering the current Tracks (and its plan,
briefly). With the MPC alive and no command after LOCKSTEP_CMD_TIMEOUT_S the message (or its
answer) was lost: step with zero, so the run resumes within 1 s. While the MPC is down the
simulation waits for it instead, and steps as soon as it is back. Realtime: one step every
`dt`, with the freshest command (zero if none came within three steps).

Either clock, the current Map window is re-sent once a second of wall time (also while the
simulation waits for a dead MPC), so a service or recorder that joins late has the walls
within a second; a new window (an episode start, a robot that moved on) goes out at once.

As a ROS 2 robot (`ros`: services/sim_source/ros2_robot.py) the robot's side goes out as ROS
topics for the ROS 2 bridge, and the command comes back as a TwistStamped whose stamp names
the step it answers; the rest of the loop is the same.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from ohsn_common import bodies
from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.maps.window import RESEND_PERIOD_S
from ohsn_common.ros2.wire import Rejected
from ohsn_common.state import Command
from services.pairing import Peers
from services.sim_source.core import Out, SimSource
from services.sim_source.ros2_robot import ROBOT_TOPICS, RosRobot, stamp_ns

# Long enough for a slow step on a loaded host (0.75 s was exceeded under CI load among walls,
# and the episode then left the in-process one), short enough to recover a lost message.
LOCKSTEP_CMD_TIMEOUT_S = 2.0
PLAN_WAIT_S = 0.05  # lockstep: how long the step waits for the plan that follows its command
SENT_WINDOW = 64  # the Tracks messages whose answers are still accepted
LATENCY_SAMPLES = 100_000  # the latency statistics cover the most recent steps
# A command or plan answering one of our steps: the message, or as a ROS robot what a
# TwistStamped (or a plan matched by its t) stands for, with our own seq
Answer = m.Message | dict[str, Any]


def publish_all(rt, outs: list[Out]) -> tuple[int, float]:
    """Publish in order; the seq and t of the Tracks message ((-1, 0) if none went out)."""
    seq, t = -1, 0.0
    for o in outs:
        s = rt.publish(o.topic, o.schema, o.body)
        if o.topic is tp.TRACKS and s is not None:
            seq, t = s, o.body["t"]
    return seq, t


def latency_stats(lat_ms, sent: int) -> dict[str, Any]:
    if not lat_ms:
        return {"tracks_sent": sent, "answered": 0}
    a = np.asarray(lat_ms)
    return {"tracks_sent": sent, "answered": int(a.size), "loss": 1 - a.size / max(sent, 1),
            "p50_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max())}  # fmt: skip


class Sent:
    """The Tracks messages this source sent recently: only commands and plans answering one of
    them (same seq and t) are accepted; anything else is out of window, however well-formed."""

    def __init__(self) -> None:
        self.rows: dict[int, tuple[float, float]] = {}  # seq -> (t, monotonic time sent)
        self.count = 0

    def add(self, seq: int, t: float, now: float) -> None:
        self.rows[seq] = (t, now)
        self.count += 1
        while len(self.rows) > SENT_WINDOW:
            del self.rows[next(iter(self.rows))]

    def answers(self, msg: Answer) -> bool:
        row = self.rows.get(msg["tracks_seq"])
        return row is not None and row[0] == msg["t"]


class SimLoop:
    def __init__(
        self, rt, src: SimSource, robot_id: str, lockstep: bool, dt: float,
        ros: RosRobot | None = None,
    ) -> None:  # fmt: skip
        self.rt = rt
        self.src = src
        self.lockstep = lockstep
        self.dt = dt
        self.ros = ros
        self.cmd_key, self.plan_key = tp.key(robot_id, tp.CMD_VEL), tp.key(robot_id, tp.PLAN)
        if ros is not None:  # the command comes as ROS's (the plans still on our bus)
            self.cmd_key = ros.cmd_key
        rt.bus.subscribe([self.cmd_key, self.plan_key], rt.inbox)
        self.ros_seq = -1  # as a ROS robot: our own count of the people messages sent
        self.mpc = Peers(["mpc"])
        clock = rt.clock
        rt.bus.watch_alive(self.mpc.alive, lambda n, up: self.mpc.on_alive(n, up, clock()))
        self.sent = Sent()
        self.latencies: deque[float] = deque(maxlen=LATENCY_SAMPLES)
        self.plans: dict[int, Answer] = {}
        self.cmds: dict[int, Answer] = {}
        self.last_cmd: tuple[Answer, float] | None = None  # (command, arrival)
        self.seq = -1  # the current Tracks
        self.waiting_for_mpc = False
        self.map_sent_at = -math.inf  # monotonic time of the latest Map message

    def publish(self, outs: list[Out]) -> tuple[int, float]:
        """publish_all, noting when a Map went out (the re-send clock restarts)."""
        if any(o.topic is tp.MAP for o in outs):
            self.map_sent_at = self.rt.clock()
        if self.ros is None:
            return publish_all(self.rt, outs)
        return self.publish_as_ros(outs)

    def publish_as_ros(self, outs: list[Out]) -> tuple[int, float]:
        """The robot's side as ROS samples, the rest on our bus (a ROS robot has no Map: the
        worlds it plays are open planes); the seq and t of the people message, as publish_all's."""
        ros, rt = self.ros, self.rt
        assert ros is not None
        seq, t = -1, 0.0
        step_t = self.src.world.t if self.src.world is not None else 0.0  # the goal's stamp
        for o in outs:
            if o.topic is tp.MAP:
                continue
            if o.topic not in ROBOT_TOPICS:
                rt.publish(o.topic, o.schema, o.body)
                continue
            s = ros.sample(o.topic, o.body, step_t)
            rt.bus.put_raw(s.key, s.payload, s.attachment)
            if o.topic is tp.TRACKS:
                self.ros_seq += 1
                seq, t = self.ros_seq, o.body["t"]
        return seq, t

    def resend_map(self, now: float) -> None:
        if now - self.map_sent_at < RESEND_PERIOD_S:
            return
        out = self.src.map_out()
        if out is not None:
            self.publish([out])

    def stats(self, clock: str) -> dict[str, Any]:
        return {"latency": latency_stats(self.latencies, self.sent.count), "clock": clock}

    def run(self, on_episode: Callable[[], None]) -> None:
        """Serve the episodes until they are done (or the runtime is told to stop); call
        `on_episode` after each one that ended."""
        rt = self.rt
        self.seq, t = self.publish(self.src.begin())
        self.sent.add(self.seq, t, rt.clock())
        next_tick = rt.clock() + self.dt
        while not rt.stop.is_set() and not self.src.finished:
            rt.inbox.wait(0.005 if self.lockstep else max(0.0, min(0.01, next_tick - rt.clock())))
            self.ingest(rt.inbox.pop_all())
            now = rt.clock()
            rt.beat(now)
            self.resend_map(now)
            if self.lockstep:
                cmd = self.lockstep_command(now)
            elif now < next_tick:
                cmd = None
            else:
                next_tick += self.dt
                last = self.last_cmd
                fresh = last is not None and now - last[1] <= 3 * self.dt
                cmd = bodies.cmd_of(last[0]) if fresh and last else Command(0.0, 0.0)
            if cmd is not None and self.step(cmd):
                on_episode()

    def ros_command(self, r) -> dict[str, Any] | None:
        """A TwistStamped as the VelocityCmd it stands for (the step is found by its stamp);
        None, counted, for what a ROS subscriber drops or a stamp of no step sent lately."""
        assert self.ros is not None
        try:
            tw = self.ros.twist(r.payload, r.attachment)
        except Rejected as exc:  # a bad sample from the network: count it, keep serving
            self.rt.count("rejected")
            self.rt.count(exc.reason)
            self.rt.warn(exc.reason, "dropped a cmd_vel sample: %s", str(exc)[:120])
            return None
        seq = self.step_at(tw.t_ns)
        if seq is None:
            self.rt.count("out_of_window")
            return None
        return {"tracks_seq": seq, "t": self.sent.rows[seq][0], "v": tw.v, "omega": tw.omega}

    def step_at(self, t_ns: int) -> int | None:
        """As a ROS robot: the seq of the people message sent lately at data time `t_ns`."""
        rows = reversed(self.sent.rows.items())  # the newest first: every episode has a t = 0
        return next((k for k, row in rows if stamp_ns(row[0]) == t_ns), None)

    def ros_plan(self, r) -> dict[str, Any] | None:
        """As a ROS robot: a plan answers the bridge's Tracks (its seq), ours by its t."""
        msg = self.rt.decode(r, m.MPC_PLAN)
        if msg is None:
            return None
        seq = self.step_at(stamp_ns(msg["t"]))
        if seq is None:
            self.rt.count("out_of_window")
            return None
        return {"tracks_seq": seq, "t": msg["t"], "h": msg["h"], "solve_ms": msg["solve_ms"],
                "ok": msg["ok"]}  # fmt: skip

    def ingest(self, items) -> None:
        for r in items:
            if self.ros is not None:
                msg = self.ros_command(r) if r.key == self.cmd_key else self.ros_plan(r)
            else:
                msg = self.rt.decode(r, m.VELOCITY_CMD if r.key == self.cmd_key else m.MPC_PLAN)
            if msg is None:
                continue
            if not self.sent.answers(msg):
                self.rt.count("out_of_window")  # not an answer to anything this source sent lately
                continue
            k = msg["tracks_seq"]
            if r.key == self.plan_key:
                self.plans[k] = msg
                continue
            if k not in self.cmds:
                self.latencies.append((r.t_recv - self.sent.rows[k][1]) * 1e3)
                self.cmds[k] = msg
            self.last_cmd = (msg, r.t_recv)

    def lockstep_command(self, now: float) -> Command | None:
        """The command for the current step, or None: keep waiting."""
        rt, seq = self.rt, self.seq
        if seq in self.cmds:
            deadline = now + PLAN_WAIT_S
            while seq not in self.plans and rt.clock() < deadline:  # the plan follows
                rt.inbox.wait(0.005)
                self.ingest(rt.inbox.pop_all())
            return bodies.cmd_of(self.cmds[seq])
        t_sent = self.sent.rows[seq][1]
        up_since, alive = self.mpc.up_since["mpc"], self.mpc.alive["mpc"]
        if up_since < math.inf and not alive:  # the simulation waits for a dead MPC
            if not self.waiting_for_mpc:
                rt.log.warning("mpc is down: the simulation waits for it")
            self.waiting_for_mpc = True
            return None
        back = up_since > t_sent  # it (re)started after this Tracks went out
        if not back and now - t_sent < LOCKSTEP_CMD_TIMEOUT_S:
            return None
        rt.count("cmd_timeouts")
        rt.warn("cmd_timeout", "no command for tracks %d (%s): stepping with zero", seq,
                "the mpc restarted" if back else f"{LOCKSTEP_CMD_TIMEOUT_S} s")  # fmt: skip
        self.waiting_for_mpc = False
        return Command(0.0, 0.0)

    def step(self, cmd: Command) -> bool:
        """Step the world with `cmd` and publish what follows; whether an episode ended."""
        src, seq = self.src, self.seq
        plan = self.plans.get(seq)
        stats = (
            {"horizon": plan["h"], "solve_ms": plan["solve_ms"], "fallback": not plan["ok"]}
            if plan
            else {}
        )
        n_before = len(src.records)
        outs = src.step(cmd, stats)
        for table in (self.cmds, self.plans):
            for k in [k for k in table if k <= seq]:
                del table[k]
        seq_new, t = self.publish(outs)
        if seq_new >= 0:
            self.seq = seq_new
            self.sent.add(seq_new, t, self.rt.clock())
        if len(src.records) == n_before:
            return False
        r = src.records[-1]
        self.rt.log.info("episode %d: %s at %.2f s", r.index, r.outcome, r.time_s)
        return True
