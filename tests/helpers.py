"""Hand-built worlds for tests: a few humans placed exactly where a test needs them."""

from __future__ import annotations

import dataclasses

import numpy as np

from ohsn_common.sim.config import HumanConfig, Scenario
from ohsn_common.sim.crowd import OrcaCrowd
from ohsn_common.sim.scenarios import Episode


def hand_episode(
    robot_start: tuple[float, float, float],
    goal: tuple[float, float],
    humans: list[tuple[float, float]],
    human_goals: list[tuple[float, float]] | None = None,
    cooperative: list[bool] | None = None,
    scenario: Scenario | None = None,
    v_pref: float = 1.0,
) -> Episode:
    n = len(humans)
    coop = cooperative if cooperative is not None else [False] * n
    base = scenario or Scenario(name="hand")
    sc = dataclasses.replace(
        base,
        humans=dataclasses.replace(
            base.humans if scenario else HumanConfig(),
            cooperative=int(sum(coop)),
            non_cooperative=n - int(sum(coop)),
            goal_change_prob=0.0,
        ),
    )
    pos = np.array(humans, dtype=float).reshape(-1, 2)
    goals = np.array(human_goals if human_goals is not None else humans, dtype=float).reshape(-1, 2)
    rngs = [np.random.default_rng(i) for i in range(n)]
    crowd = OrcaCrowd(sc, pos, goals, np.full(n, v_pref), np.array(coop, bool), rngs)
    return Episode(
        scenario=sc,
        base_seed=0,
        index=0,
        robot_start=np.array(robot_start, dtype=float),
        goal=np.array(goal, dtype=float),
        crowd=crowd,
        noise_rng=np.random.default_rng(0),
    )
