"""MPC parameters in one place (the paper's eqs 13–17 leave most of them open).

Defaults are ours; change them only with a measurement that says why
(`ohsn sweep-horizon`, `ohsn bench` on development seeds, never test seeds).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MpcConfig:
    dt: float = 0.25  # s, prediction step = control step
    h_max: int = 10  # longest horizon the policy may pick
    h_default: int = 6  # horizon when no (fresh) horizon decision is available
    # The horizon sets how far the robot plans: the QP's h steps of DTCBF, and foresight's
    # search over k*h steps (h = 8: 6 s). 0: foresight looks ForesightConfig.steps ahead
    # whatever h. Measured (seed 4100, 100 episodes per crowd): success rises with the
    # look-ahead in `low` up to h = 10 (7.5 s), peaks at h = 6 in `high` (docs/stage3.md).
    lookahead_per_step: int = 3
    # Among walls (docs/stage3.md, "Among walls"): the local goal is the point this far along
    # the shortest route on the walls seen so far (or the farthest route point before it the
    # robot can reach straight). In the open plane the goal is the goal.
    route_lookahead: float = 3.0  # m
    # Walls in the QP (mpc/walls.py): hard DTCBF half-planes keep the robot's disc r_r +
    # wall_margin clear of the walls nearest each stage's reference.
    wall_margin: float = 0.05  # m
    # The MPC service plans among the walls of the Map message within this of the robot: what
    # the simulated robot's observation holds (sensor range 5 m + OBS_WALL_MARGIN), so that the
    # services plan as the in-process run; params.for_scenario sets it from the scenario.
    wall_reach: float = 6.0  # m
    # The robot is among walls: until a Map message covers it the MPC stops (a withheld map is
    # a stale one). params.for_scenario sets it for a simulated world with walls; a robot that
    # always runs with a map sets it in its profile ([mpc] map_required = true).
    map_required: bool = False
    wall_gamma: float = 0.6
    # Passing someone who walks the robot's way beside a wall (mpc/walls.py, `pass_caps`):
    # their margin shrinks to what the wall leaves, the robot's centre keeping r_r +
    # wall_margin + pass_slack from it (room to steer; measured on development seeds 4100 and
    # 4000: robot_overtaking 70 -> 87 and 68 -> 92 %, the suite's mean 85.9 -> 87.4 and
    # 84.2 -> 87.5 %; docs/stage3.md). Oncoming, crossing and standing people keep theirs.
    pass_slack: float = 0.2  # m
    pass_same_way: float = 0.2  # m/s along the robot's way to its goal
    # Cost (eq 14). Position terms are divided by the current distance to the
    # goal (at least 1 m), so their pull is ~constant in magnitude from far and near.
    q_goal: float = 1.0  # stage goal tracking, per step
    q_terminal: float = 6.0  # terminal stand-in for the remaining distance
    # Tracking a foresight plan instead (absolute weights: the plan is already goal-directed).
    q_track: float = 0.6  # per step, |p_k - plan_k|²
    q_track_terminal: float = 3.0
    r_v: float = 0.02  # effort on v
    r_omega: float = 0.05  # effort on omega
    r_dv: float = 0.2  # smoothness: change of v between steps
    r_domega: float = 0.05  # smoothness: change of omega between steps
    # Gaussian social cost (eq 15), in expectation over P(cooperative).
    social_weight: float = 0.6  # eta
    sigma_coop: float = 0.45  # m, narrower: the robot may pass cooperative people closer
    sigma_noncoop: float = 0.9  # m
    # DTCBF (eqs 16–17): h = |p_r - p_i| - (r_r + r_i + d_safety(c)).
    gamma: float = 0.6  # decay rate in (0, 1]
    d0: float = 0.05  # m, margin everyone gets
    d_coop: float = 0.0  # m, extra margin for a cooperative person
    d_noncoop: float = 0.25  # m, extra margin for a non-cooperative person
    kappa_sigma: float = 0.0  # m of margin per m of the prediction's error std (it grows with t)
    kappa_track: float = 0.0  # m of margin per m of the tracks' own error std (track filter)
    # Trust in Stage I: the MPC uses c' = clip((p - t) / (1 - t), 0, 1) with t this threshold,
    # so that an uncertain estimate (p <= t) costs nothing: margins, social cost and predicted
    # yielding are those of a non-cooperative person until Stage I is confident. 0: use p as is.
    coop_confidence: float = 0.5
    slack_penalty: float = 200.0  # exact L1 penalty per metre of CBF violation
    slack_decay: float = 0.8  # the price of step k's slack is multiplied by slack_decay**k
    slack_quad: float = 1.0  # small quadratic on the slack keeps the QP strictly convex
    cbf_range: float = 6.0  # m; people farther than this (centre) get no CBF rows
    reach_buffer: float = (
        1.0  # m; people who cannot come this close to the robot's reach are left out
    )
    # Sequential QP: relinearise dynamics, CBF and social cost around the last solution.
    sqp_iters: int = 2  # at most; stops early once the inputs move less than sqp_tol
    sqp_tol: float = 0.02  # max change of (v [m/s], omega [rad/s]) between SQP iterations
    heading_trust: float = 0.7  # rad, |theta_k - reference theta_k| per SQP iteration
    # PIQP tolerances: control needs mm/mrad, not 1e-9.
    eps_abs: float = 1e-4
    eps_rel: float = 1e-5
    eps_gap: float = (
        1e-3  # duality gap (abs and rel); PIQP's 1e-8 default costs ~50 % more iterations
    )
    max_iter: int = 60
    # PIQP's Ruiz scaling is recomputed on update() from the previously scaled data, which
    # made a solve depend (in the last ~1e-10) on the problems solved before it: a benchmark
    # episode then depended on which worker ran it. Off: every solve depends on its own data.
    preconditioner_iter: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.coop_confidence < 1.0:
            raise ValueError("coop_confidence must be in [0, 1)")
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError("gamma must be in (0, 1]")
        if self.h_max < 1 or not 1 <= self.h_default <= self.h_max:
            raise ValueError("need 1 <= h_default <= h_max")
        if self.sqp_iters < 1:
            raise ValueError("sqp_iters must be >= 1")
        if min(self.sigma_coop, self.sigma_noncoop, self.dt) <= 0:
            raise ValueError("sigmas and dt must be positive")

    def trusted(self, p_coop):
        """The cooperation the MPC acts on: only confident estimates count (coop_confidence)."""
        t = self.coop_confidence
        return np.clip((np.asarray(p_coop, dtype=float) - t) / (1.0 - t), 0.0, 1.0)

    def d_safety(self, p_coop):
        """Expected safety margin: linear in c, so the expectation is the same formula in P(c)."""
        return self.d0 + p_coop * self.d_coop + (1.0 - p_coop) * self.d_noncoop
