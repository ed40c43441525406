"""The MPC's rehearsal: when it runs (only before a Tracks that is predictably due), and that it
changes no command (the twin planner shares the solvers, not the state)."""

import numpy as np
import pytest

from ohsn_common.mpc.config import MpcConfig
from ohsn_common.mpc.planner import make_planner
from ohsn_common.sim.scenarios import load_scenario
from ohsn_common.state import Observation, RobotState
from services.mpc import rehearsal
from services.mpc.rehearsal import GAPS, LEAD_S, Rehearsal


def steady(r: Rehearsal, period: float = 0.25, n: int = GAPS + 1, t0: float = 1.0) -> float:
    """`n` Tracks `period` apart; the arrival of the last."""
    for k in range(n):
        r.saw(t0 + k * period, k)
    return t0 + (n - 1) * period


def test_rehearses_once_lead_before_a_steady_tracks_is_due():
    done = []
    r = Rehearsal(done.append)
    last = steady(r)
    assert r.due_at() == pytest.approx(last + 0.25 - LEAD_S)
    assert not r.run_if_due(last + 0.1) and done == []
    assert r.run_if_due(last + 0.25 - LEAD_S) and done == [GAPS]  # the last step's inputs
    assert r.due_at() is None and not r.run_if_due(last + 0.245)  # once per Tracks
    r.saw(last + 0.25, "next")
    assert r.due_at() == pytest.approx(last + 0.5 - LEAD_S)


def test_not_before_the_rate_is_known_nor_when_it_is_unsteady_or_fast():
    r = Rehearsal(lambda _: None)
    steady(r, n=GAPS)  # one gap short of judging the period
    assert r.due_at() is None
    r = Rehearsal(lambda _: None)
    for k, t in enumerate(np.cumsum([0.25] * GAPS + [0.25 + 2 * rehearsal.JITTER_S])):
        r.saw(float(t), k)
    assert r.due_at() is None  # one late Tracks: the next arrival is not predictable enough
    r = Rehearsal(lambda _: None)
    steady(r, period=rehearsal.MIN_PERIOD_S / 2)
    assert r.due_at() is None  # at high rates the caches stay warm


def test_a_rehearsal_that_would_run_into_the_tracks_is_skipped():
    done = []
    r = Rehearsal(done.append)
    last = steady(r)
    assert not r.run_if_due(last + 0.25 - LEAD_S / 4) and done == []  # the loop was busy
    assert r.due_at() is None  # skipped, not postponed


def test_a_step_without_inputs_is_not_rehearsed_but_keeps_the_rate():
    done = []
    r = Rehearsal(done.append)
    last = steady(r)
    r.saw(last + 0.25, None)  # its step failed: nothing worth running again
    assert r.due_at() is None and not r.run_if_due(last + 0.5 - LEAD_S) and done == []
    r.saw(last + 0.5, "next")
    assert r.due_at() == pytest.approx(last + 0.75 - LEAD_S)


def test_a_clock_that_starts_over_forgets_the_rate():
    r = Rehearsal(lambda _: None)
    last = steady(r)
    r.saw(last - 10.0, "again")
    assert len(r.arrivals) == 1 and r.due_at() is None


def test_rehearsing_on_the_twin_changes_no_step_of_the_planner():
    sc = load_scenario("high")
    cfg = MpcConfig(dt=sc.dt)
    rng = np.random.default_rng(5)
    steps = []
    for k in range(6):
        pos = rng.uniform(-1, 5, (7, 2))
        obs = Observation(k * sc.dt, np.arange(7), pos, rng.uniform(-1, 1, (7, 2)))
        steps.append((RobotState(0.3 * k, 0.1, 0.05, 0.6, 0.1), np.array([8.0, 1.0]), obs,
                      rng.uniform(0, 1, 7), 3 + k % 4))  # fmt: skip
    alone = make_planner(sc, cfg=cfg)
    rehearsed = make_planner(sc, cfg=cfg)
    twin = rehearsed.twin()
    assert twin.mpc._qps is rehearsed.mpc._qps  # the same solvers, built once
    for k, s in enumerate(steps):
        twin.step(*steps[(k + 3) % len(steps)])  # whatever the twin plans, the real one is alone
        a, b = alone.step(*s).result, rehearsed.step(*s).result
        assert a.ok and b.ok
        np.testing.assert_array_equal(a.inputs, b.inputs)
        np.testing.assert_array_equal(a.plan, b.plan)
