"""Long-range foresight: candidate plans of different topology, scored against the predicted crowd.

A single SQP warm-started from its last plan stays on one side of each
person and cannot decide to wait; with a 2 s horizon it also sees a crowd
converging too late. Foresight looks `steps` ahead (6 s by default) and
searches: it rolls out a fixed family of candidate manoeuvres with the
robot's own limits (head off the goal line left or right at several
angles and speeds for a while, then for the goal; stop and wait, then go;
back off, then go; and the previous plan, kept for continuity; among walls
also lanes beside the goal line and shallow detours held long, for passing
someone in a corridor), scores each
against the predicted positions of the people (penetration of their margins,
earlier conflicts dearer, the prediction's error growth widening the
margins), adds the distance still to go (averaged over the look-ahead, so sooner is
better), and hands the best to the MPC as
its reference: the SQP linearises around it and tracks it, and the
short-horizon DTCBF keeps the final say on safety. Among walls a candidate
whose disc comes within r_r + wall_margin of a wall is out (`wall_touch_steps`),
so waiting before a doorway is what is left when someone comes through it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ohsn_common.maps.geometry import point_wall_distance, swept_disc_hits
from ohsn_common.predict.base import Prediction
from ohsn_common.sim.config import RobotConfig
from ohsn_common.sim.kinematics import rollout

# Candidate kinds
DETOUR, WAIT, BACKOFF, PREVIOUS, LANE, SHALLOW = 0, 1, 2, 3, 4, 5
LANE_LOOK = 1.0  # m: a lane candidate steers for the lane point this far ahead of it
# A shallow detour heads for the goal once this near it: held for seconds past a goal that is a
# route point a few metres ahead (round a corner), it would run on to the corner's far side
# (measured, blind_corner seed 4000: 5 of 20 episodes ended on a person; 2 without shallow
# detours; 1 with this rule, which keeps robot_overtaking seed 4100 at 5 of 10 successes).
SHALLOW_NEAR = 2.0  # m


@dataclass(frozen=True)
class ForesightConfig:
    steps: int = 24  # look-ahead in control steps (6 s at 0.25 s)
    headings_deg: tuple[float, ...] = (0.0, 15.0, -15.0, 30.0, -30.0, 50.0, -50.0, 75.0, -75.0,
                                       100.0, -100.0)  # fmt: skip
    speeds: tuple[float, ...] = (1.0, 0.6, 0.3)  # fractions of v_max
    hold_s: tuple[float, ...] = (1.0, 2.5)  # how long a detour heading is held
    waits_s: tuple[float, ...] = (1.0, 2.0, 3.0)
    backoffs_s: tuple[float, ...] = (0.75, 1.5)
    clearance: float = 0.1  # m beyond r_r + r_i + d_safety(c_i)
    kappa_sigma: float = 0.0  # m of extra margin per m of prediction error std (measured: 0 best)
    # m of extra margin per m of the tracks' own error std (the filter's covariance carried
    # forward). 0 for perfect tracks (the filter is exact: no covariance). Measured with the
    # lidar-tracker (mid, seed 4100, 100 episodes): 0: 79 %, 0.5: 85 %, 1: 82 % success; the
    # QP's own kappa_track hurt (0.5: 81 %, 1: 78 %), it stays 0.
    kappa_track: float = 0.5
    w_conflict: float = 40.0  # per m of margin penetration (summed over steps and people)
    decay: float = 0.9  # the weight of step k's conflicts is decay**k
    w_goal: float = 1.0  # per m still to go, averaged over the look-ahead
    w_switch: float = 0.5  # per m of mean distance from the previous plan over its first 2 s
    # Among walls: a candidate whose disc comes within r_r + wall_margin of a wall is out (this
    # price, more the sooner it touches, so that when every candidate touches the latest wins).
    wall_margin: float = 0.05  # m
    w_wall: float = 1e6
    # Among walls only, lanes: keep a line parallel to the goal line, this far left (+) or right
    # of the robot, for a while, then head for the goal. A detour at a fixed heading crosses a
    # 3 m corridor in a second or two and meets its wall; passing someone in a corridor (they
    # walk its length, ahead or behind) means keeping beside them until past.
    lanes_m: tuple[float, ...] = (0.3, -0.3, 0.6, -0.6, 1.0, -1.0)
    lane_speeds: tuple[float, ...] = (1.0, 0.6)  # fractions of v_max
    lane_hold_s: tuple[float, ...] = (3.0, 6.0)
    # ... and shallow detours held long: nearly along the corridor, beside someone ahead.
    shallow_deg: tuple[float, ...] = (4.0, -4.0, 8.0, -8.0)
    shallow_hold_s: tuple[float, ...] = (4.0, 6.0)


@dataclass(frozen=True)
class ForesightPlan:
    """The chosen candidate: inputs (T, 2) and states (T+1, 3) with states[0] = now."""

    inputs: np.ndarray
    states: np.ndarray
    kind: int
    cost: float
    conflict_step: int  # first step with a margin violation (T + 1: none)

    def inputs_for(self, h: int) -> np.ndarray:
        if h <= self.inputs.shape[0]:
            return self.inputs[:h].copy()
        pad = np.tile(self.inputs[-1], (h - self.inputs.shape[0], 1))
        return np.vstack([self.inputs, pad])

    def states_for(self, h: int) -> np.ndarray:
        if h + 1 <= self.states.shape[0]:
            return self.states[: h + 1]
        pad = np.repeat(self.states[-1:], h + 1 - self.states.shape[0], axis=0)
        return np.vstack([self.states, pad])


@njit(cache=True)
def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True)
def rollout_candidates(
    x0: np.ndarray,  # (3,)
    v0: float,
    goal: np.ndarray,  # (2,)
    specs: np.ndarray,  # (K, 4): kind, heading (rad; LANE: lane offset, m), speed (m/s), hold
    steps: int,
    dt: float,
    lim: np.ndarray,  # v_min, v_max, omega_max, accel_max
    tol: float,  # goal tolerance: a candidate inside it has arrived (and goes on straight)
) -> tuple[np.ndarray, np.ndarray]:
    """States (K, steps+1, 3) and inputs (K, steps, 2) of every candidate manoeuvre."""
    k_n = specs.shape[0]
    xs = np.empty((k_n, steps + 1, 3))
    us = np.empty((k_n, steps, 2))
    v_min, v_max, w_max, acc = lim[0], lim[1], lim[2], lim[3]
    dv = acc * dt
    line = math.atan2(goal[1] - x0[1], goal[0] - x0[0])
    cl, sl = math.cos(line), math.sin(line)
    for c in range(k_n):
        kind = int(specs[c, 0])
        off, speed, hold = specs[c, 1], specs[c, 2], int(specs[c, 3])
        x, y, th, v = x0[0], x0[1], x0[2], v0
        xs[c, 0, 0], xs[c, 0, 1], xs[c, 0, 2] = x, y, th
        arrived = False
        for k in range(steps):
            gx, gy = goal[0] - x, goal[1] - y
            dist = math.sqrt(gx * gx + gy * gy)
            arrived = arrived or dist < tol
            if arrived:  # goes on straight through: what follows arrival is never scored
                target, v_t = th, v
            elif k < hold and (kind == DETOUR or (kind == SHALLOW and dist > SHALLOW_NEAR)):
                target, v_t = line + off, speed
            elif kind == WAIT and k < hold:
                target, v_t = math.atan2(gy, gx), 0.0
            elif kind == BACKOFF and k < hold:
                target, v_t = th, v_min
            elif kind == LANE and k < hold:
                lateral = -(x - x0[0]) * sl + (y - x0[1]) * cl  # left of the line through x0
                target, v_t = line + math.atan2(off - lateral, LANE_LOOK), speed
            else:  # (the heading to the goal only where it is used: most of the kernel's time)
                target, v_t = math.atan2(gy, gx), v_max
            err = _wrap(target - th)
            w = min(max(err / dt, -w_max), w_max)
            if v_t > 0.0 and not arrived:
                v_t = v_t * max(0.0, math.cos(err))
            v = min(max(v_t, v - dv), v + dv)
            v = min(max(v, v_min), v_max)
            tm = th + 0.5 * w * dt
            x += v * dt * math.cos(tm)
            y += v * dt * math.sin(tm)
            th += w * dt
            us[c, k, 0], us[c, k, 1] = v, w
            xs[c, k + 1, 0], xs[c, k + 1, 1], xs[c, k + 1, 2] = x, y, th
    return xs, us


@njit(cache=True)
def _near_people(
    xs: np.ndarray, peds: np.ndarray, need: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per step k, the people some candidate could come within need of: (T+1, n) indices, the
    first n_near[k] of each row used. Every candidate starts at xs[:, 0]; at step k none is
    farther from it than reach[k], so by the triangle inequality someone farther than
    reach[k] + need from the start cannot be penetrated by any (most of a crowd, most steps).
    Leaving them out changes no cost: they add nothing (a 1e-9 m allowance for rounding)."""
    k_n, t1 = xs.shape[0], xs.shape[1]
    n = peds.shape[0]
    x0, y0 = xs[0, 0, 0], xs[0, 0, 1]
    near = np.empty((t1, n), dtype=np.int64)
    n_near = np.zeros(t1, dtype=np.int64)
    for k in range(1, t1):
        reach = 0.0
        for c in range(k_n):
            reach = max(reach, math.hypot(xs[c, k, 0] - x0, xs[c, k, 1] - y0))
        for i in range(n):
            if math.hypot(peds[i, k, 0] - x0, peds[i, k, 1] - y0) - reach < need[i, k] + 1e-9:
                near[k, n_near[k]] = i
                n_near[k] += 1
    return near, n_near


