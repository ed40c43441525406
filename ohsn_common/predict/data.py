"""Logs of what a robot observed and where the people really went, for evaluating and training
predictors: simulator episodes (with occlusion, driven by a robot) and recorded ETH/UCY scenes
(everyone present is observed; recorded people ignore robots anyway).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ohsn_common.cluster import Runner, run_jobs
from ohsn_common.interfaces.policy import RobotPolicy
from ohsn_common.sim.config import Scenario
from ohsn_common.sim.recorded import Recording
from ohsn_common.sim.scenarios import make_episode, recording_of
from ohsn_common.sim.world import World
from ohsn_common.state import Observation, RobotState

FAR = np.array([1e4, 1e4])  # where a robot that is not in a recorded scene stands


@dataclass
class TrackLog:
    """One episode or scene: per step what was observed, and every person's true position."""

    name: str
    dt: float
    robot: list[RobotState] = field(default_factory=list)
    obs: list[Observation] = field(default_factory=list)
    coop: list[np.ndarray] = field(default_factory=list)  # true flags of obs' people (labels)
    ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # every person
    truth: list[np.ndarray] = field(default_factory=list)  # (N, 2) per step
    present: list[np.ndarray] = field(default_factory=list)  # (N,) per step

    def future(self, k: int, ids: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray]:
        """True positions (n, steps+1, 2) of `ids` from step k, and whether all are known."""
        col = {int(i): j for j, i in enumerate(self.ids)}
        # A track the tracker made up (a false track, a person under a new id) has no truth.
        known = np.array([int(i) in col for i in ids], dtype=bool)
        rows = np.array([col.get(int(i), 0) for i in ids], dtype=np.int64)
        end = min(k + steps + 1, len(self.truth))
        pos = np.stack([self.truth[j][rows] for j in range(k, end)], axis=1)
        ok = np.asarray(np.stack([self.present[j][rows] for j in range(k, end)], 1).all(axis=1))
        ok &= known
        if end - k < steps + 1:
            ok[:] = False
            pos = np.concatenate([pos, np.repeat(pos[:, -1:], steps + 1 - (end - k), 1)], 1)
        return pos, ok

    def robot_path(self, k: int, steps: int) -> np.ndarray:
        """The robot's realised positions from step k (what it planned, at best)."""
        idx = np.minimum(np.arange(k, k + steps + 1), len(self.robot) - 1)
        return np.array([self.robot[j].position for j in idx])


@dataclass(frozen=True)
class LogJob:
    """One simulated episode to log, driven by the ORCA robot or a wandering one."""

    scenario: Scenario
    seed: int
    index: int
    robot: str = "orca"  # or "wander"


def log_of(job: LogJob) -> TrackLog:
    from ohsn_common.baselines.orca_robot import OrcaRobot
    from ohsn_common.baselines.wander import WanderRobot

    robot: RobotPolicy = (
        OrcaRobot(job.scenario)
        if job.robot == "orca"
        else WanderRobot(np.random.default_rng([job.seed, job.index]))
    )
    return simulated_log(job.scenario, job.seed, job.index, robot)


def simulated_logs(jobs: list[LogJob], runner: Runner, label: str) -> list[TrackLog]:
    """The logs of `jobs`, in their order, wherever `runner` runs them."""
    logs, _ = run_jobs(log_of, jobs, runner, label)
    return logs


def simulated_log(sc: Scenario, seed: int, index: int, policy) -> TrackLog:
    """An episode of `policy` in `sc` (to the end of both collision rules), the observations
    as the robot's track filter gives them (as they are for the simulator's perfect sensing)."""
    world = World(make_episode(sc, seed, index))
    from ohsn_common.interfaces.episode import truth_of
    from ohsn_common.tracking.config import for_sensor
    from ohsn_common.tracking.filter import TrackFilter

    policy.reset(truth_of(world) if policy.uses_truth else None)
    tracks = TrackFilter(for_sensor(sc.sensor))
    log = TrackLog(f"{sc.name}#{index}", sc.dt, ids=world.crowd.ids.copy())
    while True:
        obs = tracks.step(world.observe(), world.robot)
        log.robot.append(world.robot)
        log.obs.append(obs)
        flags = dict(zip(world.crowd.ids.tolist(), world.crowd.cooperative.tolist()))
        log.coop.append(np.array([flags.get(int(i), False) for i in obs.ids], dtype=bool))
        log.truth.append(world.crowd.pos.copy())
        log.present.append(world.crowd.present.copy())
        if world.finished:
            break
        world.step(policy.act(world.robot, world.goal, obs))
    return log


def recorded_log(sc: Scenario, first: float = 0.0, last: float = 1.0) -> TrackLog:
    """A time slice [first, last) (fractions of the recording) with everyone present observed."""
    rec: Recording = recording_of(sc)
    k0, k1 = int(first * rec.n_steps), int(last * rec.n_steps)
    log = TrackLog(f"{sc.name}[{first:.2f}:{last:.2f}]", rec.dt, ids=rec.ids.copy())
    robot = RobotState(float(FAR[0]), float(FAR[1]), 0.0, 0.0, 0.0)
    for k in range(k0, k1):
        here = rec.present[k]
        log.robot.append(robot)
        log.obs.append(Observation(k * rec.dt, rec.ids[here], rec.pos[k][here], rec.vel[k][here]))
        log.coop.append(np.zeros(int(here.sum()), dtype=bool))
        log.truth.append(rec.pos[k])
        log.present.append(here)
    return log
