"""The onboard MPC node's logic: the freshest inputs it has, fallbacks for stale ones.

Pure (no transport). The rules of the robot:
- cooperation estimates older than 0.5 s (or from a dead or frozen peer): everyone
  non-cooperative;
- a horizon older than 0.5 s (or from a dead or frozen peer): the default horizon;
- tracks or odometry older than three control periods, or no valid goal: stop;
- among walls (a `Map` message came): the walls within `MpcConfig.wall_reach` of the robot,
  cut from the latest valid window, are the observation's walls, as the simulated robot's
  are (so the services plan as the in-process run); a window that no longer covers that
  reach around the robot is a map the robot does not have: stop. A Map message that fails
  `map_problem` is dropped (the caller counts it) and the last good window stays;
- whatever happens inside, every command is finite and within the robot's limits
  (`safe`): a non-finite one becomes a brake, an out-of-range one is clamped.
In lockstep (simulation) the node pairs inputs by the Tracks sequence number
instead of by age, so a distributed episode equals the in-process one.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace

import numpy as np

from ohsn_common import bodies
from ohsn_common.interfaces.fallback import FallbackConfig
from ohsn_common.maps.geometry import Walls
from ohsn_common.maps.window import MapWindow
from ohsn_common.messages import Message
from ohsn_common.mpc.controller import InvalidInputError
from ohsn_common.mpc.planner import Planner
from ohsn_common.tracking.config import TrackFilterConfig
from services.pairing import Peers, Stamped
from services.track_filter import FilteredTracks

MAP_ID = re.compile(r"^[0-9a-f]{16}$")  # maps.window.map_id: 16 hex digits


def map_problem(msg: Message) -> str:
    """Why a decoded Map message cannot be planned on ("" if it can). Decoding checked shapes,
    caps and finiteness; this checks what the fields mean to each other."""
    if not MAP_ID.match(msg["map_id"]):
        return "map_id is not 16 lowercase hex digits"
    if not msg["complete"] and not msg["radius"] > 0.0:
        return "a partial window with no radius covers nothing"
    return ""


@dataclass(frozen=True, eq=False)
class KnownWindow:
    """The latest valid window of walls, as planned on."""

    map_id: str
    window: MapWindow
    walls: Walls  # its segments, for the distance queries


@dataclass(frozen=True)
class Decision:
    cmd: dict  # VelocityCmd body
    plan: dict  # MpcPlan body
    # "" | "clamped" | "nonfinite_outputs": what `safe` had to do; "stale_map": stopped for want
    # of the walls around the robot (each counted under its name)
    note: str = ""


class MpcNode:
    PEERS = ("coop_inference", "horizon_policy")

    def __init__(
        self,
        planner: Planner,
        h_default: int,
        cfg: FallbackConfig | None = None,
        tracking: TrackFilterConfig | None = None,
    ) -> None:
        self.planner = planner
        self.tracking = tracking or TrackFilterConfig()
        self.tracks = FilteredTracks(self.tracking)
        self.mpc = planner.mpc
        self.h_default = h_default
        self.cfg = cfg or FallbackConfig()
        self.peers = Peers(self.PEERS)
        rc = planner.robot_cfg
        self._v = (rc.v_min, rc.v_max)
        self._w = rc.omega_max
        self.map: KnownWindow | None = None  # None: no Map message yet (the open plane's way)
        self.route: Message | None = None  # a valid Route message (Nav2's path), else None

    def twin(self) -> MpcNode:
        """A node that decides as this one does, on Planner.twin (shared solvers, state of its
        own), judging the same peers: what the loop rehearses on (rehearsal.py)."""
        t = MpcNode(self.planner.twin(), self.h_default, self.cfg, self.tracking)
        t.peers = self.peers
        t.map = self.map
        t.route = self.route
        return t

    def take_map(self, msg: Message) -> str:
        """Plan on this Map message's walls from now on; "" if taken, else why it was not (the
        last good window stays). Another map_id is another world: the walls seen so far go."""
        why = map_problem(msg)
        if why:
            return why
        segs = np.asarray(msg["segments"], dtype=float).reshape(-1, 4)
        win = MapWindow((float(msg["cx"]), float(msg["cy"])), float(msg["radius"]),
                        bool(msg["complete"]), segs)  # fmt: skip
        if self.map is not None and self.map.map_id != msg["map_id"]:
            self.planner.known.reset()
        self.map = KnownWindow(msg["map_id"], win, Walls(segs))
        return ""

    def walls_at(self, odom: Message) -> np.ndarray | None:
        """The walls within reach of the robot (empty: no map, or none there); None: the window
        does not cover the reach around the robot, or no map came where one is required
        (`MpcConfig.map_required`): stale, stop."""
        if self.map is None:
            return None if self.mpc.cfg.map_required else np.zeros((0, 4))
        xy = np.array([odom["x"], odom["y"]], dtype=float)
        reach = self.mpc.cfg.wall_reach
        if not self.map.window.covers(xy, reach):
            return None
        return self.map.walls.near(xy, reach)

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
        return self.peers.ok(peer, now) and now - s.t_recv <= max_age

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
        obs = self.tracks.of(tracks, odom)  # every Tracks, goal or not: the filter needs them all
        if goal is None:
            return self.stop(t, seq, "no goal", odom)
        walls = self.walls_at(odom)
        if walls is None:
            return self.stop(t, seq, "stale_map", odom)
        if walls.shape[0]:
            obs = replace(obs, walls=walls)
        cfg = self.cfg
        pair = seq if lockstep else None
        coop_ok = self.usable(coop, now, cfg.coop_max_age_s, "coop_inference", pair)
        horizon_ok = self.usable(horizon, now, cfg.horizon_max_age_s, "horizon_policy", pair)
        p = bodies.coop_for(obs, coop.msg if coop_ok and coop else None)
        h = int(horizon.msg["h"]) if horizon_ok and horizon else self.h_default
        h = min(max(h, 1), self.mpc.cfg.h_max)
        mode = self._mode(coop_ok, horizon_ok)
        # A route from outside replaces ours while it ends at this goal (maps/known.py).
        self.planner.known.follow(None if self.route is None else self.route["points"])
        try:
            r = self.planner.step(bodies.robot_of(odom), bodies.goal_of(goal), obs, p, h).result
        except InvalidInputError:
            return self.stop(t, seq, "invalid_input", odom)
        if not r.ok:
            mode = "fallback"
        cmd = {"t": t, "tracks_seq": seq, "v": r.command.v, "omega": r.command.omega, "mode": mode}
        plan = {"t": t, "tracks_seq": seq, "plan": r.plan, "h": h, "solve_ms": r.solve_ms, "ok": r.ok,
                "fallback": r.fallback, "mode": mode}  # fmt: skip
        return self.safe(Decision(cmd, plan), odom)

    def reset(self) -> None:
        """Time ran backwards (a new episode): no tracks, no plan."""
        self.tracks.reset()
        self.planner.forget()
        self.planner.known.reset()  # the walls seen in the last episode (its map may differ)

    def safe(self, d: Decision, odom: Message | None = None) -> Decision:
        """The last check before the wire: finite (else brake) and within the robot's limits."""
        v, w = d.cmd["v"], d.cmd["omega"]
        plan = np.asarray(d.plan["plan"], dtype=float)
        if not (math.isfinite(v) and math.isfinite(w) and np.all(np.isfinite(plan))):
            return replace(
                self.brake(d.cmd["t"], d.cmd["tracks_seq"], odom), note="nonfinite_outputs"
            )
        cv = min(max(v, self._v[0]), self._v[1])
        cw = min(max(w, -self._w), self._w)
        if (cv, cw) == (v, w):
            return d
        return Decision(d.cmd | {"v": cv, "omega": cw}, d.plan, "clamped")

    @staticmethod
    def halt(t: float, seq: int, mode: str, fallback: str, odom: Message | None = None) -> Decision:
        """A zero command and its one-row plan (pure: what to send when all else fails)."""
        now = [[odom["x"], odom["y"], odom["theta"]]] if odom is not None else np.zeros((1, 3))
        cmd = {"t": t, "tracks_seq": seq, "v": 0.0, "omega": 0.0, "mode": mode}
        plan = {"t": t, "tracks_seq": seq, "plan": np.asarray(now, dtype=float), "h": 0,
                "solve_ms": 0.0, "ok": False, "fallback": fallback, "mode": mode}  # fmt: skip
        return Decision(cmd, plan)

    def stop(
        self, t: float, seq: int, why: str = "stale_inputs", odom: Message | None = None
    ) -> Decision:
        """Blind (tracks, odometry, goal or map missing or stale) or unusable input: zero. A
        stale map is noted (`stale_map`: counted, and logged by the loop)."""
        fallback = "invalid_input" if why == "invalid_input" else "stale_inputs"
        self.planner.forget()  # no plan to warm-start from once stopped
        d = self.halt(t, seq, "stopped", fallback, odom)
        return replace(d, note="stale_map") if why == "stale_map" else d

    def brake(self, t: float, seq: int, odom: Message | None = None) -> Decision:
        """The answer to a step that failed inside (an exception, a non-finite result): zero."""
        self.planner.forget()
        return self.halt(t, seq, "fallback", "brake", odom)

    def inputs_stale(self, tracks_recv: float | None, now: float) -> bool:
        """No Tracks + Odometry pair for three control periods."""
        return tracks_recv is None or now - tracks_recv > self.cfg.tracks_max_age_s
