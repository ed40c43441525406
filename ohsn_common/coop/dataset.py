"""Labelled windows for Stage I: simulator episodes with a mix of robot behaviours.

Inputs are only what the robot observed (occlusions and gaps included, with
masks); labels are the simulator's hidden cooperation flags. Every robot
behaviour treats all people alike (the MPC runs without cooperation), so how
close the robot came to someone carries no hint of their label. Episodes are
split into train / validation / test by episode, never by window. The set is
cached under .cache/ (never committed) and rebuilt from its config alone.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass

import numpy as np

from ohsn_common import paths
from ohsn_common.baselines.wander import WanderRobot
from ohsn_common.cluster import ON_THIS_HOST, Runner, run_jobs
from ohsn_common.coop.config import CoopDataConfig, CoopModelConfig
from ohsn_common.coop.features import TrackHistory, min_robot_distance
from ohsn_common.interfaces.policy import RobotPolicy
from ohsn_common.sim.config import Scenario
from ohsn_common.sim.scenarios import EPISODE_PROTOCOL, load_scenario, make_episode
from ohsn_common.sim.world import World

MAX_AGENTS = 21  # robot + 20 people; scenes with more visible people keep the nearest 20


def behaviour_policy(name: str, scenario, rng: np.random.Generator) -> RobotPolicy:
    if name == "orca":
        from ohsn_common.baselines.orca_robot import OrcaRobot

        return OrcaRobot(scenario)
    if name == "sf":
        from ohsn_common.baselines.social_force import SocialForceRobot

        return SocialForceRobot(scenario)
    if name == "mpc":
        from ohsn_common.mpc.policy import FixedHorizon, MpcPolicy, NoCoop

        return MpcPolicy(scenario, FixedHorizon(int(rng.integers(1, 11))), NoCoop())
    if name == "wander":
        return WanderRobot(rng)
    raise ValueError(f"unknown behaviour {name!r}")


@dataclass
class Scenes:
    """Padded arrays, one row per scene (a window ending at one step of one episode)."""

    feats: np.ndarray  # (S, L, A, F) float16
    mask: np.ndarray  # (S, L, A) bool, agent 0 = robot
    labels: np.ndarray  # (S, A-1) int8: 1 cooperative, 0 not, -1 padding
    min_dist: np.ndarray  # (S, A-1) float32: closest approach to the robot in the window
    episode: np.ndarray  # (S,) int32 global episode number
    scenario: np.ndarray  # (S,) int8 index into the data config's scenarios

    def __len__(self) -> int:
        return int(self.feats.shape[0])

    def select(self, rows: np.ndarray) -> Scenes:
        return Scenes(*(getattr(self, f)[rows] for f in self.__dataclass_fields__))


def scenes_from_episode(
    sc: Scenario, seed: int, index: int, behaviour: str, mcfg: CoopModelConfig, stride: int
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    episode = make_episode(sc, seed, index)
    world = World(episode)
    rng = np.random.default_rng([seed, index, 7])
    policy = behaviour_policy(behaviour, sc, rng)
    policy.reset()
    coop_of = dict(zip(world.crowd.ids.tolist(), world.crowd.cooperative.tolist()))
    hist = TrackHistory(mcfg)
    out = []
    while not world.done:
        obs = world.observe()
        hist.update(world.robot, obs)
        if len(obs) and hist.step % stride == 0:
            order = np.argsort(np.hypot(*(obs.pos - world.robot.position).T))[: MAX_AGENTS - 1]
            ids = obs.ids[order]
            win = hist.window(ids, world.robot)
            labels = np.array([coop_of[int(i)] for i in ids], dtype=np.int8)
            out.append((win.feats, win.mask, labels, min_robot_distance(win)))
        world.step(policy.act(world.robot, world.goal, obs))
    return out


def _pack(chunks, mcfg: CoopModelConfig) -> tuple[np.ndarray, ...]:
    s = len(chunks)
    L, A, F = mcfg.window, MAX_AGENTS, mcfg.n_features
    feats = np.zeros((s, L, A, F), np.float16)
    mask = np.zeros((s, L, A), bool)
    labels = np.full((s, A - 1), -1, np.int8)
    dist = np.full((s, A - 1), np.inf, np.float32)
    for r, (f, m, lab, d) in enumerate(chunks):
        n = f.shape[1]
        feats[r, :, :n], mask[r, :, :n] = f, m
        labels[r, : n - 1], dist[r, : n - 1] = lab, d
    return feats, mask, labels, dist


def _episode_job(args) -> tuple[int, int, tuple[np.ndarray, ...]]:
    si, sc, seed, index, behaviour, mcfg, stride = args
    chunks = scenes_from_episode(sc, seed, index, behaviour, mcfg, stride)
    return si, index, _pack(chunks, mcfg)


def generate(
    dcfg: CoopDataConfig,
    mcfg: CoopModelConfig,
    runner: Runner = ON_THIS_HOST,
    label: str = "episodes",
    scenarios: list[Scenario] | None = None,
) -> Scenes:
    """Scenes of `scenarios` (default: dcfg's, see scenario_list), indexed in that order."""
    if scenarios is None:
        scenarios = scenario_list(dcfg)
    jobs = []
    for si, sc in enumerate(scenarios):
        n_eps = (
            dcfg.recorded_episodes if sc.humans_source == "recorded" else dcfg.episodes_per_scenario
        )
        for index in range(n_eps):
            # The behaviour is a function of (seed, index) too: reproducible from the config.
            b = dcfg.behaviours[
                int(np.random.default_rng([dcfg.seed, si, index]).integers(len(dcfg.behaviours)))
            ]
            jobs.append((si, sc, dcfg.seed, index, b, mcfg, dcfg.stride))
    results, _ = run_jobs(_episode_job, jobs, runner, f"simulating {label}")
    parts = []
    for si, index, arrays in results:  # in job order, wherever they ran: the same set
        n = arrays[0].shape[0]
        episode = si * 100_000 + index
        parts.append((*arrays, np.full(n, episode, np.int32), np.full(n, si, np.int8)))
    return Scenes(*(np.concatenate([p[k] for p in parts]) for k in range(6)))


def scenario_list(dcfg: CoopDataConfig) -> list[Scenario]:
    """The simulated crowds by name, then the recorded scenes (restricted to their training
    span); without the ETH/UCY data the recorded part is left out, with a note."""
    import dataclasses
    import sys

    from ohsn_common.errors import ConfigError
    from ohsn_common.sim.scenarios import load_scenarios

    out = [load_scenario(name) for name in dcfg.scenarios]
    if dcfg.recorded:
        try:
            rec = load_scenarios(dcfg.recorded)
        except ConfigError as exc:
            print(f"note: no recorded people in the Stage I data ({exc})", file=sys.stderr)
            rec = []
        out += [dataclasses.replace(sc, recorded=dataclasses.replace(sc.recorded,
                span=dcfg.recorded_span)) for sc in rec]  # fmt: skip
    return out


def cache_key(dcfg: CoopDataConfig, mcfg: CoopModelConfig) -> str:
    from ohsn_common.coop.features import FEATURES

    blob = json.dumps(
        {
            "data": asdict(dcfg),
            "window": mcfg.window,
            "dt": mcfg.dt,
            "features": FEATURES,
            "episodes": EPISODE_PROTOCOL,
        },
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def load_or_generate(
    dcfg: CoopDataConfig, mcfg: CoopModelConfig, runner: Runner = ON_THIS_HOST
) -> Scenes:
    path = paths.cache("coop", f"scenes-{cache_key(dcfg, mcfg)}.npz")
    if path.exists():
        with np.load(path) as z:
            return Scenes(*(z[f] for f in Scenes.__dataclass_fields__))
    scenes = generate(dcfg, mcfg, runner)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **{f: getattr(scenes, f) for f in Scenes.__dataclass_fields__})
    return scenes


def split(scenes: Scenes, dcfg: CoopDataConfig) -> tuple[Scenes, Scenes, Scenes]:
    """Train / validation / test by episode (a random but seeded assignment)."""
    episodes = np.unique(scenes.episode)
    rng = np.random.default_rng(dcfg.seed)
    perm = rng.permutation(episodes)
    n_tr = math.floor(dcfg.split[0] * len(perm))
    n_va = math.floor(dcfg.split[1] * len(perm))
    parts = (perm[:n_tr], perm[n_tr : n_tr + n_va], perm[n_tr + n_va :])
    train, val, test = (scenes.select(np.isin(scenes.episode, p)) for p in parts)
    return train, val, test
