"""The MPC core: state, goal, pedestrians (+ P(cooperative)) and a horizon in; (v, ω) and a plan out.

Pure: no transport, no simulator. It keeps its previous solution (to
linearise around it next step) and one PIQP solver per (horizon, pedestrian
slots) pattern, built on first use and updated in place afterwards.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from ohsn_common.errors import OhsnError
from ohsn_common.maps.geometry import point_wall_distance, swept_disc_hits
from ohsn_common.mpc.config import MpcConfig
from ohsn_common.mpc.foresight import ForesightPlan
from ohsn_common.mpc.qp import weights_vector
from ohsn_common.mpc.solver import PiqpQp
from ohsn_common.mpc.walls import W_ROWS, wall_rows
from ohsn_common.predict.base import Prediction, constant_velocity
from ohsn_common.sim.config import RobotConfig
from ohsn_common.sim.kinematics import braking_speed, rollout
from ohsn_common.state import Command, RobotState

# Pedestrian slot counts with a prebuilt pattern; the visible count is rounded up.
SLOT_BUCKETS = (1, 2, 4, 8, 12, 16, 24, 32, 48, 64)


class InvalidInputError(OhsnError):
    """Non-finite or ill-shaped MPC input; the caller must stop the robot."""


@dataclass(frozen=True)
class MpcResult:
    command: Command
    plan: np.ndarray  # (h+1, 3) predicted states, plan[0] = current state
    inputs: np.ndarray  # (h, 2) planned (v, omega)
    horizon: int
    ok: bool  # the QP was solved (no fallback)
    fallback: str  # "" | "shifted_plan" | "brake"
    status: str  # PIQP status of the last QP
    solve_ms: float  # build + solve, all SQP iterations
    iterations: int  # SQP iterations that solved
    n_peds: int  # pedestrians with CBF rows
    max_slack: float  # largest CBF relaxation used (m); 0 when every CBF holds


def _finite(name: str, values: npt.ArrayLike, shape: tuple[int | None, ...]) -> np.ndarray:
    a = np.asarray(values, dtype=float)
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        raise InvalidInputError(f"{name}: expected shape {shape}, got {a.shape}")
    if not np.isfinite(a).all():  # the method, not np.all: a few us a call, seven calls a step
        raise InvalidInputError(f"{name}: contains NaN or inf")
    return a


class _SqpResult(NamedTuple):
    inputs: np.ndarray | None  # (h, 2) of the last solved QP; None: none solved
    plan: np.ndarray  # (h+1, 3) the states those inputs roll out to
    status: str  # PIQP status of the last QP
    iterations: int  # QPs solved
    max_slack: float


class MpcController:
    def __init__(
        self, robot: RobotConfig, human_radius: float, cfg: MpcConfig | None = None
    ) -> None:
        self.robot_cfg = robot
        self.human_radius = human_radius
        self.cfg = cfg or MpcConfig()
        self._w = weights_vector(self.cfg)
        self._lim = np.array([robot.v_min, robot.v_max, robot.omega_max, robot.accel_max])
        self._u_lo = np.array([robot.v_min, -robot.omega_max])  # (v, omega) bounds of a plan
        self._u_hi = np.array([robot.v_max, robot.omega_max])
        self._v_reach = max(abs(robot.v_min), robot.v_max)
        # (h, slots): the people-only QP; (h, slots, W): with W wall rows per stage
        self._qps: dict[tuple[int, ...], PiqpQp] = {}
        self.failures = 0
        self.reset()

    def reset(self) -> None:
        self._prev_u: np.ndarray | None = None

    def warm_up(self, max_peds: int = 16) -> float:
        """Solve one synthetic problem per (horizon, slot count) up to `max_peds`; seconds taken.

        A service calls this before it serves: otherwise the first commands pay
        for JIT loading and solver set-up (0.1-0.2 s each) in the middle of an episode.
        """
        t0 = time.perf_counter()
        robot = RobotState(0.0, 0.0, 0.0, 0.5, 0.0)
        for n in (b for b in SLOT_BUCKETS if b <= max_peds):
            ang = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
            ring = 1.5 * np.column_stack([np.cos(ang), np.sin(ang)])  # close enough to keep
            for h in range(1, self.cfg.h_max + 1):
                self.reset()
                self.solve(robot, np.array([5.0, 0.0]), ring, np.zeros((n, 2)), np.full(n, 0.5), h)
        self.reset()
        self.failures = 0
        return time.perf_counter() - t0

    def share_solvers(self, other: MpcController) -> None:
        """Use `other`'s solvers (built and to be built): one set of patterns for two controllers
        that never solve at the same time (Planner.twin)."""
        self._qps = other._qps

    def _qp(self, h: int, n_slots: int, n_walls: int = 0) -> PiqpQp:
        key = (h, n_slots, n_walls) if n_walls else (h, n_slots)
        qp = self._qps.get(key)
        if qp is None:
            qp = self._qps[key] = PiqpQp(h, n_slots, self.cfg, n_walls)
        return qp

    def _reference_inputs(self, h: int, robot: RobotState) -> np.ndarray:
        """Previous solution shifted by one step (last input repeated), else constant velocity."""
        if self._prev_u is None or self._prev_u.shape[0] < 2:
            return np.tile([robot.v, robot.omega], (h, 1))
        shifted = self._prev_u[1:]
        if shifted.shape[0] >= h:
            return shifted[:h].copy()
        pad = np.tile(shifted[-1], (h - shifted.shape[0], 1))
        return np.vstack([shifted, pad])

    def select(
        self, x0: np.ndarray, pred: Prediction, p_coop: np.ndarray, h: int
    ) -> tuple[Prediction, np.ndarray]:
        """Pedestrians that get CBF rows and social cost, nearest first, at most 64.

        Someone whose predicted path stays farther from x0 than the robot can
        travel by then, plus their margin and a buffer, cannot make any row
        bind within the horizon: leaving them out changes no solution and
        keeps the QP small (its size, not its data, sets PIQP's time).
        """
        if len(pred) == 0:
            return pred, p_coop
        cfg = self.cfg
        t = cfg.dt * np.arange(h + 1)
        traj = pred.pos[:, : h + 1]
        dist = np.hypot(traj[..., 0] - x0[0], traj[..., 1] - x0[1])  # (n, h+1)
        reach = self._v_reach * t
        margin = (
            cfg.kappa_sigma * pred.sigma[:, : h + 1]
            + cfg.kappa_track * pred.track_sigma[:, : h + 1]
        )
        outer = self.robot_cfg.radius + self.human_radius + cfg.d_safety(0.0) + cfg.reach_buffer
        gap = (dist - reach[None, :] - margin).min(axis=1)
        d0 = dist[:, 0]
        keep = (gap < outer) & (d0 < cfg.cbf_range)
        order = np.argsort(d0, kind="stable")
        order = order[keep[order]][: SLOT_BUCKETS[-1]]
        return pred.select(order, h), p_coop[order]

    def targets(
        self,
        x0: np.ndarray,
        robot: RobotState,
        goal: np.ndarray,
        h: int,
        reference: ForesightPlan | None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(first linearisation inputs (h, 2), targets (h, 2), their weights (h,)).

        Tracking a foresight plan: its inputs and positions, absolute weights. Otherwise the
        goal, with the position weights divided by the distance to it (at least 1 m) so that
        the pull is about the same from far and near, and the last solution shifted.
        """
        cfg = self.cfg
        if reference is not None:
            w_target = np.full(h, cfg.q_track)
            w_target[-1] += cfg.q_track_terminal
            return reference.inputs_for(h), reference.states_for(h)[1:, :2], w_target
        scale = 1.0 / max(float(np.hypot(*(x0[:2] - goal))), 1.0)
        w_target = np.full(h, cfg.q_goal * scale)
        w_target[-1] += cfg.q_terminal * scale
        return self._reference_inputs(h, robot), np.tile(goal, (h, 1)), w_target

    def solve(
        self,
        robot: RobotState,
        goal: np.ndarray,
        ped_pos: np.ndarray,
        ped_vel: np.ndarray,
        p_coop: np.ndarray,
        horizon: int,
        prediction: Prediction | None = None,
        reference: ForesightPlan | None = None,
        walls: np.ndarray | None = None,
    ) -> MpcResult:
        """One MPC step. People move as `prediction` says (default: constant velocity from
        ped_pos, ped_vel); a foresight `reference` (a plan over several seconds) is tracked
        and linearised around instead of the goal and the previous solution. `walls` ((j, 4)
        segments near the robot) get hard rows (mpc/walls.py); none: today's QP exactly."""
        t_start = time.perf_counter()
        cfg = self.cfg
        x0, u_prev, goal, p_coop, h, prediction = self._checked(
            robot, goal, ped_pos, ped_vel, p_coop, horizon, prediction
        )
        pred, coop = self.select(x0, prediction, p_coop, h)
        n = len(pred)
        n_slots = next(b for b in SLOT_BUCKETS if b >= n)
        radius = (
            self.robot_cfg.radius
            + self.human_radius
            + cfg.d_safety(coop)[:, None]
            + cfg.kappa_sigma * pred.sigma
            + cfg.kappa_track * pred.track_sigma
        )
        radius = np.minimum(radius, pred.pass_cap)  # room beside a wall (Planner.pass_caps)
        ref_u, target, w_target = self.targets(x0, robot, goal, h, reference)
        segs = None
        if walls is not None and len(walls):
            segs = _finite("walls", walls, (None, 4))
        qp = self._qp(h, n_slots, W_ROWS if segs is not None else 0)
        sqp = self._sqp(qp, x0, u_prev, ref_u, target, w_target, pred.pos, radius, coop, segs)
        if sqp.inputs is not None:
            self._prev_u = sqp.inputs
            cmd = Command(float(sqp.inputs[0, 0]), float(sqp.inputs[0, 1]))
            return MpcResult(
                cmd, sqp.plan, sqp.inputs, h, True, "", sqp.status,
                (time.perf_counter() - t_start) * 1e3, sqp.iterations, n, sqp.max_slack,
            )  # fmt: skip
        return self._fallback(x0, robot, h, sqp.status, n, t_start, segs)

    def _checked(
        self,
        robot: RobotState,
        goal: np.ndarray,
        ped_pos: np.ndarray,
        ped_vel: np.ndarray,
        p_coop: np.ndarray,
        horizon: int,
        prediction: Prediction | None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, Prediction]:
        """solve's inputs checked (InvalidInputError otherwise): x0, u_prev, goal, p_coop,
        the horizon as an int, and the prediction (constant velocity when none is given)."""
        cfg = self.cfg
        x0 = _finite("robot state", [robot.x, robot.y, robot.theta], (3,))
        u_prev = _finite("robot velocity", [robot.v, robot.omega], (2,))
        goal = _finite("goal", goal, (2,))
        ped_pos = _finite("pedestrian positions", ped_pos, (None, 2))
        n_all = ped_pos.shape[0]
        ped_vel = _finite("pedestrian velocities", ped_vel, (n_all, 2))
        p_coop = _finite("P(cooperative)", p_coop, (n_all,))
        if p_coop.size and (p_coop.min() < 0 or p_coop.max() > 1):  # (finite: checked above)
            raise InvalidInputError("P(cooperative): values outside [0, 1]")
        if not isinstance(horizon, int | np.integer) or not 1 <= horizon <= cfg.h_max:
            raise InvalidInputError(
                f"horizon: expected an integer in 1..{cfg.h_max}, got {horizon!r}"
            )
        h = int(horizon)
        if prediction is None:
            prediction = Prediction(
                constant_velocity(ped_pos, ped_vel, h, cfg.dt), np.zeros((n_all, h + 1)), cfg.dt
            )
        elif len(prediction) != n_all or not np.isfinite(prediction.pos).all():
            raise InvalidInputError("prediction: one finite trajectory per tracked person needed")
        return x0, u_prev, goal, p_coop, h, prediction

    def _sqp(
        self,
        qp: PiqpQp,
        x0: np.ndarray,
        u_prev: np.ndarray,
        ref_u: np.ndarray,
        target: np.ndarray,
        w_target: np.ndarray,
        traj: np.ndarray,
        radius: np.ndarray,
        coop: np.ndarray,
        segs: np.ndarray | None = None,
    ) -> _SqpResult:
        """Solve, relinearise around the solution, again, up to sqp_iters or convergence."""
        cfg = self.cfg
        h, n = ref_u.shape[0], traj.shape[0]
        ref_x = rollout(x0, ref_u, cfg.dt)
        best_u: np.ndarray | None = None
        max_slack = 0.0
        status = "not_run"
        iters = 0
        r_wall = self.robot_cfg.radius + cfg.wall_margin
        for _ in range(cfg.sqp_iters):
            rows = None
            if segs is not None:
                rows = wall_rows(h, qp.n_walls, x0, ref_x, segs, r_wall, cfg.wall_gamma)
            qp.fill(x0, ref_x, ref_u, u_prev, target, w_target, traj, radius, coop, self._lim,
                    self._w, rows)  # fmt: skip
            ok, z, st = qp.solve()
            status = st.name if hasattr(st, "name") else str(st)
            if not ok:
                break
            iters += 1
            new_u = np.clip(z[: 5 * h].reshape(h, 5)[:, :2], self._u_lo, self._u_hi)
            step = float(np.abs(new_u - ref_u).max())
            ref_u = best_u = new_u
            ref_x = rollout(x0, ref_u, cfg.dt)
            max_slack = float(z[5 * h : 6 * h].max()) if n else 0.0
            if step < cfg.sqp_tol:
                break  # converged: relinearising again would change nothing
        return _SqpResult(best_u, ref_x, status, iters, max_slack)

    def _fallback(
        self, x0: np.ndarray, robot: RobotState, h: int, status: str, n: int, t_start: float,
        segs: np.ndarray | None = None,
    ) -> MpcResult:  # fmt: skip
        """Solver failed: follow the previous plan shifted by one step, else brake. Among walls
        the shifted plan is followed only while its next step keeps the wall margin (or the
        clearance the robot has now, if less): the plan was safe where the last solve's rows
        were linearised, not necessarily from where the robot now is (measured: pillars_room
        seed 0 episode 83 drove into a table this way at 0.86 m/s)."""
        self.failures += 1
        rc = self.robot_cfg
        if (
            self._prev_u is not None
            and self._prev_u.shape[0] >= 2
            and not self._into_wall(x0, self._prev_u[1], segs)
        ):
            u = self._prev_u[1:]
            kind = "shifted_plan"
        else:
            u = np.array([[braking_speed(robot.v, rc.accel_max, self.cfg.dt), 0.0]])
            kind = "brake"
        self._prev_u = u if u.shape[0] >= 2 else None
        plan = rollout(x0, u, self.cfg.dt)
        return MpcResult(
            Command(float(u[0, 0]), float(u[0, 1])), plan, u, h, False, kind, status,
            (time.perf_counter() - t_start) * 1e3, 0, n, 0.0,
        )  # fmt: skip

    def _into_wall(self, x0: np.ndarray, u: np.ndarray, segs: np.ndarray | None) -> bool:
        if segs is None:
            return False
        r = self.robot_cfg.radius + self.cfg.wall_margin
        segs = np.ascontiguousarray(segs, dtype=float)
        r = min(r, point_wall_distance(x0[0], x0[1], segs) - 1e-6)
        nxt = rollout(x0, u[None], self.cfg.dt)[1]
        return bool(swept_disc_hits(x0[:2].copy(), nxt[:2].copy(), r, segs))
