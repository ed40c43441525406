"""Stage III among walls: the route's look-ahead goal, foresight against walls, wall rows in the QP."""

import math

import numpy as np

from ohsn_common.maps.geometry import point_wall_distance
from ohsn_common.maps.known import KnownMap
from ohsn_common.mpc import walls as wallmod
from ohsn_common.mpc.config import MpcConfig
from ohsn_common.mpc.controller import MpcController
from ohsn_common.mpc.foresight import WAIT, Foresight
from ohsn_common.predict.base import Prediction
from ohsn_common.sim.config import RobotConfig
from ohsn_common.sim.kinematics import unicycle_step
from ohsn_common.state import RobotState

RC = RobotConfig()
CFG = MpcConfig()
# A wall across the straight line from (0, 0) to (6, 0), with a gap above y = 2.
BARRIER = np.array([[3.0, -4.0, 3.0, 2.0]])
# A 3 m wide corridor along x.
CORRIDOR = np.array([[-5.0, -1.5, 20.0, -1.5], [-5.0, 1.5, 20.0, 1.5]])


def no_people(steps):
    return Prediction(np.zeros((0, steps + 1, 2)), np.zeros((0, steps + 1)), 0.25)


def test_known_map_lookahead_is_the_goal_in_the_open_and_rounds_a_wall():
    km = KnownMap(RC.radius)
    goal = np.array([6.0, 0.0])
    assert km.lookahead(np.zeros(2), goal, 3.0) is goal  # nothing seen: the goal itself
    km.update(BARRIER)
    q = km.lookahead(np.zeros(2), goal, 3.0)
    assert q[1] > 1.5 and q[0] < 3.0  # heads for the gap, not through the wall
    assert np.hypot(*q) <= 3.0 + 1e-9
    assert km._graph is not None and km._graph.clear(np.zeros(2), q, RC.radius)
    km.update(np.empty((0, 4)))  # nothing new: the same graph
    np.testing.assert_array_equal(km.lookahead(np.zeros(2), goal, 3.0), q)
    open_goal = np.array([0.0, 1.0])  # straight and clear: the goal itself
    assert km.lookahead(np.zeros(2), open_goal, 3.0) is open_goal


def test_foresight_never_picks_a_plan_into_a_wall():
    fs = Foresight(RC, 0.3)
    x0, goal, steps = np.array([0.0, 0.0, 0.0]), np.array([6.0, 0.0]), 24
    blind = fs.plan(x0, 1.0, goal, no_people(steps), np.zeros(0), steps=steps)
    assert np.any(blind.states[:, 0] > 3.0)  # wall-blind: straight on through x = 3
    fs.reset()
    seen = fs.plan(x0, 1.0, goal, no_people(steps), np.zeros(0), steps=steps, walls=BARRIER)
    d = [point_wall_distance(x, y, BARRIER) for x, y in seen.states[:, :2]]
    assert min(d) >= RC.radius + fs.cfg.wall_margin - 1e-6


def test_wall_rows_fill_the_declared_pattern_and_pad():
    h, n_rows = 5, wallmod.W_ROWS
    ref_x = np.column_stack([np.linspace(0, 2, h + 1), np.zeros(h + 1), np.zeros(h + 1)])
    rows = wallmod.wall_rows(h, n_rows, ref_x[0], ref_x, CORRIDOR, 0.4, 0.6)
    assert rows.shape == (h, n_rows, 5)
    # two walls: rows 0-1 active (normals pointing into the corridor), 2-3 padding
    np.testing.assert_allclose(np.sort(rows[:, :2, 1], axis=1), np.tile([-1.0, 1.0], (h, 1)))
    assert np.all(rows[:, 2:, :4] == 0.0) and np.all(rows[:, 2:, 4] == -1.0)
    nnz, nr = wallmod.wall_counts(h, n_rows)
    big = 1000
    g = [np.zeros(big, np.int64), np.zeros(big, np.int64), np.zeros(big)]
    out = wallmod.fill_wall_rows(h, rows, *g, np.zeros(big), np.zeros(big), 7, 3)
    assert tuple(out) == (7 + nnz, 3 + nr)


