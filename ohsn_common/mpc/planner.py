"""Stage III in one step: prediction -> foresight -> MPC, the same in-process and in the service.

The in-process policy (`MpcPolicy`) and the onboard MPC service both hold a
`Planner`; given the robot, its goal, the tracked people, P(cooperative)
and a horizon, it predicts the people over the foresight look-ahead, picks
the foresight plan and solves the MPC around it. Without a predictor it is
the paper's MPC (constant velocity inside the QP, warm start from the last
solution).
"""

from __future__ import annotations

import copy
import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from ohsn_common.maps.known import KnownMap
from ohsn_common.mpc.config import MpcConfig
from ohsn_common.mpc.controller import MpcController, MpcResult
from ohsn_common.mpc.foresight import Foresight, ForesightConfig, ForesightPlan
from ohsn_common.mpc.walls import pass_caps
from ohsn_common.predict.base import Prediction, Predictor
from ohsn_common.predict.registry import DEFAULT_PREDICTOR, make_predictor
from ohsn_common.sim.config import RobotConfig, Scenario
from ohsn_common.state import Observation, RobotState


@dataclass(frozen=True)
class Step:
    result: MpcResult
    plan: ForesightPlan | None


class Planner:
    def __init__(
        self,
        robot: RobotConfig,
        human_radius: float,
        cfg: MpcConfig,
        predictor: Predictor | None = None,
        foresight: Foresight | None = None,
    ) -> None:
        if foresight is not None and predictor is None:
            raise ValueError("foresight needs a predictor")
        self.robot_cfg = robot
        self.human_radius = human_radius
        self.cfg = cfg
        self.mpc = MpcController(robot, human_radius, cfg)
        self.predictor = predictor
        self.foresight = foresight
        self.known = KnownMap(robot.radius)  # the walls seen this episode, and the route on them
        self._last: MpcResult | None = None

    @property
    def uses_truth(self) -> bool:
        return bool(self.predictor and self.predictor.uses_truth)

    def reset(self, truth=None) -> None:
        """A new episode: no plan to continue from, and the predictor's histories forgotten."""
        self.forget()
        self.known.reset()
        if self.predictor is not None:
            self.predictor.reset(truth)

    def robot_plan(self, robot: RobotState) -> np.ndarray:
        """Where the robot intends to go (for people who make room for it): its last plan."""
        if self.foresight is not None and self.foresight.last is not None:
            ahead = self.foresight.previous_plan(self.foresight.cfg.steps)
            assert ahead is not None
            return np.vstack([robot.position[None], ahead])
        if self._last is not None and self._last.plan.shape[0] > 2:
            return np.vstack([robot.position[None], self._last.plan[2:, :2]])
        return robot.position[None] + np.outer(self.cfg.dt * np.arange(2), robot.velocity)

    def lookahead(self, h: int) -> int:
        """Foresight steps: fixed (cfg.steps), or a multiple of the horizon h when
        MpcConfig.lookahead_per_step is set (the horizon then sets how far the robot plans)."""
        if self.foresight is None:
            return h
        k = self.cfg.lookahead_per_step
        return k * h if k > 0 else self.foresight.cfg.steps

    def step(
        self, robot: RobotState, goal: np.ndarray, obs: Observation, p_coop: np.ndarray, h: int
    ) -> Step:
        """One control step; raises InvalidInputError (from the MPC) on non-finite input.

        Among walls the goal the step plans for is a point along the route (`local_goal`)
        and foresight rolls its candidates out against the walls near the robot."""
        goal = self.local_goal(robot, goal, obs)
        p_coop = np.asarray(p_coop, dtype=float)
        if np.all((p_coop >= 0.0) & (p_coop <= 1.0)):  # the MPC rejects the rest, clearly
            p_coop = self.cfg.trusted(p_coop)
        pred = plan = None
        look = self.lookahead(h)
        if self.predictor is not None:
            steps = max(h, look)
            pred = self.predictor.predict(robot, obs, p_coop, self.robot_plan(robot), steps)
            pred = pred.with_track_uncertainty(obs.cov)
        walls = self.near_walls(robot, look)
        if pred is not None and walls is not None:
            pred = pred.with_pass_cap(self.pass_caps(robot, goal, pred, walls))
        if self.foresight is not None:
            assert pred is not None
            margin = self.robot_cfg.radius + self.human_radius + self.cfg.d_safety(p_coop)
            shifted = self._last.inputs[1:] if self._last is not None and self._last.ok else None
            x0 = np.array([robot.x, robot.y, robot.theta], dtype=float)  # one kernel signature
            plan = self.foresight.plan(x0, robot.v, goal, pred, margin, shifted, look, walls)
        walls = self.near_walls(robot, h)
        self._last = self.mpc.solve(robot, goal, obs.pos, obs.vel, p_coop, h, pred, plan, walls)
        return Step(self._last, plan)

    def pass_caps(self, robot: RobotState, goal: np.ndarray, pred: Prediction, walls: np.ndarray
                  ) -> np.ndarray:  # fmt: skip
        """(n, steps + 1) margins' ceilings where walls beside someone walking the robot's way
        leave no room for the whole margin (mpc/walls.py, `pass_caps`); inf elsewhere."""
        r, c = self.robot_cfg, self.cfg
        return pass_caps(
            robot.position, goal, pred.pos, c.dt, walls,
            beside_wall=r.radius + c.wall_margin + c.pass_slack,
            floor=r.radius + self.human_radius + c.d0, same_way=c.pass_same_way,
        )  # fmt: skip

    def local_goal(self, robot: RobotState, goal: np.ndarray, obs: Observation) -> np.ndarray:
        """The goal, or among walls the point `route_lookahead` along the shortest route on the
        walls seen so far (the same object as `goal` when no wall was ever seen)."""
        self.known.update(obs.walls)
        if self.known.empty and not self.known.given:
            return goal
        return self.known.lookahead(robot.position, goal, self.cfg.route_lookahead)

    def near_walls(self, robot: RobotState, steps: int) -> np.ndarray | None:
        """The known walls the robot could reach within `steps` (None in the open plane)."""
        if self.known.empty:
            return None
        reach = self.robot_cfg.v_max * steps * self.cfg.dt + self.robot_cfg.radius + 0.5
        return self.known.walls.near(robot.position, reach)

    def warm_up(self, max_peds: int = 16) -> float:
        """The controller's solver patterns, then two whole steps of a made-up crowd, then
        forgotten; seconds taken. A service calls this before it serves: the predictor's and
        the foresight's kernels load (or, on a fresh install, compile) at their first call,
        about 1 s that otherwise fell on the first real step."""
        t0 = time.perf_counter()
        self.mpc.warm_up(max_peds)
        robot = RobotState(0.0, 0.0, 0.0, 0.5, 0.0)
        ang = np.linspace(-1.0, 1.0, 5)
        pos = np.column_stack([3.0 + np.cos(ang), 2.0 * np.sin(ang)])
        vel = np.tile([-0.8, 0.0], (len(ang), 1))
        p = np.full(len(ang), 0.5)
        for k in range(2):  # the second continues the first's plan: the warm-started path
            obs = Observation(
                k * self.cfg.dt, np.arange(len(ang)), pos + k * self.cfg.dt * vel, vel
            )
            self.step(robot, np.array([6.0, 0.0]), obs, p, self.cfg.h_default)
        self.reset()
        self.mpc.failures = 0
        return time.perf_counter() - t0

    def twin(self) -> Planner:
        """A planner that plans as this one does and shares its solvers and compiled kernels,
        but none of its state (last plan, warm start, the predictor's histories): what the MPC
        service rehearses on (services/mpc/rehearsal.py). The solvers may be shared because a
        solve's answer does not depend on what the solver solved before (PiqpQp.solve)."""
        predictor = copy.copy(self.predictor)
        foresight = copy.copy(self.foresight)
        t = Planner(self.robot_cfg, self.human_radius, self.cfg, predictor, foresight)
        t.mpc.share_solvers(self.mpc)
        t.reset()  # the copies' own state: the originals keep theirs
        return t

    def forget(self) -> None:
        """After a stop or bad input: no plan to continue from."""
        self.mpc.reset()
        if self.foresight is not None:
            self.foresight.reset()
        self._last = None