@njit(cache=True)
def score_candidates(
    xs: np.ndarray,  # (K, T+1, 3)
    peds: np.ndarray,  # (n, T+1, 2)
    need: np.ndarray,  # (n, T+1) required centre distance (radii, margins, uncertainty)
    goal: np.ndarray,
    tol: float,  # goal tolerance: a candidate inside it has arrived
    prev: np.ndarray,  # (m, 2) previous plan positions from now (m may be 0)
    w_conflict: float,
    decay: float,
    w_goal: float,
    w_switch: float,
    switch_steps: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Cost (K,) and first conflict step (K,) of each candidate."""
    k_n, t1 = xs.shape[0], xs.shape[1]
    near, n_near = _near_people(xs, peds, need)
    cost = np.zeros(k_n)
    first = np.full(k_n, t1, dtype=np.int64)
    for c in range(k_n):
        done = t1  # the step a candidate arrives (inside the goal tolerance): nothing after counts
        for k in range(1, t1):
            if math.hypot(xs[c, k, 0] - goal[0], xs[c, k, 1] - goal[1]) < tol:
                done = k
                break
        pen = 0.0
        wk = 1.0
        for k in range(1, done):
            wk *= decay
            rx, ry = xs[c, k, 0], xs[c, k, 1]
            for m in range(n_near[k]):
                i = near[k, m]
                dx = rx - peds[i, k, 0]
                dy = ry - peds[i, k, 1]
                gap = need[i, k] - math.sqrt(dx * dx + dy * dy)
                if gap > 0.0:
                    pen += wk * gap
                    if first[c] == t1:
                        first[c] = k
        # Mean distance still to go over the look-ahead: sooner is better. Once inside the goal
        # tolerance a candidate has arrived (the episode, and a real robot's goal, end there) and
        # owes nothing more: counting where it stands after braking made the search prefer
        # creeping up on the goal at 60 % speed to stop on it over arriving at full speed
        # (measured: about 1 s lost per episode, most of the gap to the ORCA robot's time).
        togo = 0.0
        for k in range(1, done):
            gx = xs[c, k, 0] - goal[0]
            gy = xs[c, k, 1] - goal[1]
            togo += math.sqrt(gx * gx + gy * gy)
        togo /= t1 - 1
        dev = 0.0
        m = min(prev.shape[0], switch_steps + 1, t1)
        for k in range(1, m):
            ex = xs[c, k, 0] - prev[k, 0]
            ey = xs[c, k, 1] - prev[k, 1]
            dev += math.sqrt(ex * ex + ey * ey)
        if m > 1:
            dev /= m - 1
        cost[c] = w_conflict * pen + w_goal * togo + w_switch * dev
    return cost, first


@njit(cache=True)
def wall_touch_steps(
    xs: np.ndarray, segs: np.ndarray, r: float, goal: np.ndarray, tol: float
) -> np.ndarray:
    """(K,) first step at which each candidate's disc, swept from one state to the next, comes
    closer than r to a wall (T + 1: never), until it arrives at the goal (within tol: after
    that it only goes on straight, which is never scored, score_candidates). A robot already
    closer than r may keep its distance (its clearance now is the bar), so that moving away
    from a wall is never ruled out."""
    k_n, t1 = xs.shape[0], xs.shape[1]
    first = np.full(k_n, t1, dtype=np.int64)
    if segs.shape[0] == 0:
        return first
    r_now = min(r, point_wall_distance(xs[0, 0, 0], xs[0, 0, 1], segs) - 1e-6)
    for c in range(k_n):
        for k in range(1, t1):
            if math.hypot(xs[c, k - 1, 0] - goal[0], xs[c, k - 1, 1] - goal[1]) < tol:
                break  # arrived at step k - 1: what follows is not a plan
            if swept_disc_hits(xs[c, k - 1, :2], xs[c, k, :2], r_now, segs):
                first[c] = k
                break
    return first


class Foresight:
    """Chooses the reference plan each step; keeps the last choice for continuity."""

    def __init__(self, robot: RobotConfig, human_radius: float, cfg: ForesightConfig | None = None,
                 dt: float = 0.25) -> None:  # fmt: skip
        self.cfg = cfg or ForesightConfig()
        self.robot = robot
        self.human_radius = human_radius
        self.dt = dt
        self._lim = np.array([robot.v_min, robot.v_max, robot.omega_max, robot.accel_max])
        self._specs = self._candidate_specs()
        self._specs_walls = np.vstack([self._specs, self._lane_specs()])
        self.reset()

    def reset(self) -> None:
        self.last: ForesightPlan | None = None

    def _candidate_specs(self) -> np.ndarray:
        c, rc = self.cfg, self.robot
        hold = [max(1, round(s / self.dt)) for s in c.hold_s]
        specs = [
            (DETOUR, math.radians(a), f * rc.v_max, hk)
            for a in c.headings_deg
            for f in c.speeds
            for hk in hold
        ]
        specs += [(WAIT, 0.0, 0.0, max(1, round(s / self.dt))) for s in c.waits_s]
        specs += [(BACKOFF, 0.0, rc.v_min, max(1, round(s / self.dt))) for s in c.backoffs_s]
        return np.array(specs, dtype=float)

    def _lane_specs(self) -> np.ndarray:
        c, rc = self.cfg, self.robot
        lanes = [
            (LANE, o, f * rc.v_max, max(1, round(s / self.dt)))
            for o in c.lanes_m
            for f in c.lane_speeds
            for s in c.lane_hold_s
        ]
        shallow = [
            (SHALLOW, math.radians(a), f * rc.v_max, max(1, round(s / self.dt)))
            for a in c.shallow_deg
            for f in c.lane_speeds
            for s in c.shallow_hold_s
        ]
        return np.array(lanes + shallow, dtype=float).reshape(-1, 4)

    def previous_plan(self, steps: int) -> np.ndarray | None:
        """The last chosen plan's positions from the next step on (what the robot intends). The
        plan was made a step ago: its states[1] is now, so the next step is states[2]. (Taking
        states[1] compared every candidate with the intention one step late, a lag that priced
        each candidate by its own speed: it made the robot creep, measured 0.6 m/s instead of
        1 m/s on a free approach to the goal.)"""
        if self.last is None or self.last.states.shape[0] < 3:
            return None
        pos = self.last.states[2:, :2]
        if pos.shape[0] < steps + 1:
            pos = np.vstack([pos, np.repeat(pos[-1:], steps + 1 - pos.shape[0], axis=0)])
        return pos[: steps + 1]

    def plan(
        self,
        x0: np.ndarray,
        v0: float,
        goal: np.ndarray,
        pred: Prediction,
        margin: np.ndarray,  # (n,) r_r + r_i + d_safety(c_i)
        shifted_inputs: np.ndarray | None = None,  # the MPC's last solution, shifted (keep going)
        steps: int | None = None,  # look-ahead of this step (default: cfg.steps)
        walls: np.ndarray | None = None,  # (j, 4) wall segments near the robot (None: none)
    ) -> ForesightPlan:
        c = self.cfg
        steps = steps or c.steps
        among_walls = walls is not None and walls.shape[0] > 0
        # The open plane's candidates are exactly what they were (its runs stay bit for bit).
        specs = self._specs_walls if among_walls else self._specs
        xs, us = rollout_candidates(
            x0, v0, goal, specs, steps, self.dt, self._lim, self.robot.goal_tolerance
        )
        kinds = specs[:, 0].astype(np.int64)
        if shifted_inputs is not None and shifted_inputs.shape[0] >= 1:
            pad = max(steps - len(shifted_inputs), 0)
            u = np.vstack([shifted_inputs, np.tile(shifted_inputs[-1], (pad, 1))])[:steps]
            xs = np.concatenate([xs, rollout(x0, u, self.dt)[None]])
            us = np.concatenate([us, u[None]])
            kinds = np.append(kinds, PREVIOUS)
        p = pred.head(steps)
        need = (
            margin[:, None] + c.clearance + c.kappa_sigma * p.sigma + c.kappa_track * p.track_sigma
        )
        need = np.minimum(need, p.pass_cap)  # room beside a wall (Planner.pass_caps)
        prev = self.previous_plan(steps)
        prev_arr = np.zeros((0, 2)) if prev is None else np.vstack([x0[None, :2], prev])
        cost, first = score_candidates(
            xs, np.ascontiguousarray(p.pos), need, goal, self.robot.goal_tolerance, prev_arr,
            c.w_conflict, c.decay, c.w_goal, c.w_switch, round(2.0 / self.dt),
        )  # fmt: skip
        if walls is not None and among_walls:  # the open plane skips this: costs unchanged
            segs = np.ascontiguousarray(walls, dtype=float)
            touch = wall_touch_steps(xs, segs, self.robot.radius + c.wall_margin, goal,
                                     self.robot.goal_tolerance)  # fmt: skip
            t1 = xs.shape[1]
            cost = cost + np.where(touch < t1, c.w_wall * (1.0 + (t1 - touch) / t1), 0.0)
        best = int(np.argmin(cost))
        chosen = ForesightPlan(us[best], xs[best], int(kinds[best]), float(cost[best]),
                               int(first[best]))  # fmt: skip
        self.last = chosen
        return chosen
