"""The CrowdNav-style world: a unicycle robot among ORCA or recorded humans.

`World.step(v, omega)` applies one command for one time step and reports
collision (swept over the step), success and timeout. `World.observe()` is
all a robot policy gets: the humans some sensor ray hits first, with stable
ids and velocities, or what a real tracker would make of them (sim/tracker.py:
noise, misses, false tracks, latency), never their goals or flags.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ohsn_common.maps.geometry import point_wall_distance, swept_disc_hits
from ohsn_common.sim.config import OBS_WALL_MARGIN, RobotConfig, Scenario
from ohsn_common.sim.geometry import count_swept_pair_collisions, swept_min_distances
from ohsn_common.sim.kinematics import unicycle_step
from ohsn_common.sim.routed import count_wall_contacts
from ohsn_common.sim.scenarios import Episode
from ohsn_common.sim.sensor import visible_mask, visible_mask_walls
from ohsn_common.sim.tracker import tracker_for
from ohsn_common.state import Command, Observation, RobotState


@dataclass(frozen=True)
class StepInfo:
    """What one step did. collision / success / timeout are the primary (swept) rule's
    events, set only at the step that decides it; crowdnav_outcome is the CrowdNav rule's
    outcome so far (contacts at step instants only, timeout at t >= time_limit - 1)."""

    t: float  # s, time after the step
    collision: bool
    success: bool
    timeout: bool
    min_surface_dist: (
        float  # m, robot surface to nearest present human surface, swept over the step
    )
    human_collisions: int  # human-human pairs that touched during the step
    crowdnav_outcome: str = "running"
    wall_collision: bool = False  # the robot's disc touched a wall during the step (swept)
    human_wall_contacts: int = 0  # people whose disc touched a wall during the step

    @property
    def done(self) -> bool:
        return self.collision or self.wall_collision or self.success or self.timeout

    @property
    def outcome(self) -> str:
        if self.collision:
            return "collision"  # a person touched in the same step as a wall counts as a person
        if self.wall_collision:
            return "wall_collision"
        if self.success:
            return "success"
        if self.timeout:
            return "timeout"
        return "running"


def apply_limits(cmd: Command, v_prev: float, rc: RobotConfig, dt: float) -> Command:
    """Clip a command to the robot's speed, turn-rate and acceleration limits."""
    dv = rc.accel_max * dt
    v = float(np.clip(cmd.v, v_prev - dv, v_prev + dv))
    v = float(np.clip(v, rc.v_min, rc.v_max))
    w = float(np.clip(cmd.omega, -rc.omega_max, rc.omega_max))
    return Command(v, w)


