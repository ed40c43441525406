"""Stage III MPC: margins by cooperation, CBF along plans, horizon switches, fallbacks, guards."""

import math

import numpy as np
import pytest
import scipy.sparse as sp

from ohsn_common.interfaces.episode import run_episode
from ohsn_common.mpc import qp as qpmod
from ohsn_common.mpc import solver
from ohsn_common.mpc.config import MpcConfig
from ohsn_common.mpc.controller import SLOT_BUCKETS, InvalidInputError, MpcController, rollout
from ohsn_common.mpc.policy import FixedHorizon, MpcPolicy, NoCoop
from ohsn_common.predict.base import Prediction, constant_velocity
from ohsn_common.sim.config import RobotConfig
from ohsn_common.sim.kinematics import unicycle_step
from ohsn_common.sim.scenarios import BUILTIN, make_episode
from ohsn_common.state import Observation, RobotState

RC = RobotConfig()
CFG = MpcConfig()


def drive_past(p_coop, steps=70, h=8):
    """Robot from the origin to (8, 0) past a standing person at (4, 0.05)."""
    mpc = MpcController(RC, 0.3, CFG)
    x = y = th = v = w = 0.0
    closest = math.inf
    for _ in range(steps):
        r = mpc.solve(
            RobotState(x, y, th, v, w),
            np.array([8.0, 0.0]),
            np.array([[4.0, 0.05]]),
            np.zeros((1, 2)),
            np.array([p_coop]),
            h,
        )
        assert r.ok
        v, w = r.command.v, r.command.omega
        x, y, th = unicycle_step(x, y, th, v, w, 0.25)
        closest = min(closest, math.hypot(x - 4.0, y - 0.05))
    return closest, (x, y)


def test_static_person_avoided_with_margin_of_its_cooperation():
    coop, end_c = drive_past(1.0)
    non, end_n = drive_past(0.0)
    need_c = RC.radius + 0.3 + CFG.d_safety(1.0)
    need_n = RC.radius + 0.3 + CFG.d_safety(0.0)
    assert coop >= need_c - 0.02 and non >= need_n - 0.02
    assert coop < non - 0.1  # the cooperative person is passed measurably closer
    for end in (end_c, end_n):  # and both runs reach the goal
        assert math.hypot(end[0] - 8.0, end[1]) < 0.3


def crowd_states(n_states=40, seed=3):
    """(robot, goal, obs) triples from real mid-scenario episodes driven by the MPC."""
    sc = BUILTIN["mid"]
    out = []
    policy = MpcPolicy(sc, FixedHorizon(6), NoCoop())
    from ohsn_common.sim.world import World

    for i in range(4):
        world = World(make_episode(sc, seed, i))
        policy.reset()
        while not world.done and len(out) < n_states * (i + 1) // 4:
            obs = world.observe()
            out.append((world.robot, world.goal.copy(), obs))
            world.step(policy.act(world.robot, world.goal, obs))
    return out


def test_cbf_condition_holds_along_planned_trajectories():
    gamma = CFG.gamma
    checked = 0
    for robot, goal, obs in crowd_states():
        mpc = MpcController(RC, 0.3, CFG)
        r = mpc.solve(robot, goal, obs.pos, obs.vel, np.zeros(len(obs)), 8)
        if not r.ok or r.max_slack > 1e-6:
            continue
        full = Prediction(
            constant_velocity(obs.pos, obs.vel, 8, 0.25), np.zeros((len(obs), 9)), 0.25
        )
        sel, _ = mpc.select(np.array([robot.x, robot.y, robot.theta]), full, np.zeros(len(obs)), 8)
        R = RC.radius + 0.3 + CFG.d_safety(0.0)
        for i in range(len(sel)):
            h = [math.hypot(*(r.plan[k, :2] - sel.pos[i, k])) - R for k in range(9)]
            for k in range(1, 9):
                # The tangent linearisation makes every row conservative: the
                # unrolled DTCBF condition h_k >= (1-γ)^k h_0 holds exactly.
                assert h[k] >= (1 - gamma) ** k * h[0] - 1e-3
            checked += 1
    assert checked > 20


def test_horizon_changes_between_steps_are_safe():
    sc = BUILTIN["high"]

    class Switching(FixedHorizon):
        def __init__(self):
            super().__init__(1)
            self.k = 0

        def horizon(self, robot, goal, obs, p):
            self.k += 1
            return [10, 1, 7, 2, 10, 3][self.k % 6]

    policy = MpcPolicy(sc, Switching(), NoCoop())
    rec = run_episode(policy, make_episode(sc, 5, 0))
    assert rec.fallbacks == 0
    assert set(rec.horizons) == {1, 2, 3, 7, 10}