def drive(walls, goal, start=(0.0, 0.0, 0.0), steps=60, h=8):
    mpc = MpcController(RC, 0.3, CFG)
    x, y, th = start
    v = w = 0.0
    closest = math.inf
    pos, vel = np.array([[4.0, 0.0]]), np.zeros((1, 2))  # a person standing mid-corridor
    for _ in range(steps):
        r = mpc.solve(RobotState(x, y, th, v, w), goal, pos, vel, np.zeros(1), h, walls=walls)
        v, w = r.command.v, r.command.omega
        x, y, th = unicycle_step(x, y, th, v, w, 0.25)
        if walls is not None:
            closest = min(closest, point_wall_distance(x, y, walls))
    return closest, mpc


def test_qp_wall_rows_keep_the_robot_in_a_corridor_and_no_walls_is_todays_qp():
    closest, mpc = drive(CORRIDOR, np.array([10.0, 0.0]))
    assert closest >= RC.radius  # it passed the person without touching a wall
    assert any(len(k) == 3 for k in mpc._qps)  # the pattern with wall rows was used
    _, blind = drive(None, np.array([10.0, 0.0]), steps=5)
    _, empty = drive(np.empty((0, 4)), np.array([10.0, 0.0]), steps=5)
    assert all(len(k) == 2 for k in blind._qps) and set(blind._qps) == set(empty._qps)
    np.testing.assert_array_equal(blind._prev_u, empty._prev_u)


def test_foresight_waits_before_a_doorway_while_someone_comes_through():
    # A wall along x = 3 with a 1.2 m door at |y| < 0.6; the robot stands 1.4 m before the door,
    # its goal beyond it; a person comes through the door towards the robot's side, diagonally.
    door = np.array([[3.0, -6.0, 3.0, -0.6], [3.0, 0.6, 3.0, 6.0]])
    steps = 24
    t = np.arange(steps + 1) * 0.25
    pos = np.array([4.5, 1.5])[None, :] + t[:, None] * np.array([-0.707, -0.707])[None, :]
    pred = Prediction(pos[None], np.zeros((1, steps + 1)), 0.25)
    margin = np.array([RC.radius + 0.3 + CFG.d_safety(0.0)])
    x0, goal = np.array([1.6, 0.0, 0.0]), np.array([6.0, 0.0])
    fs = Foresight(RC, 0.3)
    blind = fs.plan(x0, 0.0, goal, pred, margin, steps=steps)
    # Wall-blind, it slips past the person on a line through the wall beside the door.
    assert min(point_wall_distance(x, y, door) for x, y in blind.states[:, :2]) < RC.radius
    fs.reset()
    seen = fs.plan(x0, 0.0, goal, pred, margin, steps=steps, walls=door)
    assert seen.kind == WAIT
    d = [point_wall_distance(x, y, door) for x, y in seen.states[:, :2]]
    assert min(d) >= RC.radius + fs.cfg.wall_margin - 1e-6
    assert seen.states[-1, 0] > 3.0  # ... and then goes through the door, after the person
    gap = np.hypot(*(seen.states[:, :2] - pos).T)
    assert gap.min() >= margin[0]  # never within the person's margin while waiting


