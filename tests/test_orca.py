"""ORCA against its defining properties and hand-built cases."""

import math

import numpy as np
import pytest

from ohsn_common.sim.orca import agent_velocity, orca_velocities, preferred_velocities

P = dict(neighbor_dist=10.0, max_neighbors=10, time_horizon=5.0, dt=0.25)


def simulate(pos, goals, steps=200, radius=0.3, v_pref=1.0):
    pos = np.array(pos, float)
    goals = np.array(goals, float)
    n = len(pos)
    vel = np.zeros((n, 2))
    rad = np.full(n, radius)
    vmax = np.full(n, v_pref)
    sees = np.ones((n, n), dtype=np.bool_)
    agents = np.arange(n)
    pref = np.zeros((n, 2))
    min_gap = math.inf
    for _ in range(steps):
        preferred_velocities(pos, goals, vmax, P["dt"], pref)
        vel = orca_velocities(pos, vel, rad, pref, vmax, sees, agents, 10.0, 10, 5.0, 0.25)
        pos = pos + vel * P["dt"]
        d = np.linalg.norm(pos[:, None] - pos[None], axis=-1) + np.eye(n) * 1e9
        min_gap = min(min_gap, float(d.min()) - 2 * radius)
    return pos, min_gap


def one(i, pos, vel, pref, radius=0.3, max_speed=1.0, sees=None):
    pos = np.array(pos, float)
    vel = np.array(vel, float)
    out = np.zeros(2)
    n = len(pos)
    sees = np.ones(n, dtype=np.bool_) if sees is None else np.array(sees, dtype=np.bool_)
    fail = agent_velocity(
        i, pos, vel, np.full(n, radius), pref[0], pref[1], max_speed, sees, 10.0, 10, 5.0, 0.25, out
    )
    return out, fail


def test_alone_reaches_preferred_velocity():
    out, fail = one(0, [[0, 0]], [[0, 0]], (0.6, 0.8))
    assert fail == -1
    np.testing.assert_allclose(out, [0.6, 0.8], atol=1e-12)


def test_preferred_velocity_clipped_to_speed_circle():
    out, _ = one(0, [[0, 0]], [[0, 0]], (3.0, 4.0), max_speed=1.0)
    np.testing.assert_allclose(out, [0.6, 0.8], atol=1e-12)


def test_head_on_agents_swerve_and_pass():
    # A small lateral offset: an exactly collinear head-on from rest is ORCA's
    # symmetric deadlock (RVO2's own examples perturb to break it).
    final, gap = simulate([[-4, 0.05], [4, -0.05]], [[4, 0.05], [-4, -0.05]], steps=80)
    assert gap > 0.0
    np.testing.assert_allclose(final[0], [4, 0.05], atol=0.05)
    np.testing.assert_allclose(final[1], [-4, -0.05], atol=0.05)


def test_head_on_first_step_mirror_symmetry():
    pos = np.array([[-2.0, 0.01], [2.0, -0.01]])
    vel = np.array([[1.0, 0.0], [-1.0, 0.0]])
    a, _ = one(0, pos, vel, (1.0, 0.0))
    b, _ = one(1, pos, vel, (-1.0, 0.0))
    # Point reflection through the origin maps agent 0's problem onto agent 1's.
    np.testing.assert_allclose(a, -b, atol=1e-9)
    assert a[1] * b[1] < 0  # they sidestep to opposite sides
    assert abs(a[1]) > 1e-3


def test_crossing_agents_do_not_collide():
    # Slightly asymmetric arrival times (a perfectly mirror-symmetric crossing deadlocks).
    final, gap = simulate([[-4.3, 0], [0, -4]], [[4, 0], [0, 4]], steps=80)
    assert gap > 0.0
    assert np.linalg.norm(final[0] - [4, 0]) < 0.1
    assert np.linalg.norm(final[1] - [0, 4]) < 0.1


def test_crowded_circle_swap_no_collisions():
    n = 12
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False) + np.random.default_rng(1).uniform(
        -0.02, 0.02, n
    )
    start = 5 * np.c_[np.cos(ang), np.sin(ang)]
    final, gap = simulate(start, -start, steps=240)
    assert gap > -1e-3  # reciprocal agents in open space essentially never collide
    assert np.max(np.linalg.norm(final + start, axis=1)) < 0.3  # and they all arrive


def test_output_always_inside_speed_circle():
    rng = np.random.default_rng(0)
    for _ in range(300):
        n = rng.integers(2, 12)
        pos = rng.uniform(-3, 3, (n, 2))
        vel = rng.uniform(-1, 1, (n, 2))
        pref = rng.uniform(-2, 2, 2)
        out, _ = one(0, pos, vel, pref, max_speed=1.0)
        assert np.hypot(*out) <= 1.0 + 1e-9


def test_infeasible_uses_linear_program_3_and_stays_in_circle():
    # Agent 0 boxed in by four agents closing in fast: no velocity satisfies all
    # half-planes, so linearProgram3 (least violation) must run.
    pos = [[0, 0], [0.7, 0], [-0.7, 0], [0, 0.7], [0, -0.7]]
    vel = [[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]]
    out, fail = one(0, pos, vel, (1.0, 0.0), max_speed=0.5)
    assert fail >= 0
    assert np.hypot(*out) <= 0.5 + 1e-9
    # Least violation in a symmetric squeeze: essentially stand still.
    assert np.hypot(*out) < 0.1


def test_overlapping_agents_push_apart():
    pos = [[0, 0], [0.4, 0]]  # combined radius 0.6 > 0.4: already overlapping
    out, _ = one(0, pos, [[0, 0], [0, 0]], (0.0, 0.0))
    assert out[0] < -0.1  # moves away from the other agent


def test_blind_agent_ignores_unseen_neighbour():
    pos = [[0, 0], [1.0, 0]]
    vel = [[1, 0], [-1, 0]]
    out, _ = one(0, pos, vel, (1.0, 0.0), sees=[True, False])
    np.testing.assert_allclose(out, [1.0, 0.0])
    out2, _ = one(0, pos, vel, (1.0, 0.0), sees=[True, True])
    assert np.linalg.norm(out2 - [1, 0]) > 0.1


@pytest.mark.parametrize("k", [1, 3])
def test_max_neighbors_keeps_nearest(k):
    # Only the nearest k neighbours matter: adding far agents beyond k changes nothing.
    pos = np.array([[0, 0], [1.5, 0.2], [3, 0], [4, 0.5], [5, -0.3]], float)
    vel = np.array([[1, 0], [-1, 0], [-1, 0], [-1, 0], [-1, 0]], float)
    out = np.zeros(2)
    agent_velocity(
        0, pos, vel, np.full(5, 0.3), 1.0, 0.0, 1.0, np.ones(5, np.bool_), 10.0, k, 5.0, 0.25, out
    )
    out_near = np.zeros(2)
    agent_velocity(
        0,
        pos[: k + 1],
        vel[: k + 1],
        np.full(k + 1, 0.3),
        1.0,
        0.0,
        1.0,
        np.ones(k + 1, np.bool_),
        10.0,
        k,
        5.0,
        0.25,
        out_near,
    )
    np.testing.assert_allclose(out, out_near)
