"""Foresight: it searches (detour / wait) where going straight collides, and the MPC follows it."""

import math

import numpy as np

from ohsn_common.bench import methods
from ohsn_common.interfaces.episode import run_episode
from ohsn_common.mpc.foresight import DETOUR, Foresight, ForesightConfig, rollout_candidates
from ohsn_common.predict.base import Prediction, constant_velocity
from ohsn_common.sim.config import RobotConfig, Scenario
from tests.helpers import hand_episode

RC = RobotConfig()


def crossing_column(n=6, x=3.0, speed=1.0, y0=-5.0, gap=0.8):
    """A column of people walking north across the robot's straight line y = 0 at x = 3."""
    pos = np.array([[x, y0 - gap * i] for i in range(n)])
    vel = np.tile([0.0, speed], (n, 1))
    return pos, vel


def test_straight_would_collide_and_foresight_goes_around_or_waits():
    pos, vel = crossing_column(y0=-2.0)
    pred = Prediction(constant_velocity(pos, vel, 24, 0.25), np.zeros((len(pos), 25)), 0.25)
    margin = np.full(len(pos), 0.6 + 0.3)
    fs = Foresight(RC, 0.3)
    x0, goal = np.array([0.0, 0.0, 0.0]), np.array([8.0, 0.0])
    plan = fs.plan(x0, 1.0, goal, pred, margin)
    straight, _ = rollout_candidates(x0, 1.0, goal, np.array([[DETOUR, 0.0, 1.0, 4]]), 24, 0.25,
                                     fs._lim, RC.goal_tolerance)  # fmt: skip
    gaps = lambda xs: np.hypot(*(xs[:, None, :2] - pred.pos.transpose(1, 0, 2)).transpose(2, 0, 1))  # noqa: E731
    assert gaps(straight[0]).min() < 0.6  # straight on runs into the column
    assert gaps(plan.states).min() > 0.6  # the chosen plan does not
    assert plan.conflict_step > 24
    # It still heads for the goal: the plan ends closer than it started.
    assert np.hypot(*(plan.states[-1, :2] - goal)) < 8.0 - 2.0


def test_candidates_respect_the_robots_limits():
    fs = Foresight(RC, 0.3, ForesightConfig())
    _, us = rollout_candidates(np.zeros(3), 0.3, np.array([5.0, 5.0]), fs._specs, 24, 0.25,
                                fs._lim, RC.goal_tolerance)  # fmt: skip
    assert us[..., 0].min() >= RC.v_min - 1e-12 and us[..., 0].max() <= RC.v_max + 1e-12
    assert np.abs(us[..., 1]).max() <= RC.omega_max + 1e-12
    dv = np.abs(np.diff(np.concatenate([np.full((len(us), 1), 0.3), us[..., 0]], 1), axis=1))
    assert dv.max() <= RC.accel_max * 0.25 + 1e-9


def test_closed_loop_crossing_column_is_passed_without_contact():
    pos, _ = crossing_column(y0=-2.5)
    goals = [(p[0], 20.0) for p in pos]
    ep = hand_episode((0.0, 0.0, 0.0), (8.0, 0.0), [tuple(p) for p in pos], goals,
                      scenario=Scenario(name="hand"))  # fmt: skip
    rec = run_episode(methods.build("mpc-h6-nocoop-cv-fs", ep.scenario), ep)
    assert rec.outcome == "success"
    assert rec.min_separation_m is not None and rec.min_separation_m > 0.0
    assert math.isfinite(rec.time_s)


def no_people(steps):
    return Prediction(np.zeros((0, steps + 1, 2)), np.zeros((0, steps + 1)), 0.25)


def test_a_free_approach_keeps_top_speed_to_the_goal_replanned_every_step():
    # Nobody about, the goal 3 m ahead: replanning every step as the planner does, the chosen
    # plan drives at top speed until it is inside the goal tolerance. A one-step lag in the
    # switch price (the previous plan compared a step late) and counting where a candidate
    # stands after arriving both made it creep at 0.6 m/s over the last 1.5 m.
    fs = Foresight(RC, 0.3)
    x, v, goal, steps = np.array([0.0, 0.0, 0.0]), 1.0, np.array([3.0, 0.0]), 24
    speeds = []
    while np.hypot(*(x[:2] - goal)) >= RC.goal_tolerance:
        plan = fs.plan(x, v, goal, no_people(steps), np.zeros(0), steps=steps)
        v = float(plan.inputs[0, 0])
        x = plan.states[1]
        speeds.append(v)
    assert min(speeds) == RC.v_max and len(speeds) == math.ceil((3.0 - RC.goal_tolerance) / 0.25)