class World:
    def __init__(self, episode: Episode) -> None:
        self.episode = episode
        self.scenario: Scenario = episode.scenario
        sc = self.scenario
        x, y, th = episode.robot_start
        self.robot = RobotState(float(x), float(y), float(th), 0.0, 0.0)
        self.goal = np.asarray(episode.goal, dtype=float)
        self.crowd = episode.crowd
        self.t = 0.0
        self.steps = 0
        self.done = False  # the primary (swept) rule has decided the episode
        self.outcome = "running"  # primary rule
        self.crowdnav_outcome = "running"
        self._robot_vel = np.zeros(2)
        self._tracker = tracker_for(episode)  # None: perfect sensing, the visible truth
        self._fov = math.radians(sc.sensor.fov_deg)
        self._swept = np.empty(self.crowd.n)
        self.walls = episode.walls
        self._segs = episode.walls.segments

    # Walls within this of the robot travel in the observation (sensor range + this margin).
    WALL_MARGIN = OBS_WALL_MARGIN  # m

    # -- what the robot senses -------------------------------------------------
    def visible(self) -> np.ndarray:
        sc = self.scenario
        if self._segs.shape[0]:
            return visible_mask_walls(
                self.robot.position,
                self.robot.theta,
                self.crowd.pos,
                self.crowd.radius,
                self.crowd.present,
                sc.sensor.range,
                self._fov,
                sc.sensor.n_rays,
                self._segs,
            )
        return visible_mask(
            self.robot.position,
            self.robot.theta,
            self.crowd.pos,
            self.crowd.radius,
            self.crowd.present,
            sc.sensor.range,
            self._fov,
            sc.sensor.n_rays,
        )

    def observe(self) -> Observation:
        """The Tracks of this step. Perfect sensing: the visible truth. Otherwise the tracker
        model's output (sim/tracker.py), computed once per step: calling again within a step
        returns the same tracks and moves none of the tracker's random streams."""
        if self._tracker is not None:
            obs = self._tracker.observe(self.steps, self.t, self.robot, self.crowd, self.visible)
        else:
            mask = self.visible()
            obs = Observation(
                t=self.t,
                ids=self.crowd.ids[mask].copy(),
                pos=self.crowd.pos[mask].copy(),
                vel=self.crowd.vel[mask].copy(),
            )
        if not self._segs.shape[0]:
            return obs
        near = self.walls.near(self.robot.position, self.scenario.sensor.range + self.WALL_MARGIN)
        return dataclasses.replace(obs, walls=near)

    # -- dynamics ----------------------------------------------------------------
    @property
    def finished(self) -> bool:
        """Both collision rules have decided. After a swept contact that no step instant saw,
        the episode runs on (for the CrowdNav rule only) until this is true."""
        return self.done and self.crowdnav_outcome != "running"

    def step(self, cmd: Command) -> StepInfo:
        if self.finished:
            raise RuntimeError("episode is over; build a new World")
        sc = self.scenario
        rc = sc.robot
        cmd = apply_limits(cmd, self.robot.v, rc, sc.dt)
        r0 = self.robot.position
        x, y, th = unicycle_step(
            self.robot.x, self.robot.y, self.robot.theta, cmd.v, cmd.omega, sc.dt
        )
        r1 = np.array([x, y])

        h0 = self.crowd.pos.copy()
        present0 = self.crowd.present.copy()
        self.crowd.step(r0, self._robot_vel)
        h1 = self.crowd.pos
        present = self.crowd.present
        # Someone who just entered a recorded scene has no start-of-step position.
        h0 = np.where(present0[:, None], h0, h1)

        self.robot = RobotState(x, y, th, cmd.v, cmd.omega)
        self._robot_vel = (r1 - r0) / sc.dt
        self.t = (self.steps + 1) * sc.dt
        self.steps += 1

        swept = self._swept
        swept_min_distances(r0, r1, h0, h1, swept)
        radii = self.crowd.radius + rc.radius
        surface = np.where(present, swept - radii, np.inf)
        min_surface = float(surface.min()) if surface.size else math.inf
        instant = np.where(present, np.hypot(*(h1 - r1).T) - radii, np.inf)
        touching_now = bool(instant.size and instant.min() < 0.0)
        reached = float(np.hypot(*(r1 - self.goal))) < rc.goal_tolerance
        open_ = not self.done
        collision = open_ and min_surface < 0.0
        wall_hit = bool(self._segs.shape[0]) and swept_disc_hits(r0, r1, rc.radius, self._segs)
        wall = open_ and not collision and wall_hit
        success = open_ and not collision and not wall and reached
        timeout = open_ and not (collision or wall or success) and self.steps >= sc.max_steps
        self._crowdnav(touching_now, reached, r1)
        human_hits = count_swept_pair_collisions(h0, h1, self.crowd.radius, present & present0)
        info = StepInfo(
            self.t,
            collision,
            success,
            timeout,
            min_surface,
            human_hits,
            self.crowdnav_outcome,
            wall,
            self._human_wall_contacts(h0, h1, present),
        )
        if info.done:
            self.done = True
            self.outcome = info.outcome
        return info

    def _crowdnav(self, touching_now: bool, reached: bool, r1: np.ndarray) -> None:
        """CrowdNav's order: its earlier time limit first, then contact, then the goal."""
        if self.crowdnav_outcome != "running":
            return
        sc = self.scenario
        if self.t >= sc.time_limit - 1.0 - 1e-9:
            self.crowdnav_outcome = "timeout"
        elif touching_now:
            self.crowdnav_outcome = "collision"
        elif self._segs.shape[0] and (
            point_wall_distance(float(r1[0]), float(r1[1]), self._segs) < sc.robot.radius
        ):
            self.crowdnav_outcome = "wall_collision"
        elif reached:
            self.crowdnav_outcome = "success"

    def _human_wall_contacts(self, h0: np.ndarray, h1: np.ndarray, present: np.ndarray) -> int:
        """People whose disc touched a wall this step (the simulator's sanity, like human_hits)."""
        if not self._segs.shape[0]:
            return 0
        return int(count_wall_contacts(h0, h1, self.crowd.radius, present, self._segs))

    def wall_distance(self) -> float:
        """Robot surface to the nearest wall (inf in the open plane)."""
        if not self._segs.shape[0]:
            return math.inf
        p = self.robot.position
        return (
            point_wall_distance(float(p[0]), float(p[1]), self._segs) - self.scenario.robot.radius
        )

    def surface_distances(self) -> np.ndarray:
        """Robot-surface to human-surface distance of every present human (truth, for metrics)."""
        d = np.hypot(*(self.crowd.pos - self.robot.position).T) - self.crowd.radius
        d = d - self.scenario.robot.radius
        return np.where(self.crowd.present, d, np.inf)
