"""The onboard MPC node's logic: the freshest inputs it has, fallbacks for stale ones.

Pure (no transport). The rules of the robot:
- cooperation estimates older than 0.5 s (or from a dead peer): everyone non-cooperative;
- a horizon older than 0.5 s (or from a dead peer): the default horizon;
- tracks or odometry older than three control periods, or no goal: stop.
In lockstep (simulation) the node pairs inputs by the Tracks sequence number
instead of by age, so a distributed episode equals the in-process one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ohsn_common import wire
from ohsn_common.messages import Message
from ohsn_common.mpc.controller import InvalidInputError
from ohsn_common.mpc.planner import Planner


@dataclass(frozen=True)
class FallbackConfig:
    coop_max_age_s: float = 0.5
    horizon_max_age_s: float = 0.5
    periods_to_stop: int = 3  # tracks / odometry older than this many control periods: stop
    period_s: float = 0.25
    lockstep_wait_s: float = (
        10.0  # lockstep: longest wait for the matching coop / horizon (live peers)
    )
    heartbeat_timeout_s: float = 1.5  # a peer whose heartbeats (2 Hz) stop this long is frozen

    @property
    def tracks_max_age_s(self) -> float:
        return self.periods_to_stop * self.period_s


@dataclass
class Stamped:
    msg: Message
    t_recv: float  # monotonic seconds at arrival


@dataclass(frozen=True)
class Decision:
    cmd: dict  # VelocityCmd body
    plan: dict  # MpcPlan body


class MpcNode:
    def __init__(self, planner: Planner, h_default: int, cfg: FallbackConfig | None = None) -> None:
        self.planner = planner
        self.mpc = planner.mpc
        self.h_default = h_default
        self.cfg = cfg or FallbackConfig()
        self.alive = {
            "coop_inference": True,
            "horizon_policy": True,
        }  # Zenoh liveliness (dead peers)
        self.last_beat: dict[str, float] = {}  # monotonic time of each peer's last heartbeat

    def peer_ok(self, peer: str, now: float) -> bool:
        """Alive (liveliness token present) and not frozen (heartbeats still coming)."""
        beat = self.last_beat.get(peer)
        frozen = beat is not None and now - beat > self.cfg.heartbeat_timeout_s
        return self.alive.get(peer, True) and not frozen

    def _mode(self, coop_ok: bool, horizon_ok: bool) -> str:
        if coop_ok and horizon_ok:
            return "nominal"
        if not coop_ok and not horizon_ok:
            return "coop_and_horizon_stale"
        return "horizon_stale" if coop_ok else "coop_stale"

    def usable(
        self, s: Stamped | None, now: float, max_age: float, peer: str, tracks_seq: int | None
    ) -> bool:
        """Realtime: fresh enough, from a live, unfrozen peer. Lockstep: it answers exactly this
        Tracks message (an answer that arrived is used however slow its sender was)."""
        if s is None:
            return False
        if tracks_seq is not None:
            return s.msg["tracks_seq"] == tracks_seq
        return self.peer_ok(peer, now) and now - s.t_recv <= max_age

    def decide(
        self,
        tracks: Message,
        odom: Message,
        goal: Message | None,
        coop: Stamped | None,
        horizon: Stamped | None,
        now: float,
        lockstep: bool,
    ) -> Decision:
        seq = tracks.header.seq
        t = tracks["t"]
        if goal is None:
            return self.stop(t, seq, "no goal")
        cfg = self.cfg
        pair = seq if lockstep else None
        coop_ok = self.usable(coop, now, cfg.coop_max_age_s, "coop_inference", pair)
        horizon_ok = self.usable(horizon, now, cfg.horizon_max_age_s, "horizon_policy", pair)
        obs = wire.observation_of(tracks)
        p = wire.coop_for(obs, coop.msg if coop_ok and coop else None)
        h = int(horizon.msg["h"]) if horizon_ok and horizon else self.h_default
        h = min(max(h, 1), self.mpc.cfg.h_max)
        mode = self._mode(coop_ok, horizon_ok)
        try:
            r = self.planner.step(wire.robot_of(odom), wire.goal_of(goal), obs, p, h).result
        except InvalidInputError:
            return self.stop(t, seq, "invalid_input")
        if not r.ok:
            mode = "fallback"
        cmd = {"t": t, "tracks_seq": seq, "v": r.command.v, "omega": r.command.omega, "mode": mode}
        plan = {"t": t, "tracks_seq": seq, "plan": r.plan, "h": h, "solve_ms": r.solve_ms, "ok": r.ok,
                "fallback": r.fallback, "mode": mode}  # fmt: skip
        return Decision(cmd, plan)

    def stop(self, t: float, seq: int, why: str = "stale_inputs") -> Decision:
        self.planner.forget()
        fallback = "invalid_input" if why == "invalid_input" else "stale_inputs"
        cmd = {"t": t, "tracks_seq": seq, "v": 0.0, "omega": 0.0, "mode": "stopped"}
        plan = {"t": t, "tracks_seq": seq, "plan": np.zeros((1, 3)), "h": 0, "solve_ms": 0.0, "ok": False,
                "fallback": fallback, "mode": "stopped"}  # fmt: skip
        return Decision(cmd, plan)

    def inputs_stale(self, tracks: Stamped | None, odom: Stamped | None, now: float) -> bool:
        limit = self.cfg.tracks_max_age_s
        return (
            tracks is None
            or odom is None
            or now - tracks.t_recv > limit
            or now - odom.t_recv > limit
        )