def test_the_previous_plan_is_compared_at_the_same_times():
    fs = Foresight(RC, 0.3)
    x0, goal, steps = np.array([0.0, 0.0, 0.0]), np.array([8.0, 0.0]), 24
    plan = fs.plan(x0, 1.0, goal, no_people(steps), np.zeros(0), steps=steps)
    prev = fs.previous_plan(steps)
    assert prev is not None
    # Planned a step ago: its states[1] is now, so what it intends next is states[2].
    np.testing.assert_array_equal(prev[0], plan.states[2, :2])


def test_a_robot_that_cannot_see_behind_never_plans_to_back_up():
    import dataclasses

    from ohsn_common.mpc.planner import make_planner
    from ohsn_common.sim.config import SensorConfig
    from ohsn_common.state import Observation, RobotState

    # Someone walking straight at the robot, close: with all-round sensing, backing off is
    # among the plans; with a 270° lidar the rear is blind and no plan (nor the QP) reverses.
    pos, vel = np.array([[1.2, 0.0]]), np.array([[-1.0, 0.0]])
    obs = Observation(0.0, np.array([0]), pos, vel)
    robot, goal = RobotState(0.0, 0.0, 0.0, 0.0, 0.0), np.array([6.0, 0.0])
    for fov, may_reverse in ((360.0, True), (270.0, False)):
        sc = Scenario(name="hand", sensor=dataclasses.replace(SensorConfig(), fov_deg=fov))
        planner = make_planner(sc, "cv")
        assert (planner.robot_cfg.v_min < 0) == may_reverse
        assert (planner.foresight._specs[:, 2].min() < 0) == may_reverse  # backing-off plans
        step = planner.step(robot, goal, obs, np.zeros(1), 6)
        if not may_reverse:
            assert step.result.inputs[:, 0].min() >= -1e-6
            assert step.plan is not None and step.plan.inputs[:, 0].min() >= 0.0
    # A service plans with its track filter's field of view, whatever the world model says.
    assert make_planner(Scenario(name="hand"), "cv", fov_deg=90.0).robot_cfg.v_min == 0.0


def test_the_conflict_score_is_every_persons_penetration_summed_however_many_are_left_out():
    # score_candidates leaves out, per step, whoever is farther from the start than any
    # candidate's reach plus their margin (_near_people): the conflict part of the cost must
    # still be the brute-force sum over everyone, for crowds near and far.
    from ohsn_common.mpc.foresight import score_candidates

    fs = Foresight(RC, 0.3)
    rng = np.random.default_rng(3)
    x0, goal = np.array([0.0, 0.0, 0.0]), np.array([30.0, 0.0])  # never reached in 6 s
    xs, _ = rollout_candidates(x0, 1.0, goal, fs._specs, 24, 0.25, fs._lim, RC.goal_tolerance)
    decay = 0.9 ** np.arange(25)
    for _ in range(20):
        n = 15
        pos = rng.uniform(-12.0, 12.0, (n, 2))
        vel = rng.normal(0.0, 1.0, (n, 2))
        peds = constant_velocity(pos, vel, 24, 0.25)
        need = rng.uniform(0.6, 1.5, (n, 25))

        def cost(p, nd):
            return score_candidates(xs, p, nd, goal, RC.goal_tolerance, np.zeros((0, 2)),
                                    40.0, 0.9, 1.0, 0.5, 8)  # fmt: skip

        with_crowd, first = cost(peds, need)
        empty, _ = cost(np.zeros((0, 25, 2)), np.zeros((0, 25)))
        dist = np.hypot(*(xs[:, None, :, :2] - peds[None]).transpose(3, 0, 1, 2))  # (K, n, T+1)
        gap = np.maximum(need[None] - dist, 0.0)[:, :, 1:]
        pen = (gap.sum(axis=1) * decay[1:][None]).sum(axis=1)
        assert np.allclose(with_crowd - empty, 40.0 * pen, rtol=1e-12, atol=1e-9)
        hit = gap.max(axis=1) > 0  # (K, T)
        assert np.array_equal(first, np.where(hit.any(axis=1), hit.argmax(axis=1) + 1, 25))
