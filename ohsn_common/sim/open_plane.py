"""The open plane's draw (CrowdNav's circle crossing): robot start and goal in the arena,
humans on the circle. Moved here unchanged from scenarios.py: every open-plane episode is
drawn by exactly this code, so its episodes stay bit-identical."""

from __future__ import annotations

import math

import numpy as np

from ohsn_common.errors import ConfigError
from ohsn_common.sim.config import Scenario
from ohsn_common.sim.crowd import OrcaCrowd


def robot_start_goal(scenario: Scenario, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    sp = scenario.spawn
    for _ in range(10_000):
        start = rng.uniform(-sp.arena_half, sp.arena_half, 2)
        goal = rng.uniform(-sp.arena_half, sp.arena_half, 2)
        if np.linalg.norm(goal - start) >= sp.min_start_goal_dist:
            return start, goal
    raise ConfigError("spawn: cannot place robot start and goal min_start_goal_dist apart")


def orca_crowd(
    scenario: Scenario,
    rng: np.random.Generator,
    start: np.ndarray,
    goal: np.ndarray,
    humans_ss: np.random.SeedSequence,
) -> OrcaCrowd:
    hc = scenario.humans
    sp = scenario.spawn
    r = hc.radius
    need = 2 * r + sp.clearance
    need_robot = r + scenario.robot.radius + sp.clearance
    starts: list[np.ndarray] = []
    goals: list[np.ndarray] = []
    for _ in range(hc.count):
        for _attempt in range(10_000):
            a = rng.uniform(0.0, 2.0 * math.pi)
            ring = np.array([math.cos(a), math.sin(a)]) * sp.circle_radius
            p = ring + rng.uniform(-sp.noise, sp.noise, 2)
            g = -ring + rng.uniform(-sp.noise, sp.noise, 2)
            ok_p = all(np.linalg.norm(p - q) >= need for q in starts)
            ok_g = all(np.linalg.norm(g - q) >= need for q in goals)
            ok_robot = (
                np.linalg.norm(p - start) >= need_robot and np.linalg.norm(p - goal) >= need_robot
            )
            if ok_p and ok_g and ok_robot:
                starts.append(p)
                goals.append(g)
                break
        else:
            raise ConfigError(
                f"humans: cannot place {hc.count} humans on a circle of radius "
                f"{sp.circle_radius} m without overlap; use fewer humans or a larger spawn.circle_radius"
            )
    if hc.v_pref_range:
        v_pref = rng.uniform(hc.v_pref_range[0], hc.v_pref_range[1], hc.count)
    else:
        v_pref = np.full(hc.count, hc.v_pref)
    # Which humans cooperate is drawn, not positional, so ids carry no label.
    coop = np.zeros(hc.count, dtype=bool)
    coop[rng.permutation(hc.count)[: hc.cooperative]] = True
    goal_rngs = [np.random.default_rng(s) for s in humans_ss.spawn(hc.count)]
    return OrcaCrowd(
        scenario,
        np.array(starts).reshape(-1, 2),
        np.array(goals).reshape(-1, 2),
        v_pref,
        coop,
        goal_rngs,
    )
