"""Scenarios: the built-in crowds of Table I, TOML files, recorded scenes; episode generation.

An episode is fully determined by (base seed, scenario name, episode index):
the same initial state, cooperation flags and human random streams for every
method, so that methods are compared on identical crowds.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ohsn_common.dataconf import from_dict, load_toml
from ohsn_common.errors import ConfigError
from ohsn_common.sim.config import HumanConfig, Scenario
from ohsn_common.sim.crowd import OrcaCrowd
from ohsn_common.sim.recorded import RecordedCrowd, load_recording

BUILTIN: dict[str, Scenario] = {
    "low": Scenario(name="low", humans=HumanConfig(cooperative=0, non_cooperative=20)),
    "mid": Scenario(name="mid", humans=HumanConfig(cooperative=5, non_cooperative=15)),
    "high": Scenario(name="high", humans=HumanConfig(cooperative=10, non_cooperative=10)),
}


def load_scenario(spec: str) -> Scenario:
    """A built-in name, a TOML scenario file, or an ETH/UCY .txt file (recorded humans)."""
    if spec in BUILTIN:
        return BUILTIN[spec]
    path = Path(spec)
    if path.suffix == ".txt":
        return _recorded_scenario(path.stem, path)
    if path.suffix == ".toml":
        return scenario_from_toml(path)
    raise ConfigError(
        f"unknown scenario {spec!r}: use one of {', '.join(BUILTIN)}, a .toml scenario file "
        "or an ETH/UCY .txt trajectory file"
    )


def scenario_from_toml(path: Path) -> Scenario:
    data = load_toml(path)
    data.setdefault("name", path.stem)
    scenario = from_dict(Scenario, data, path="")
    if scenario.humans_source == "recorded":
        file = Path(scenario.recorded.file)
        if not file.is_absolute():
            file = (path.parent / file).resolve()
        if not file.exists():
            raise ConfigError(f"{path}: recorded.file: no such file {file}")
        scenario = dataclasses.replace(
            scenario, recorded=dataclasses.replace(scenario.recorded, file=str(file))
        )
    return scenario


def _recorded_scenario(name: str, file: Path) -> Scenario:
    if not file.exists():
        raise ConfigError(f"{file}: no such trajectory file")
    base = Scenario()
    return dataclasses.replace(
        base,
        name=name,
        humans_source="recorded",
        recorded=dataclasses.replace(base.recorded, file=str(file.resolve())),
    )


def episode_seed(base_seed: int, scenario_name: str, index: int) -> np.random.SeedSequence:
    # crc32, not hash(): Python salts str hashes per process.
    return np.random.SeedSequence([base_seed, zlib.crc32(scenario_name.encode()), index])


@dataclass
class Episode:
    """Everything a world needs to start; built once, identical for every method."""

    scenario: Scenario
    base_seed: int
    index: int
    robot_start: np.ndarray  # (x, y, theta)
    goal: np.ndarray  # (2,)
    crowd: OrcaCrowd | RecordedCrowd
    noise_rng: np.random.Generator


def make_episode(scenario: Scenario, base_seed: int, index: int) -> Episode:
    ss = episode_seed(base_seed, scenario.name, index)
    init_ss, noise_ss, humans_ss = ss.spawn(3)
    rng = np.random.default_rng(init_ss)
    if scenario.humans_source == "recorded":
        start, goal, crowd = _recorded_episode(scenario, rng)
    else:
        start, goal = _robot_start_goal(scenario, rng)
        crowd = _orca_crowd(scenario, rng, start, goal, humans_ss)
    heading = math.atan2(goal[1] - start[1], goal[0] - start[0])
    return Episode(
        scenario=scenario,
        base_seed=base_seed,
        index=index,
        robot_start=np.array([start[0], start[1], heading]),
        goal=goal,
        crowd=crowd,
        noise_rng=np.random.default_rng(noise_ss),
    )


def _robot_start_goal(
    scenario: Scenario, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    sp = scenario.spawn
    for _ in range(10_000):
        start = rng.uniform(-sp.arena_half, sp.arena_half, 2)
        goal = rng.uniform(-sp.arena_half, sp.arena_half, 2)
        if np.linalg.norm(goal - start) >= sp.min_start_goal_dist:
            return start, goal
    raise ConfigError("spawn: cannot place robot start and goal min_start_goal_dist apart")


def _orca_crowd(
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


def _recorded_episode(
    scenario: Scenario, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, RecordedCrowd]:
    rec = load_recording(scenario.recorded.file, scenario.dt)
    rc = scenario.recorded
    horizon = min(scenario.max_steps, max(rec.n_steps - 1, 1))
    last_start = max(rec.n_steps - horizon, 1)
    occupied = rec.pos[rec.present]
    span = occupied.max(axis=0) - occupied.min(axis=0)
    # Small scenes (ETH hotel is ~7 m wide) cannot fit an 8 m trip: use 60 % of the diagonal.
    min_dist = min(rc.min_start_goal_dist, 0.6 * float(np.hypot(*span)))
    for _ in range(10_000):
        k0 = int(rng.integers(0, last_start))
        window_present = rec.present[k0 : k0 + horizon]
        pts = rec.pos[k0 : k0 + horizon][window_present]
        if pts.shape[0] < 2:
            continue
        start = pts[rng.integers(pts.shape[0])]
        goal = pts[rng.integers(pts.shape[0])]
        if np.linalg.norm(goal - start) < min_dist:
            continue
        here = rec.pos[k0][rec.present[k0]]
        if here.size and np.min(np.linalg.norm(here - start, axis=1)) < rc.start_clearance:
            continue
        return start.copy(), goal.copy(), RecordedCrowd(rec, k0, scenario.humans.radius)
    raise ConfigError(f"{rc.file}: cannot find a robot start and goal in the recorded scene")