def test_constant_velocity_slides_along_walls_and_is_unchanged_in_the_open():
    from ohsn_common.predict.base import constant_velocity_walls
    from ohsn_common.predict.cv import ConstantVelocity
    from ohsn_common.state import Observation

    # One person walks diagonally into the corridor's upper wall, one along the corridor.
    pos, vel = np.array([[0.0, 0.5], [0.0, -0.5]]), np.array([[1.0, 1.0], [1.0, 0.0]])
    steps, dt, r = 16, 0.25, 0.3
    slid = constant_velocity_walls(pos, vel, steps, dt, CORRIDOR, r)
    d = [point_wall_distance(x, y, CORRIDOR) for x, y in slid[0]]
    assert min(d) >= r - 1e-6  # never through (nor into) the wall
    assert slid[0, -1, 0] > 3.5  # ... it goes on along it (x keeps its 1 m/s)
    # ... beside the wall: stopped within one step (0.25 m at 1 m/s across) of touching it
    assert 1.5 - r - 1.0 * dt <= slid[0, -1, 1] <= 1.5 - r
    straight = pos[1] + dt * np.arange(steps + 1)[:, None] * vel[1]
    np.testing.assert_allclose(slid[1], straight)  # parallel to the walls: plain CV
    cv = ConstantVelocity(dt, r)
    open_obs = Observation(0.0, np.arange(2), pos, vel)
    walled = Observation(0.0, np.arange(2), pos, vel, walls=CORRIDOR)
    blind = cv.predict(RobotState(0, 0, 0, 0, 0), open_obs, np.zeros(2), None, steps)
    np.testing.assert_array_equal(
        blind.pos, pos[:, None] + dt * np.arange(steps + 1)[None, :, None] * vel[:, None]
    )
    seen = cv.predict(RobotState(0, 0, 0, 0, 0), walled, np.zeros(2), None, steps)
    np.testing.assert_array_equal(seen.pos, slid)


def walker(start, vel, steps):
    t = np.arange(steps + 1) * 0.25
    return np.asarray(start, float)[None, :] + t[:, None] * np.asarray(vel, float)[None, :]


def test_pass_caps_shrink_only_the_margin_of_someone_walking_the_robots_way_beside_a_wall():
    steps, robot, goal = 24, np.array([0.0, 1.0]), np.array([10.0, 0.0])
    people = np.stack([
        walker([2.0, 0.3], [0.45, 0.0], steps),   # ahead, the robot's way, 0.3 m off the middle
        walker([6.0, -0.3], [-1.0, 0.0], steps),  # oncoming
        walker([4.0, -0.8], [0.0, 0.0], steps),   # standing
        walker([3.0, 0.0], [0.05, 0.6], steps),   # crossing
    ])  # fmt: skip
    beside_wall, floor = RC.radius + CFG.wall_margin + CFG.pass_slack, RC.radius + 0.3 + CFG.d0
    caps = wallmod.pass_caps(robot, goal, people, 0.25, CORRIDOR, beside_wall, floor, 0.2)
    # The robot is on the walker's left (y > 0.3): 1.2 m to that wall leave 1.2 - beside_wall.
    np.testing.assert_allclose(caps[0], max(floor, 1.2 - beside_wall))
    full = RC.radius + 0.3 + CFG.d_safety(0.0)
    assert caps[0, 0] < full  # ... less than their whole margin: the robot may pass them
    assert np.all(np.isinf(caps[1:]))  # the others keep their whole margins
    # Straight behind them, either side will do: the roomier one (1.8 m to the lower wall).
    behind = wallmod.pass_caps(np.array([0.0, 0.3]), goal, people[:1], 0.25, CORRIDOR,
                               beside_wall, floor, 0.2)  # fmt: skip
    np.testing.assert_allclose(behind[0, 0], 1.8 - beside_wall)
    # In a 10 m hall the same walker has room for the whole margin: no ceiling binds.
    hall = CORRIDOR * np.array([1.0, 10 / 3, 1.0, 10 / 3])
    wide = wallmod.pass_caps(robot, goal, people[:1], 0.25, hall, beside_wall, floor, 0.2)
    assert np.all(wide >= full)


