"""Stage I's service loop on a fake runtime: every pair answered in order under lockstep,
except a restart's backlog (Tracks that came before its liveliness token), which no peer waits
for and which only extends the histories; realtime answers the newest pair, backlog or not."""

import numpy as np
import pytest

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.coop.infer import CoopEstimator
from ohsn_common.state import RobotState
from services.coop_inference.__main__ import run_loop
from tests.fake_runtime import FakeRuntime

DT = 0.25


@pytest.fixture(scope="module")
def estimator() -> CoopEstimator:
    return CoopEstimator()


def perceive(rt: FakeRuntime, at: float, k: int) -> None:
    """The source's step k at fake time `at`: Odometry, then Tracks of two people walking."""
    t = k * DT
    rt.at(at, tp.ODOM, m.ODOMETRY, {"t": t, "x": 0.0, "y": 0.0, "theta": 0.0, "v": 0.5,
                                    "omega": 0.0}, source="sim_source")  # fmt: skip
    pos = np.array([[3.0 - t, 0.5], [-2.0, 2.0 - t]])
    vel = np.array([[-1.0, 0.0], [0.0, -1.0]])
    rt.at(at, tp.TRACKS, m.TRACKS, {"t": t, "ids": np.array([4, 9]), "pos": pos, "vel": vel},
          seq=k, source="sim_source")  # fmt: skip


def answered(rt: FakeRuntime) -> list[int]:
    return [p["tracks_seq"] for _, p in rt.published(tp.COOP, m.COOP_PROBS)]


@pytest.mark.parametrize("lockstep", [True, False])
def test_a_restarts_backlog_extends_the_history_and_only_lockstep_skips_it(estimator, lockstep):
    estimator.reset()
    rt = FakeRuntime("coop_inference", until=2.0)
    for k in range(3):  # queued while the service settles before its token (0.3 s)
        perceive(rt, 0.05 * (k + 1), k)
    for k in range(3, 6):
        perceive(rt, 0.5 + 0.2 * k, k)
    run_loop(rt, estimator, rt.robot_id, lockstep)
    if lockstep:
        assert answered(rt) == [3, 4, 5]
    else:  # the newest pair of the backlog, then each new one
        assert answered(rt) == [2, 3, 4, 5]
    # Lockstep keeps the whole backlog in the histories (the last window holds six steps of both
    # people); realtime skipped the older pairs altogether (four steps).
    window = estimator.history.window(np.array([4, 9]), RobotState(0.0, 0.0, 0.0, 0.5, 0.0))
    assert window.mask[:, 1:].sum() == 2 * (6 if lockstep else 4)
    assert rt.counters["step_errors"] == 0
