"""The simulated people tracker: what a real one reports, made from the world's truth.

`World.observe()` hands this model the truth of each step (who is present,
where, how fast, whom the sensor's rays see) and gets back the `Observation`
a real tracker would publish: noisy (white or Gauss-Markov), late
(`latency_s`), incomplete (misses, a birth delay, lost tracks), with false
tracks and identity switches. The fields are `SensorConfig`'s; the values of
real trackers are in docs/sensing.md and the presets in `sim/sensing.py`.

Seeding: each effect draws from its own stream, spawned from the episode's
tracker seed (episode seed + sensor content, `scenarios.make_episode`), and
draws the same numbers every step whatever the robot does (noise for every
person, not just the visible ones; ghost births from a Poisson count), so
every method meets the same noisy tracks and switching one effect on leaves
the others' numbers as they were.

Time stamps: the content delivered at step t describes the world at
t - latency_s, but `Observation.t` stays t, the delivery time. The services pair
a Tracks message with the Odometry of equal `t` (services/mpc), so a stamp of
t - latency would find no odometry. A consumer that wants the content's time
subtracts `latency_s` itself (the track filter may).

Ids: people keep their own ids while tracked; ids the tracker makes up (false
tracks, and people whose track was lost and who are tracked anew) start at
`MADE_UP_ID_BASE`, above every real id, so they never collide with one. A detector without
a tracker (`detections`) reports no ids at all: every id is then the nearest-neighbour
tracker's (the ROS bridge's, for a PoseArray), from `MADE_UP_ID_BASE`, and so is every
velocity.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from ohsn_common.association import NearestNeighbourTracker
from ohsn_common.errors import ConfigError
from ohsn_common.sim.config import SensorConfig
from ohsn_common.state import Observation, RobotState

if TYPE_CHECKING:
    from ohsn_common.sim.scenarios import Episode

MADE_UP_ID_BASE = 1_000_000  # false tracks get even ids from here, re-born tracks odd ones
SPEED_CAP = 19.9  # m/s: reported speeds stay inside the Tracks schema (|vel| <= 20)
_GHOST_MIN_RANGE = 0.5  # m: a false track is never born inside the robot
_STREAMS = ("position", "velocity", "miss", "switch", "ghost")


class CrowdTruth(Protocol):
    """What the tracker reads of a crowd (OrcaCrowd and RecordedCrowd both have it)."""

    ids: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    present: np.ndarray


@dataclass
class _Frame:
    """What the tracker concluded at one world step, before latency shifts it."""

    step: int
    t: float
    pos: np.ndarray  # (n, 2) truth at this step, for interpolation
    vel: np.ndarray  # (n, 2)
    present: np.ndarray  # (n,)
    who: np.ndarray  # indices of the people reported
    ids: np.ndarray  # their reported ids
    pos_err: np.ndarray  # (k, 2) m
    vel_err: np.ndarray  # (k, 2) m/s
    ghost_ids: np.ndarray
    ghost_pos: np.ndarray  # (g, 2)
    ghost_vel: np.ndarray  # (g, 2)


@dataclass
class _Ghosts:
    """The false tracks alive (reported only while inside the field of view)."""

    ids: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    life: np.ndarray  # steps left

    @classmethod
    def none(cls) -> _Ghosts:
        return cls(np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, int))


class Tracker:
    """One episode's tracker. `observe(step, ...)` is called at most once per step in effect:
    a repeated call within a step returns the same observation (the streams do not move)."""

    def __init__(
        self,
        sensor: SensorConfig,
        dt: float,
        real_ids: np.ndarray,
        seed: np.random.SeedSequence,
        clutter: np.ndarray | None = None,
    ) -> None:
        if real_ids.size and int(real_ids.max()) >= MADE_UP_ID_BASE:
            raise ConfigError(
                f"person ids must be below {MADE_UP_ID_BASE} (the tracker's own ids start there)"
            )
        self.sensor = sensor
        self.dt = dt
        n = real_ids.size
        self._rng = dict(zip(_STREAMS, (np.random.default_rng(s) for s in seed.spawn(5))))
        tau = sensor.noise_corr_s
        self._rho = math.exp(-dt / tau) if tau > 0 else 0.0
        self._e_pos = np.zeros((n, 2))  # unit-variance AR(1) states, scaled at use
        self._e_vel = np.zeros((n, 2))
        self._streak = np.zeros(n, int)  # consecutive detected steps
        self._confirmed = np.zeros(n, bool)
        self._ever = np.zeros(n, bool)  # tracked before: a re-birth takes a new id
        self._last_det = np.full(n, -(10**9))
        self._rid = real_ids.astype(np.int64).copy()
        self._close: set[tuple[int, int]] = set()
        self._ghosts = _Ghosts.none()
        self._n_ghosts = self._n_reborn = 0
        # Hook for static clutter (walls, furniture): false tracks not born beside a person
        # are born at one of these points in view, when there is one (see _free_ghosts).
        self.clutter = np.zeros((0, 2)) if clutter is None else np.asarray(clutter, float)
        self._frames: deque[_Frame] = deque(maxlen=math.ceil(sensor.latency_s / dt) + 2)
        self._step = -1
        self._cache: Observation | None = None
        self._associate = NearestNeighbourTracker() if sensor.detections else None

    # -- the one entry point ------------------------------------------------------------
    def observe(
        self,
        step: int,
        t: float,
        robot: RobotState,
        crowd: CrowdTruth,
        visible: Callable[[], np.ndarray],
    ) -> Observation:
        """The Tracks delivered at world step `step` (time t), the robot at `robot`.

        Steps the world took without an observe() are caught up with the current truth
        (their draws are made all the same, so the streams stay aligned)."""
        if step < self._step:
            raise RuntimeError("the tracker only moves forward in time")
        if step > self._step:
            vis = visible()
            for s in range(self._step + 1, step + 1):
                self._frames.append(self._update(s, robot, crowd, vis))
            self._step = step
            self._cache = self._deliver(t)
        assert self._cache is not None
        c = self._cache
        return Observation(c.t, c.ids.copy(), c.pos.copy(), c.vel.copy())

    # -- one step of the tracker --------------------------------------------------------
    def _update(
        self, step: int, robot: RobotState, crowd: CrowdTruth, visible: np.ndarray
    ) -> _Frame:
        sens = self.sensor
        n = self._rid.size
        detected = visible & crowd.present
        if sens.miss_prob > 0:
            detected &= self._rng["miss"].random(n) >= sens.miss_prob
        reported = self._confirm(step, detected)
        if sens.id_switch_prob > 0:
            self._switch_ids(crowd.pos, reported, self._rng["switch"].random(n))
        who = np.flatnonzero(reported)
        pos_err, vel_err = self._errors(crowd.pos, robot, who)
        g = self._step_ghosts(robot, crowd, who) if sens.ghost_rate > 0 else _Ghosts.none()
        return _Frame(step, step * self.dt, crowd.pos.copy(), crowd.vel.copy(),
                      crowd.present.copy(), who, self._rid[who].copy(), pos_err, vel_err,
                      g.ids, g.pos, g.vel)  # fmt: skip

    def _confirm(self, step: int, detected: np.ndarray) -> np.ndarray:
        """Track births (after birth_delay_steps withheld detections) and losses (undetected
        for longer than reacquire_s); who is reported this step."""
        sens = self.sensor
        self._streak = np.where(detected, self._streak + 1, 0)
        undetected_s = (step - self._last_det) * self.dt
        lost = self._confirmed & ~detected & (undetected_s > sens.reacquire_s + 1e-9)
        self._confirmed &= ~lost
        born = ~self._confirmed & detected & (self._streak > sens.birth_delay_steps)
        for j in np.flatnonzero(born & self._ever):
            # A real tracker cannot know a lost person when they come back: a new id.
            self._rid[j] = MADE_UP_ID_BASE + 2 * self._n_reborn + 1
            self._n_reborn += 1
        self._confirmed |= born
        self._ever |= born
        self._last_det = np.where(detected, step, self._last_det)
        return self._confirmed & detected

    def _switch_ids(self, pos: np.ndarray, reported: np.ndarray, u: np.ndarray) -> None:
        """Two reported people whose centres come within id_switch_dist (and were not
        already that close) swap ids with probability id_switch_prob. The pair's draw is
        (u_i + u_j) mod 1: uniform, pairwise independent, one number per person per step."""
        sens = self.sensor
        who = np.flatnonzero(reported)
        close: set[tuple[int, int]] = set()
        if who.size >= 2:
            p = pos[who]
            d = np.hypot(*(p[:, None, :] - p[None, :, :]).transpose(2, 0, 1))
            a, b = np.nonzero(np.triu(d < sens.id_switch_dist, 1))
            close = {(int(who[i]), int(who[j])) for i, j in zip(a, b)}
        for i, j in sorted(close - self._close):
            if (u[i] + u[j]) % 1.0 < sens.id_switch_prob:
                self._rid[i], self._rid[j] = self._rid[j], self._rid[i]
        self._close = close

    def _errors(
        self, pos: np.ndarray, robot: RobotState, who: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Position and velocity errors of the people reported: AR(1) states advanced for
        everyone (same draws whatever the robot sees), scaled by distance."""
        sens = self.sensor
        rho, k = self._rho, math.sqrt(1.0 - self._rho**2)
        out = []
        for name, e, std in (("position", self._e_pos, sens.position_noise),
                             ("velocity", self._e_vel, sens.velocity_noise)):  # fmt: skip
            if std > 0:
                e *= rho
                e += k * self._rng[name].standard_normal(e.shape)
            out.append(e[who] * std)
        if sens.noise_range_gain > 0 and who.size:
            dist = np.hypot(*(pos[who] - robot.position).T)
            grow = (1.0 + sens.noise_range_gain * dist)[:, None]
            out = [x * grow for x in out]
        return out[0], out[1]

    # -- false tracks -------------------------------------------------------------------
    def _step_ghosts(self, robot: RobotState, crowd: CrowdTruth, who: np.ndarray) -> _Ghosts:
        """Age and move the false tracks, add this step's births; those in view."""
        sens, dt, rng = self.sensor, self.dt, self._rng["ghost"]
        g = self._ghosts
        alive = g.life > 1
        g = _Ghosts(g.ids[alive], g.pos[alive] + dt * g.vel[alive], g.vel[alive], g.life[alive] - 1)
        mean_life = max(1.0, sens.ghost_life_s / dt)  # steps
        # Births at ghost_rate / mean_life per step keep ghost_rate false tracks alive.
        k = int(rng.poisson(sens.ghost_rate / mean_life))
        if k:
            u = rng.random((k, 6))
            life = self._geometric(u[:, 0], 1.0 / mean_life)
            near = (u[:, 1] < sens.ghost_near_people) & (who.size > 0)
            pos, vel = self._free_ghosts(robot, u)
            if near.any():
                anchor = who[np.minimum((u[near, 2] * who.size).astype(int), who.size - 1)]
                off = 0.4 + 0.6 * u[near, 3]
                ang = 2.0 * math.pi * u[near, 4]
                pos[near] = crowd.pos[anchor] + off[:, None] * np.c_[np.cos(ang), np.sin(ang)]
                vel[near] = crowd.vel[anchor]  # a shadow of the person (a split track)
            ids = MADE_UP_ID_BASE + 2 * (self._n_ghosts + np.arange(k, dtype=np.int64))
            self._n_ghosts += k
            g = _Ghosts(
                np.r_[g.ids, ids], np.r_[g.pos, pos], np.r_[g.vel, vel], np.r_[g.life, life]
            )
        self._ghosts = g
        seen = self._in_view(robot, g.pos)
        return _Ghosts(g.ids[seen], g.pos[seen], g.vel[seen], g.life[seen])

    @staticmethod
    def _geometric(u: np.ndarray, p: float) -> np.ndarray:
        """Lifetimes in steps >= 1 with mean 1/p, by inverting the geometric CDF."""
        if p >= 1.0:
            return np.ones(u.size, int)
        return 1 + np.floor(np.log1p(-u) / math.log1p(-p)).astype(int)

    def _free_ghosts(self, robot: RobotState, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """False tracks not tied to a person: at a clutter point in view when there is one
        (static), else uniform over the area in view, drifting at up to ghost_speed."""
        sens = self.sensor
        fov = math.radians(sens.fov_deg)
        r2 = _GHOST_MIN_RANGE**2 + u[:, 2] * (sens.range**2 - _GHOST_MIN_RANGE**2)
        ang = robot.theta + fov * (u[:, 3] - 0.5)
        pos = robot.position + np.sqrt(r2)[:, None] * np.c_[np.cos(ang), np.sin(ang)]
        speed = sens.ghost_speed * u[:, 4]
        head = 2.0 * math.pi * u[:, 5]
        vel = speed[:, None] * np.c_[np.cos(head), np.sin(head)]
        if self.clutter.size:
            spots = self.clutter[self._in_view(robot, self.clutter)]
            if spots.size:
                pick = np.minimum((u[:, 2] * len(spots)).astype(int), len(spots) - 1)
                pos, vel = spots[pick].copy(), np.zeros_like(vel)
        return pos, vel

    def _in_view(self, robot: RobotState, pts: np.ndarray) -> np.ndarray:
        """Within range and field of view (no occlusion test: a false track has no body)."""
        rel = pts - robot.position
        inside = np.hypot(*rel.T) <= self.sensor.range
        if self.sensor.fov_deg < 360.0:
            bearing = np.arctan2(rel[:, 1], rel[:, 0]) - robot.theta
            bearing = (bearing + math.pi) % (2.0 * math.pi) - math.pi
            inside &= np.abs(bearing) <= 0.5 * math.radians(self.sensor.fov_deg)
        return inside

    # -- latency ------------------------------------------------------------------------
    def _deliver(self, t: float) -> Observation:
        """The frame nearest to t - latency_s, its people at their truth interpolated to
        t - latency_s (plus that frame's errors), its false tracks moved there."""
        dt = self.dt
        frames = self._frames
        first, last = frames[0].step, frames[-1].step
        tau = max(t - self.sensor.latency_s, first * dt)
        x = tau / dt
        k0 = min(max(math.floor(x + 1e-9), first), last)
        frac = min(max(x - k0, 0.0), 1.0) if k0 < last else 0.0
        f0 = frames[k0 - first]
        f1 = frames[min(k0 + 1, last) - first]
        m = frames[min(max(math.floor(x + 0.5), first), last) - first]
        who = m.who
        both = f0.present[who], f1.present[who]
        pos = _interpolate(f0.pos[who], f1.pos[who], *both, frac) + m.pos_err
        vel = _interpolate(f0.vel[who], f1.vel[who], *both, frac) + m.vel_err
        ids = np.concatenate([m.ids, m.ghost_ids]).astype(np.int64)
        p = np.concatenate([pos, m.ghost_pos + (tau - m.t) * m.ghost_vel])
        v = np.concatenate([vel, m.ghost_vel])
        if self._associate is not None:  # detections only: ids and velocities made up here
            made_up, v = self._associate.step(t, p)
            ids = MADE_UP_ID_BASE + made_up  # no real id is reported, so none can collide
            p = p[: len(ids)]  # (it caps a message's detections)
        speed2 = np.einsum("ij,ij->i", v, v)
        if np.any(speed2 > SPEED_CAP**2):
            v *= np.minimum(1.0, SPEED_CAP / np.sqrt(np.maximum(speed2, 1e-24)))[:, None]
        return Observation(t=t, ids=ids, pos=p, vel=v)


def _interpolate(
    a0: np.ndarray, a1: np.ndarray, present0: np.ndarray, present1: np.ndarray, frac: float
) -> np.ndarray:
    """Rows a fraction `frac` of the way from a0 to a1; a row absent at one end (someone
    entering or leaving a recorded scene) takes the other end's value as it is."""
    if frac == 0.0:
        return np.where(present0[:, None], a0, a1)
    mixed = (1.0 - frac) * a0 + frac * a1
    out = np.where(present1[:, None], a1, a0)
    return np.where((present0 & present1)[:, None], mixed, np.where(present0[:, None], a0, out))


def tracker_for(episode: Episode) -> Tracker | None:
    """The episode's tracker model; None for perfect sensing (no draws, today's tracks).

    A hand-built episode without a tracker seed gets a fixed one."""
    sc = episode.scenario
    if sc.sensor.is_perfect_tracker:
        return None
    seed = episode.tracker_seed or np.random.SeedSequence(0)
    return Tracker(sc.sensor, sc.dt, episode.crowd.ids, seed)
