"""The simulator as the robot's source, pure: episodes in, messages out, commands consumed.

Pure core: `begin()` and `step(cmd)` return the messages to publish, in the
order they must go out (odometry before tracks, so a Tracks message always
finds its Odometry). Metrics accumulate in the same `EpisodeMeter` as
`ohsn bench`, so a distributed episode is scored exactly like an in-process one.

The world's walls go out as `Map` messages (docs/maps.md): a window around the robot, cut
at each episode start (random rooms differ per episode) and again when the robot has moved
half its radius, each time ahead of that step's perception; `map_out()` is the current
window again, which the loop re-sends once a second for late joiners. The open plane sends
an empty window. Nothing here reads the Map back: the episodes are those of `ohsn bench`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ohsn_common import bodies
from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.interfaces.episode import EpisodeMeter
from ohsn_common.maps.window import MapWindow, cut_window, map_body, map_id
from ohsn_common.sim.config import Scenario
from ohsn_common.sim.metrics import EpisodeRecord
from ohsn_common.sim.scenarios import Episode, make_episode
from ohsn_common.sim.world import World
from ohsn_common.state import Command


@dataclass(frozen=True)
class Out:
    topic: tp.Topic
    schema: m.Schema
    body: dict[str, Any]


class SimSource:
    def __init__(
        self,
        scenario: Scenario,
        seed: int,
        first: int,
        episodes: int | None,
        method: str = "stack",
        goal_ttl_s: float = 2.0,
    ) -> None:
        self.scenario = scenario
        self.seed = seed
        self.next_index = first
        self.last_index = None if episodes is None else first + episodes  # None: forever
        self.method = method
        self.goal_ttl_s = goal_ttl_s  # the goal is re-sent every step; it expires if we stop
        self.records: list[EpisodeRecord] = []
        self.world: World | None = None
        self.episode: Episode | None = None
        self.meter: EpisodeMeter | None = None
        self.map_window: MapWindow | None = None  # the window of walls last cut
        self.map_id = ""  # the current world's map

    @property
    def finished(self) -> bool:
        return (
            self.world is None
            and self.last_index is not None
            and self.next_index >= self.last_index
        )

    def begin(self) -> list[Out]:
        """Start the next episode; its first perception messages."""
        self.episode = make_episode(self.scenario, self.seed, self.next_index)
        self.next_index += 1
        self.world = World(self.episode)
        self.meter = EpisodeMeter(self.world)
        start = self._event("start", "", {})
        self.map_id = map_id(self.world.walls)
        return [start, self._cut_map(), *self.perceive()]

    def _cut_map(self) -> Out:
        w = self.world
        assert w is not None
        self.map_window = cut_window(w.walls, w.robot.position)
        out = self.map_out()
        assert out is not None  # a world and its window exist
        return out

    def map_out(self) -> Out | None:
        """The current window of walls as a Map message (None between runs: no world)."""
        w, win = self.world, self.map_window
        if w is None or win is None:
            return None
        return Out(tp.MAP, m.MAP, map_body(self.map_id, win, w.t))

    def perceive(self) -> list[Out]:
        w = self.world
        assert w is not None
        c = w.crowd
        truth = {"t": w.t, "ids": c.ids, "pos": c.pos, "vel": c.vel, "cooperative": c.cooperative,
                 "present": c.present}  # fmt: skip
        return [
            Out(tp.GOAL, m.GOAL, bodies.goal_body(w.goal, self.goal_ttl_s)),
            Out(tp.TRUTH, m.SIM_TRUTH, truth),
            Out(tp.ODOM, m.ODOMETRY, bodies.odom_body(w.robot, w.t)),
            Out(tp.TRACKS, m.TRACKS, bodies.tracks_body(w.observe())),
        ]

    def step(self, cmd: Command, stats: dict[str, Any] | None = None) -> list[Out]:
        """Apply one command; the next step's messages (and the episode's end, if it ended)."""
        w, meter = self.world, self.meter
        assert w is not None and meter is not None and self.episode is not None
        meter.before_step()
        info = w.step(cmd)
        meter.after_step(info, stats or {}, 0.0)
        if not w.finished:  # after a swept-only contact the CrowdNav rule still runs
            win = self.map_window
            fresh = [self._cut_map()] if win is not None and win.stale(w.robot.position) else []
            return [*fresh, *self.perceive()]
        rec = meter.record(self.method, self.episode)
        self.records.append(rec)
        metrics = {"time_s": rec.time_s, "path_length_m": rec.path_length_m, "steps": rec.steps,
                   "intrusion_steps": rec.intrusion_steps}  # fmt: skip
        if rec.min_separation_m is not None:
            metrics["min_separation_m"] = rec.min_separation_m
        if rec.horizons:
            metrics["horizon_mean"] = float(np.mean(rec.horizons))
        out = [self._event("end", rec.outcome, metrics)]
        self.world = None
        if not self.finished:
            out += self.begin()
        else:
            out.append(self._event("done", "", {"episodes": len(self.records)}))
        return out

    def _event(self, event: str, outcome: str, metrics: dict[str, Any]) -> Out:
        ep = self.episode
        assert ep is not None
        t = self.world.t if self.world is not None else 0.0
        body = {"t": t, "event": event, "scenario": self.scenario.name, "seed": self.seed, "index": ep.index,
                "outcome": outcome, "metrics": metrics}  # fmt: skip
        return Out(tp.EPISODE, m.EPISODE, body)
