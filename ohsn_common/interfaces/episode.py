"""Run one episode of one policy in the world and keep its record (and, if asked, its trace).

`EpisodeMeter` is the one place where per-step metrics accumulate; the
in-process runner and the simulator service both use it, so an episode
measured over Zenoh is measured exactly like one in `ohsn bench`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ohsn_common.interfaces.policy import RobotPolicy, Truth
from ohsn_common.sim.metrics import EpisodeRecord
from ohsn_common.sim.scenarios import Episode
from ohsn_common.sim.world import StepInfo, World
from ohsn_common.tracking.config import for_sensor
from ohsn_common.tracking.filter import TrackFilter


@dataclass
class Trace:
    """Per-step states for figures: robot pose, all humans, who was visible."""

    t: list[float] = field(default_factory=list)
    robot: list[np.ndarray] = field(default_factory=list)  # (x, y, theta)
    humans: list[np.ndarray] = field(default_factory=list)  # (n, 2)
    present: list[np.ndarray] = field(default_factory=list)  # (n,)
    visible: list[np.ndarray] = field(default_factory=list)  # (n,)
    plans: list[np.ndarray | None] = field(default_factory=list)
    horizons: list[int | None] = field(default_factory=list)

    def until(self, t: float) -> Trace:
        """The trace up to time t (an episode's end under the primary rule)."""
        k = sum(1 for x in self.t if x <= t + 1e-9)
        return Trace(*(getattr(self, f)[:k] for f in self.__dataclass_fields__))

    def add(self, world: World, plan: np.ndarray | None = None, horizon: int | None = None) -> None:
        r = world.robot
        self.t.append(world.t)
        self.robot.append(np.array([r.x, r.y, r.theta]))
        self.humans.append(world.crowd.pos.copy())
        self.present.append(world.crowd.present.copy())
        self.visible.append(world.visible())
        self.plans.append(plan)
        self.horizons.append(horizon)


def truth_of(world: World) -> Truth:
    from ohsn_common.sim.future import crowd_future

    crowd = world.crowd
    return Truth(
        {int(i): bool(c) for i, c in zip(crowd.ids, crowd.cooperative)},
        # world.crowd, not `crowd`: read at call time, the crowd as it is now
        lambda plan, steps: crowd_future(world.crowd, world.scenario.dt, plan, steps),
    )


class EpisodeMeter:
    """Accumulates the metrics of docs/design.md §3 step by step."""

    def __init__(self, world: World) -> None:
        self.world = world
        self.path = 0.0
        self.intrusion = self.frozen = self.human_hits = self.fallbacks = 0
        self.personal = self.human_wall_hits = 0
        self.min_sep = math.inf
        self.saw_someone = False  # min separation only means something if someone was in view
        self.horizons: list[int] = []
        self.solve_ms: list[float] = []
        self.noncoop_share: list[float] = []
        self._visible_before = world.visible()
        self.last: StepInfo | None = None
        self._p0 = world.robot.position
        self._open = True
        self.crowdnav_outcome = "running"
        self.crowdnav_time_s = 0.0

    @property
    def open(self) -> bool:
        """The primary outcome was not decided before the last step."""
        return self._open

    def before_step(self) -> None:
        self._p0 = self.world.robot.position
        self._visible_before = self.world.visible()
        self._open = not self.world.done  # after the primary outcome only CrowdNav's runs on

    def _visible_noncoop_share(self) -> float:
        """Truth: share of non-cooperative people among those the robot saw when it chose h."""
        vis = self._visible_before
        return float(np.mean(~self.world.crowd.cooperative[vis])) if vis.any() else float("nan")

    def after_step(self, info: StepInfo, stats: dict[str, Any], elapsed_ms: float) -> None:
        w = self.world
        self.crowdnav_outcome = w.crowdnav_outcome
        self.crowdnav_time_s = w.t
        if not self._open:
            return
        mc = w.scenario.metrics
        self.last = info
        self.t_end, self.steps_end = w.t, w.steps
        self.saw_someone = self.saw_someone or bool(self._visible_before.any())
        self.path += float(np.hypot(*(w.robot.position - self._p0)))
        self.min_sep = min(self.min_sep, info.min_surface_dist)
        self.human_hits += info.human_collisions
        self.human_wall_hits += info.human_wall_contacts
        surf = w.surface_distances()
        nearest = float(surf.min()) if surf.size else math.inf
        self.intrusion += int(nearest < mc.discomfort_dist)
        self.personal += int(nearest < mc.personal_space_dist)
        far = float(np.hypot(*(w.robot.position - w.goal))) > mc.frozen_goal_dist
        if abs(w.robot.v) < mc.frozen_speed and far:
            self.frozen += 1
        if "horizon" in stats:
            self.horizons.append(int(stats["horizon"]))
            self.noncoop_share.append(self._visible_noncoop_share())
        self.solve_ms.append(float(stats.get("solve_ms", elapsed_ms)))
        self.fallbacks += int(bool(stats.get("fallback", False)))

    def record(self, method: str, episode: Episode) -> EpisodeRecord:
        assert self.last is not None, "no step was taken"
        w = self.world
        return EpisodeRecord(
            method=method,
            scenario=w.scenario.name,
            seed=episode.base_seed,
            index=episode.index,
            outcome=self.last.outcome,
            time_s=self.t_end,
            path_length_m=self.path,
            steps=self.steps_end,
            intrusion_steps=self.intrusion,
            frozen_steps=self.frozen,
            min_separation_m=self.min_sep
            if self.saw_someone and math.isfinite(self.min_sep)
            else None,
            human_collisions=self.human_hits,
            horizons=self.horizons,
            solve_ms=self.solve_ms,
            fallbacks=self.fallbacks,
            noncoop_share=self.noncoop_share,
            crowdnav_outcome=self.crowdnav_outcome,
            crowdnav_time_s=self.crowdnav_time_s,
            fair_start_draws=episode.draws,
            shortest_path_m=episode.shortest_m,
            shortest_time_s=episode.shortest_m / w.scenario.robot.v_max,
            personal_steps=self.personal,
            human_wall_contacts=self.human_wall_hits,
        )


def run_episode(
    policy: RobotPolicy, episode: Episode, method: str | None = None, trace: Trace | None = None
) -> EpisodeRecord:
    world = World(episode)
    policy.reset(truth_of(world) if policy.uses_truth else None)
    meter = EpisodeMeter(world)
    # Every method sees the tracker's reports through the robot's track filter, calibrated to
    # the simulated tracker (as the services filter a real one's).
    tracks = TrackFilter(for_sensor(episode.scenario.sensor, policy.tracking))
    if trace is not None:
        trace.add(world)
    while not world.finished:
        obs = tracks.step(world.observe(), world.robot)
        t0 = time.perf_counter()
        cmd = policy.act(world.robot, world.goal, obs)
        elapsed = (time.perf_counter() - t0) * 1e3
        stats = policy.step_stats()
        meter.before_step()
        info = world.step(cmd)
        meter.after_step(info, stats, elapsed)
        if trace is not None:  # every step, the CrowdNav rule's run-on included
            trace.add(world, stats.get("plan"), stats.get("horizon"))
    return meter.record(method or policy.name, episode)