def make_planner(
    sc: Scenario,
    predictor: str = DEFAULT_PREDICTOR,
    foresight: bool = True,
    cfg: MpcConfig | None = None,
    foresight_cfg: ForesightConfig | None = None,
    fov_deg: float | None = None,
) -> Planner:
    """Stage III for a scenario's robot and crowd (and its people sensor's field of view: the
    scenario's unless given, as a service gives its track filter's): the methods, the horizon env and the service
    build it here, so that they plan alike."""
    cfg = cfg or MpcConfig(dt=sc.dt)
    pred = make_predictor(predictor, sc)
    robot = planning_robot(sc.robot, sc.sensor.fov_deg if fov_deg is None else fov_deg)
    fs = Foresight(robot, sc.humans.radius, foresight_cfg, sc.dt) if foresight else None
    return Planner(robot, sc.humans.radius, cfg, pred, fs)


def planning_robot(robot: RobotConfig, fov_deg: float) -> RobotConfig:
    """The robot as the planner may drive it: never backwards when the people sensor cannot see
    behind it (a field of view under 360°). Measured with the lidar-tracker's 270° alone (mid,
    seed 4100, 100 episodes): 8 of 15 collisions were people behind the robot, 5 of them while
    it backed off into the blind sector."""
    if fov_deg >= 360.0:
        return robot
    return dataclasses.replace(robot, v_min=0.0)
