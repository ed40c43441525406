"""Predictors: the interface, the social roll-out's yielding, the oracle, hidden state never read."""

import copy

import numpy as np
import pytest

from ohsn_common.bench import methods
from ohsn_common.interfaces.episode import run_episode, truth_of
from ohsn_common.predict.base import Prediction
from ohsn_common.predict.cv import ConstantVelocity
from ohsn_common.predict.oracle import FuturePredictor
from ohsn_common.predict.social import SocialPredictor
from ohsn_common.sim.scenarios import BUILTIN, make_episode
from ohsn_common.sim.world import World
from ohsn_common.state import Observation, RobotState

ROBOT = RobotState(0.0, 0.0, 0.0, 0.0, 0.0)


def walker_towards_robot_path():
    """A person at (3, -3) walking north at 1 m/s, across the line the robot will drive east."""
    return Observation(0.0, np.array([7]), np.array([[3.0, -3.0]]), np.array([[0.0, 1.0]]))


def robot_path(steps=24, speed=1.0):
    t = 0.25 * np.arange(steps + 1)
    return np.column_stack([speed * t, np.zeros_like(t)])


def closest_to_path(pred: Prediction, path: np.ndarray) -> float:
    return float(np.min(np.hypot(*(pred.pos[0] - path).T)))


def test_cv_is_a_straight_line_with_growing_sigma():
    p = ConstantVelocity().predict(ROBOT, walker_towards_robot_path(), np.zeros(1), None, 8)
    assert p.pos.shape == (1, 9, 2) and p.sigma.shape == (1, 9)
    np.testing.assert_allclose(p.pos[0, -1], [3.0, -1.0])
    assert np.all(np.diff(p.sigma[0]) > 0)


def test_social_cooperative_person_makes_room_for_the_planned_path_noncooperative_does_not():
    obs, path = walker_towards_robot_path(), robot_path()
    sp = SocialPredictor()
    coop = sp.predict(ROBOT, obs, np.array([1.0]), path, 24)
    non = sp.predict(ROBOT, obs, np.array([0.0]), path, 24)
    # Nobody else around: the non-cooperative person walks straight through the robot's path.
    np.testing.assert_allclose(non.pos[0, :, 0], 3.0, atol=1e-9)
    assert closest_to_path(non, path) < 0.3
    # The cooperative one yields to where the robot will be: they never meet.
    assert closest_to_path(coop, path) > 0.6
    half = sp.predict(ROBOT, obs, np.array([0.5]), path, 24)
    assert closest_to_path(non, path) < closest_to_path(half, path) < closest_to_path(coop, path)


def test_social_people_avoid_each_other():
    obs = Observation(0.0, np.array([1, 2]), np.array([[-3.0, 0.0], [3.0, 0.05]]),
                      np.array([[1.0, 0.0], [-1.0, 0.0]]))  # fmt: skip
    p = SocialPredictor().predict(ROBOT, obs, np.zeros(2), np.array([[50.0, 50.0]]), 24)
    gap = np.hypot(*(p.pos[0] - p.pos[1]).T)
    assert gap.min() > 0.6  # head-on: they pass each other instead of colliding


def test_oracle_future_is_the_worlds_future():
    sc = BUILTIN["low"]
    world = World(make_episode(sc, 11, 0))
    fut = FuturePredictor()
    fut.reset(truth_of(world))
    obs = world.observe()
    pred = fut.predict(world.robot, obs, np.zeros(len(obs)), world.robot.position[None], 8)
    for _ in range(8):
        world.step(methods.build("stay", sc).act(world.robot, world.goal, obs))
    here = dict(zip(world.crowd.ids.tolist(), world.crowd.pos))
    for i, traj in zip(obs.ids.tolist(), pred.pos):
        np.testing.assert_allclose(traj[8], here[i], atol=1e-9)  # low: nobody sees the robot


def test_oracle_refuses_to_run_without_the_simulator():
    with pytest.raises(RuntimeError, match="needs the simulator"):
        FuturePredictor().reset(None)


@pytest.mark.parametrize("name", ["mpc-h6", "mpc-h6-social", "mpc-h6-cv", "mpc-h6-cv-fs"])
def test_no_predictor_reads_the_hidden_state(name):
    """Two worlds that look the same to the sensor but differ in what only the simulator knows
    (goals, cooperation flags, random streams) get the same commands from a non-oracle method."""
    sc = BUILTIN["mid"]
    a = make_episode(sc, 5, 2)
    b = copy.deepcopy(a)
    b.crowd.goals = -b.crowd.goals
    b.crowd.cooperative = ~b.crowd.cooperative
    b.crowd._goal_rngs = [np.random.default_rng(99 + i) for i in range(b.crowd.n)]
    policy = methods.build(name, sc)
    assert not policy.uses_truth  # so the harness never hands it the truth
    cmds = []
    for ep in (a, b):
        world = World(ep)
        policy.reset(None)
        obs = world.observe()
        cmds.append([policy.act(world.robot, world.goal, obs) for _ in range(3)])
    assert cmds[0] == cmds[1]


def test_oracle_method_says_it_uses_truth_and_runs_only_with_it():
    sc = BUILTIN["low"]
    policy = methods.build("mpc-h6-future", sc)
    assert policy.uses_truth
    rec = run_episode(policy, make_episode(sc, 3, 0))
    assert rec.outcome in ("success", "collision", "timeout")


def test_the_social_predictor_sees_the_walls_and_predicts_nobody_through_one():
    """Among walls the people's ORCA has them as hard obstacles: someone walking at a wall is
    predicted to stop short of it (a disc's clearance), not to pass; with the walls gone the
    same person walks on, and no walls at all is the open plane's prediction."""
    from ohsn_common.predict.social import SocialPredictor
    from ohsn_common.state import Observation, RobotState

    robot = RobotState(-5.0, -5.0, 0.0, 0.0, 0.0)
    wall = np.array([[1.0, -5.0, 1.0, 5.0]])
    people = (np.arange(2), np.array([[0.0, 0.0], [0.0, 2.0]]), np.array([[1.0, 0.0], [0.8, 0.3]]))
    pred = SocialPredictor()
    among = pred.predict(robot, Observation(0.0, *people, walls=wall), np.zeros(2), None, 16).pos
    free = pred.predict(robot, Observation(0.0, *people), np.zeros(2), None, 16).pos
    assert among[:, :, 0].max() < 1.0 - 0.3  # the disc stays on its side of x = 1
    assert free[:, -1, 0].min() > 2.0  # ... which only the wall stopped
    again = pred.predict(
        robot, Observation(0.0, *people, walls=np.zeros((0, 4))), np.zeros(2), None, 16
    )
    np.testing.assert_array_equal(again.pos, free)