def test_same_input_same_output():
    robot, goal, obs = crowd_states(8)[-1]
    a = MpcController(RC, 0.3, CFG).solve(robot, goal, obs.pos, obs.vel, np.full(len(obs), 0.5), 7)
    b = MpcController(RC, 0.3, CFG).solve(robot, goal, obs.pos, obs.vel, np.full(len(obs), 0.5), 7)
    assert a.command == b.command
    np.testing.assert_array_equal(a.plan, b.plan)


@pytest.mark.parametrize(
    "mutate",
    [
        lambda r, g, p, v, c: (RobotState(math.nan, r.y, r.theta, r.v, r.omega), g, p, v, c),
        lambda r, g, p, v, c: (r, np.array([math.inf, 0.0]), p, v, c),
        lambda r, g, p, v, c: (
            r,
            g,
            np.vstack([p, [[math.nan, 1.0]]]),
            np.vstack([v, [[0, 0]]]),
            np.append(c, 0),
        ),
        lambda r, g, p, v, c: (r, g, p, v[:-1], c),
        lambda r, g, p, v, c: (r, g, p, v, c + 2.0),
    ],
)
def test_bad_inputs_rejected_clearly(mutate):
    robot, goal, obs = crowd_states(8)[-1]
    assert len(obs) >= 1
    args = mutate(robot, goal, obs.pos, obs.vel, np.zeros(len(obs)))
    with pytest.raises(InvalidInputError):
        MpcController(RC, 0.3, CFG).solve(*args, 5)
    with pytest.raises(InvalidInputError, match="horizon"):
        MpcController(RC, 0.3, CFG).solve(robot, goal, obs.pos, obs.vel, np.zeros(len(obs)), 0)


def test_policy_stops_safely_on_garbage_observation():
    sc = BUILTIN["low"]
    policy = MpcPolicy(sc, FixedHorizon(5), NoCoop())
    bad = Observation(0.0, np.array([1]), np.array([[np.nan, 0.0]]), np.zeros((1, 2)))
    cmd = policy.act(RobotState(0, 0, 0, 0.8, 0.3), np.array([5.0, 0.0]), bad)
    assert cmd.v == pytest.approx(0.3) and cmd.omega == 0.0  # braking at the acceleration limit
    assert policy.step_stats()["fallback"] == "invalid_input"


def test_solver_failure_falls_back_to_shifted_plan_then_brakes(monkeypatch):
    mpc = MpcController(RC, 0.3, CFG)
    robot = RobotState(0, 0, 0, 0.5, 0)
    goal = np.array([6.0, 0.0])
    none = np.zeros((0, 2))
    good = mpc.solve(robot, goal, none, none, np.zeros(0), 4)
    assert good.ok
    monkeypatch.setattr(
        solver.PiqpQp, "solve", lambda self: (False, np.zeros(self.nv), "PIQP_MAX_ITER_REACHED")
    )
    seq = [mpc.solve(robot, goal, none, none, np.zeros(0), 4) for _ in range(5)]
    kinds = [r.fallback for r in seq]
    assert kinds[:3] == ["shifted_plan"] * 3 and kinds[3:] == ["brake", "brake"]
    assert seq[0].command.v == pytest.approx(good.inputs[1, 0])
    assert seq[-1].command.v == 0.0
    assert mpc.failures == 5


def test_forced_iteration_limit_is_caught_not_trusted():
    cfg = MpcConfig(max_iter=1)
    mpc = MpcController(RC, 0.3, cfg)
    robot, goal, obs = crowd_states(8)[-1]
    r = mpc.solve(robot, goal, obs.pos, obs.vel, np.zeros(len(obs)), 8)
    assert not r.ok and r.fallback == "brake" and "MAX_ITER" in r.status


def test_pattern_guard_rejects_a_changed_sparsity_pattern():
    rows = np.array([0, 1, 1])
    cols = np.array([0, 0, 1])
    m = solver._Csc(rows, cols, np.array([1.0, 2.0, 3.0]), (2, 2))
    m.set(rows, cols, np.array([4.0, 5.0, 6.0]))
    np.testing.assert_array_equal(m.m.toarray(), [[4, 0], [5, 6]])
    with pytest.raises(solver.PatternChangedError):
        m.set(np.array([0, 1, 0]), np.array([0, 1, 1]), np.ones(3))


def test_piqp_update_with_changed_pattern_really_is_wrong():
    """Why the guard exists: PIQP accepts the changed pattern and answers wrongly."""
    import piqp

    c = np.array([-1.0, -1.0])
    s = piqp.SparseSolver()
    s.setup(sp.csc_matrix(np.diag([2.0, 2.0])), c, None, None, None, None, None, None, None)
    s.solve()
    s.update(P=sp.csc_matrix(np.triu([[2.0, 1.0], [1.0, 2.0]])))
    s.solve()
    truth = np.linalg.solve([[2.0, 1.0], [1.0, 2.0]], -c)
    assert not np.allclose(s.result.x, truth, atol=1e-3)