def test_foresight_passes_a_slow_walker_in_a_corridor_instead_of_following():
    # A non-cooperative person walks the robot's way at 0.45 m/s down the middle of a 2.4 m
    # corridor: beside them the robot's disc fits, but not their whole margin.
    narrow = np.array([[-5.0, -1.2, 20.0, -1.2], [-5.0, 1.2, 20.0, 1.2]])
    steps = 24
    pos = walker([1.5, 0.0], [0.45, 0.0], steps)
    margin = np.array([RC.radius + 0.3 + CFG.d_safety(0.0)])
    x0, goal = np.array([0.0, 0.6, 0.0]), np.array([12.0, 0.0])
    plain = Prediction(pos[None], np.zeros((1, steps + 1)), 0.25)
    floor = RC.radius + 0.3 + CFG.d0
    caps = wallmod.pass_caps(x0[:2], goal, plain.pos, 0.25, narrow,
                             RC.radius + CFG.wall_margin + CFG.pass_slack, floor,
                             CFG.pass_same_way)  # fmt: skip
    fs = Foresight(RC, 0.3)
    follows = fs.plan(x0, 1.0, goal, plain, margin, steps=steps, walls=narrow)
    fs.reset()
    passes = fs.plan(x0, 1.0, goal, plain.with_pass_cap(caps), margin, steps=steps,
                     walls=narrow)  # fmt: skip
    assert follows.states[-1, 0] < pos[-1, 0]  # whole margin: it stays behind them
    assert passes.states[-1, 0] > pos[-1, 0] + 1.0  # the ceiling: it is past them in 6 s
    assert passes.conflict_step == steps + 1  # ... inside no margin it was left
    d = [point_wall_distance(x, y, narrow) for x, y in passes.states[:, :2]]
    assert min(d) >= RC.radius + fs.cfg.wall_margin - 1e-6  # walls stay hard


def test_a_failed_solve_never_follows_the_old_plan_into_a_wall():
    # The robot stands 0.35 m below the corridor's upper wall; its last plan turned up into it.
    x0 = np.array([0.0, 1.5 - RC.radius - 0.05, 0.0])
    robot = RobotState(*x0, 0.8, 0.0)
    into = np.array([[0.8, 0.0], [0.8, 1.5], [0.8, 1.5]])
    along = np.array([[0.8, 0.0], [0.8, 0.0], [0.8, 0.0]])
    for prev, walls, kind in [(into, CORRIDOR, "brake"), (along, CORRIDOR, "shifted_plan"),
                              (into, None, "shifted_plan")]:  # fmt: skip
        mpc = MpcController(RC, 0.3, CFG)
        mpc._prev_u = prev
        r = mpc._fallback(x0, robot, 3, "PIQP_PRIMAL_INFEASIBLE", 0, 0.0, walls)
        assert (r.ok, r.fallback) == (False, kind)
        if kind == "brake":
            assert r.command.v < robot.v and r.command.omega == 0.0
        else:
            np.testing.assert_array_equal([r.command.v, r.command.omega], prev[1])


def test_a_growing_map_rebuilds_the_same_route_graph_from_its_last_one():
    from ohsn_common.maps import route as R

    rng = np.random.default_rng(3)
    # Random walls come into view a few at a time, as a robot's map grows (some cut old edges,
    # some sit on old nodes): each step's graph equals the one built from scratch.
    segs = rng.uniform(-5, 5, (30, 2))
    segs = np.hstack([segs, segs + rng.uniform(-1.5, 1.5, (30, 2))])
    km = KnownMap(RC.radius)
    grown = 0
    for k in range(0, 30, 4):
        before = km._graph
        km.update(segs[k : k + 4])
        grown += before is not None
        ref = R.route_graph(km.walls, km._graph.radius)
        np.testing.assert_array_equal(km._graph.nodes, ref.nodes)
        np.testing.assert_array_equal(km._graph.weights.toarray(), ref.weights.toarray())
    assert grown == 7 and km._graph.nodes.shape[0] > 100
    # ... and the free-space test the build uses is is_free's, point for point.
    pts = rng.uniform(-6, 6, (200, 2))
    expect = [R.is_free(p, km.walls, 0.4) for p in pts]
    np.testing.assert_array_equal(R.free_mask(pts, km.walls, 0.4), expect)
