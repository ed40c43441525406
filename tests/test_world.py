"""World dynamics: limits, swept collision, success/timeout, determinism, yielding."""

import dataclasses
import math

import numpy as np

from ohsn_common.sim.config import Scenario
from ohsn_common.sim.scenarios import BUILTIN, make_episode
from ohsn_common.sim.world import World, apply_limits
from ohsn_common.state import Command
from tests.helpers import hand_episode


def test_command_limits_speed_turn_and_acceleration():
    rc = Scenario().robot
    assert apply_limits(Command(5.0, 9.0), 1.0, rc, 0.25) == Command(1.0, 2.0)
    assert apply_limits(Command(1.0, 0.0), 0.0, rc, 0.25).v == 0.5  # 2 m/s² × 0.25 s
    assert apply_limits(Command(-9.0, -9.0), -0.4, rc, 0.25) == Command(-0.5, -2.0)


def test_swept_collision_caught_between_step_ends():
    # A standing human; the robot passes straight through it within one step
    # (ends of the step are both clear of it), so only the swept check sees it.
    sc = dataclasses.replace(Scenario(name="hand"), dt=2.0, time_limit=10.0)
    ep = hand_episode((-1.0, 0.0, 0.0), (5.0, 0.0), [(0.05, 0.0)], scenario=sc, v_pref=1e-3)
    world = World(ep)
    # Accelerate slowly to 1 m/s then cross: with dt = 2 s the accel bound allows 4 m/s.
    info = world.step(Command(1.0, 0.0))
    assert world.robot.x > 0.05 + 0.6  # the step ended beyond the human
    assert info.collision


def test_success_and_timeout():
    sc = dataclasses.replace(Scenario(name="hand"), time_limit=2.0)
    ep = hand_episode((0.0, 0.0, 0.0), (0.5, 0.0), [(5.0, 5.0)], scenario=sc, v_pref=1e-3)
    world = World(ep)
    outcomes = []
    while not world.done:
        outcomes.append(world.step(Command(1.0, 0.0)).outcome)
    assert outcomes[-1] == "success"
    world = World(hand_episode((0.0, 0.0, 0.0), (0.5, 0.0), [(5.0, 5.0)], scenario=sc, v_pref=1e-3))
    infos = [world.step(Command(0.0, 0.0)) for _ in range(8)]
    assert infos[-1].timeout and not any(i.timeout for i in infos[:-1])
    assert math.isclose(infos[-1].t, 2.0)


def test_episodes_are_deterministic_and_method_independent_at_start():
    sc = BUILTIN["mid"]
    a, b = make_episode(sc, 7, 3), make_episode(sc, 7, 3)
    np.testing.assert_array_equal(a.crowd.pos, b.crowd.pos)
    np.testing.assert_array_equal(a.crowd.cooperative, b.crowd.cooperative)
    np.testing.assert_array_equal(a.goal, b.goal)
    assert a.crowd.cooperative.sum() == 5
    c = make_episode(sc, 7, 4)
    assert not np.allclose(a.crowd.pos, c.crowd.pos)
    # Different scenarios with the same seed and index are different crowds.
    d = make_episode(BUILTIN["high"], 7, 3)
    assert not np.allclose(a.goal, d.goal)

    def run(ep):
        w = World(ep)
        for _ in range(40):
            if w.done:
                break
            w.step(Command(0.6, 0.3))
        return w.crowd.pos.copy(), w.robot

    pa, ra = run(make_episode(sc, 7, 3))
    pb, rb = run(make_episode(sc, 7, 3))
    np.testing.assert_array_equal(pa, pb)
    assert ra == rb


def test_spawn_respects_protocol():
    sc = BUILTIN["low"]
    for i in range(20):
        ep = make_episode(sc, 0, i)
        assert np.linalg.norm(ep.goal - ep.robot_start[:2]) >= 8.0
        assert np.all(np.abs(ep.robot_start[:2]) <= 6) and np.all(np.abs(ep.goal) <= 6)
        d = np.linalg.norm(ep.crowd.pos[:, None] - ep.crowd.pos[None], axis=-1) + np.eye(20) * 9
        assert d.min() >= 0.6
        heading = math.atan2(*(ep.goal - ep.robot_start[:2])[::-1])
        assert math.isclose(ep.robot_start[2], heading)


def _lateral_deviation(cooperative: bool) -> float:
    """A human walks along y=0 at the robot, which drives straight at it; how far does it swerve?"""
    sc = dataclasses.replace(Scenario(name="hand"), time_limit=20.0)
    ep = hand_episode(
        (4.0, 0.0, math.pi),
        (-6.0, 0.0),
        [(-4.0, 0.0)],
        human_goals=[(8.0, 0.0)],
        cooperative=[cooperative],
        scenario=sc,
    )
    world = World(ep)
    dev = 0.0
    while not world.done and world.crowd.pos[0, 0] < world.robot.x:
        world.step(Command(1.0, 0.0))
        dev = max(dev, abs(world.crowd.pos[0, 1]))
    return dev


def test_cooperative_human_yields_noncooperative_does_not():
    coop = _lateral_deviation(True)
    noncoop = _lateral_deviation(False)
    assert noncoop < 1e-9  # walks straight into the robot
    assert coop > 0.3  # steps aside


def test_orca_humans_rarely_collide_among_themselves():
    sc = BUILTIN["low"]
    hits = 0
    episodes = 10
    for i in range(episodes):
        w = World(make_episode(sc, 1, i))
        w.robot = dataclasses.replace(w.robot, x=50.0, y=50.0)  # robot far away: humans only
        for _ in range(120):
            hits += w.step(Command(0.0, 0.0)).human_collisions
    assert hits / episodes < 0.2


def test_observation_hides_truth_and_uses_stable_ids():
    w = World(make_episode(BUILTIN["high"], 0, 0))
    o1 = w.observe()
    w.step(Command(0.5, 0.0))
    o2 = w.observe()
    # walls: the map near the robot (a localised robot knows it), empty in the open plane;
    # cov: the track filter's (None straight from the world)
    assert set(vars(o1)) == {"t", "ids", "pos", "vel", "walls", "cov"} and o1.cov is None
    assert o1.walls.shape == (0, 4)
    common = set(o1.ids) & set(o2.ids)
    for i in common:
        j1 = int(np.flatnonzero(o1.ids == i)[0])
        j2 = int(np.flatnonzero(o2.ids == i)[0])
        assert np.linalg.norm(o1.pos[j1] - o2.pos[j2]) < 0.5  # same person, 0.25 s later