@pytest.mark.parametrize("h", [1, 2, 5, 10])
@pytest.mark.parametrize("n_slots", SLOT_BUCKETS[:5])
def test_fill_writes_exactly_the_declared_pattern(h, n_slots):
    """The numba kernel has no bounds checks: it must write exactly nnz_counts() entries."""
    n = min(n_slots, 3)
    big = 10_000
    bufs = [np.zeros(big, np.int64), np.zeros(big, np.int64), np.zeros(big)]
    args = (
        np.zeros(3), np.zeros((h + 1, 3)), np.zeros((h, 2)), np.zeros(2), np.tile([5.0, 0], (h, 1)),
        np.ones(h), np.ones((n, h + 1, 2)), np.full((n, h + 1), 0.9), np.zeros(n),
        np.array([-0.5, 1, 2, 2]), qpmod.weights_vector(CFG),
    )  # fmt: skip
    counts = qpmod.fill_qp(
        h, n_slots, *args, *bufs, np.zeros(big), *[b.copy() for b in bufs], np.zeros(big),
        *[b.copy() for b in bufs], np.zeros(big), np.zeros(big), np.zeros(big), np.zeros(big),
    )  # fmt: skip
    assert tuple(counts) == qpmod.nnz_counts(h, n_slots)


def test_never_raises_on_simulated_observations():
    # Whole episodes in every scenario at several horizons: whatever the world
    # produces (nobody visible, a crowd, the robot inside someone's margin).
    for name in ("low", "mid", "high"):
        sc = BUILTIN[name]
        for h in (1, 4, 10):
            rec = run_episode(MpcPolicy(sc, FixedHorizon(h), NoCoop()), make_episode(sc, 11, h))
            assert rec.outcome in ("success", "collision", "timeout")


def test_rollout_matches_world_integrator():
    u = np.array([[0.5, 1.0], [1.0, -2.0], [-0.3, 0.4]])
    xs = rollout(np.array([1.0, 2.0, 3.0]), u, 0.25)
    x, y, th = 1.0, 2.0, 3.0
    for k, (v, w) in enumerate(u):
        x, y, th = unicycle_step(x, y, th, v, w, 0.25)
        np.testing.assert_allclose(xs[k + 1, :2], [x, y], atol=1e-12)
        assert math.isclose(math.remainder(xs[k + 1, 2] - th, 2 * math.pi), 0.0, abs_tol=1e-12)


def test_compiled_rollout_is_bitwise_the_python_integrator():
    """The compiled rollout must move the robot exactly as the plain loop did (the simulator
    and the planners share it; Table I must not change by a bit)."""

    def python_rollout(x0, u, dt):
        x = [list(map(float, x0))]
        for v, w in u:
            px, py, th = x[-1]
            tm = th + 0.5 * w * dt
            x.append([px + v * dt * math.cos(tm), py + v * dt * math.sin(tm), th + w * dt])
        return np.array(x)

    rng = np.random.default_rng(3)
    for k in (1, 2, 7, 24):
        x0 = rng.uniform(-10, 10, 3)
        u = np.column_stack([rng.uniform(-0.5, 1.5, k), rng.uniform(-2, 2, k)])
        for dt in (0.25, 0.4, 0.1):
            ours = rollout(x0, u, dt)
            assert ours.dtype == np.float64 and ours.shape == (k + 1, 3)
            assert np.array_equal(ours, python_rollout(x0, u, dt))
    strided = np.arange(40.0).reshape(10, 4)[:, ::2] / 40  # any layout, any float input
    assert np.array_equal(
        rollout([0, 0, 0], strided, 0.25), python_rollout([0, 0, 0], strided, 0.25)
    )


def test_warm_up_builds_every_pattern_and_leaves_no_state_behind():
    def scene(c: MpcController):
        robot = RobotState(0.0, 0.0, 0.3, 0.4, 0.0)
        peds = np.array([[1.2, 0.4], [2.0, -0.5], [0.5, 1.5]])
        return c.solve(robot, np.array([6.0, 1.0]), peds, np.array([[-0.5, 0.0]] * 3),
                       np.array([0.2, 0.9, 0.5]), 7)  # fmt: skip

    warm = MpcController(RC, 0.3, CFG)
    warm.warm_up(max_peds=8)
    assert {(h, b) for h in range(1, CFG.h_max + 1) for b in (1, 2, 4, 8)} <= set(warm._qps)
    assert warm.failures == 0 and warm._prev_u is None
    a, b = scene(warm), scene(MpcController(RC, 0.3, CFG))
    assert a.ok and b.ok
    np.testing.assert_array_equal(a.inputs, b.inputs)  # same answer as a cold controller
