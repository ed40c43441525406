"""Run one episode of one policy in the world and keep its record (and, if asked, its trace)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ohsn_common.baselines.base import RobotPolicy, Truth
from ohsn_common.sim.metrics import EpisodeRecord
from ohsn_common.sim.scenarios import Episode
from ohsn_common.sim.world import World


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
    crowd = world.crowd
    return Truth({int(i): bool(c) for i, c in zip(crowd.ids, crowd.cooperative, strict=False)})


def run_episode(
    policy: RobotPolicy, episode: Episode, method: str | None = None, trace: Trace | None = None
) -> EpisodeRecord:
    world = World(episode)
    sc = episode.scenario
    mc = sc.metrics
    policy.reset(truth_of(world) if policy.uses_truth else None)
    path = 0.0
    intrusion = frozen = human_hits = fallbacks = 0
    min_sep = math.inf
    horizons: list[int] = []
    solve_ms: list[float] = []
    if trace is not None:
        trace.add(world)
    info = None
    while not world.done:
        obs = world.observe()
        t0 = time.perf_counter()
        cmd = policy.act(world.robot, world.goal, obs)
        elapsed = (time.perf_counter() - t0) * 1e3
        stats = policy.step_stats()
        p0 = world.robot.position
        info = world.step(cmd)
        path += float(np.hypot(*(world.robot.position - p0)))
        min_sep = min(min_sep, info.min_surface_dist)
        human_hits += info.human_collisions
        surf = world.surface_distances()
        if surf.size and float(surf.min()) < mc.discomfort_dist:
            intrusion += 1
        far = float(np.hypot(*(world.robot.position - world.goal))) > mc.frozen_goal_dist
        if abs(world.robot.v) < mc.frozen_speed and far:
            frozen += 1
        if "horizon" in stats:
            horizons.append(int(stats["horizon"]))
        solve_ms.append(float(stats.get("solve_ms", elapsed)))
        fallbacks += int(bool(stats.get("fallback", False)))
        if trace is not None:
            trace.add(world, stats.get("plan"), stats.get("horizon"))
    assert info is not None
    return EpisodeRecord(
        method=method or policy.name,
        scenario=sc.name,
        seed=episode.base_seed,
        index=episode.index,
        outcome=info.outcome,
        time_s=world.t,
        path_length_m=path,
        steps=world.steps,
        intrusion_steps=intrusion,
        frozen_steps=frozen,
        min_separation_m=min_sep if math.isfinite(min_sep) else 99.0,
        human_collisions=human_hits,
        horizons=horizons,
        solve_ms=solve_ms,
        fallbacks=fallbacks,
    )
