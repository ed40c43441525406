"""The simulator's loop on a fake runtime: lockstep steps when the command for its Tracks
comes, with zero after LOCKSTEP_CMD_TIMEOUT_S while the MPC is alive, not at all while it is
down; realtime steps every dt with the freshest command."""

import numpy as np
import pytest

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.sim.scenarios import load_scenario
from services.sim_source.core import SimSource
from services.sim_source.loop import LOCKSTEP_CMD_TIMEOUT_S, SimLoop
from tests.fake_runtime import FakeRuntime


def sim(lockstep: bool, until: float) -> tuple[FakeRuntime, SimLoop]:
    rt = FakeRuntime("sim_source", until=until)
    sc = load_scenario("mid")
    loop = SimLoop(rt, SimSource(sc, 0, 0, 1), rt.robot_id, lockstep, sc.dt)
    return rt, loop


def mpc(rt: FakeRuntime, delay: float, v: float = 0.5, upto: float = 1e9) -> None:
    """An MPC that answers every Tracks `delay` later (while the fake time is below `upto`)."""

    def answer(now: float, tracks: m.Message) -> None:
        if now >= upto:
            return
        seq, t = tracks.header.seq, tracks["t"]
        cmd = {"t": t, "tracks_seq": seq, "v": v, "omega": 0.0, "mode": "nominal"}
        plan = {"t": t, "tracks_seq": seq, "plan": np.zeros((2, 3)), "h": 4, "solve_ms": 1.0,
                "ok": True, "fallback": "", "mode": "nominal"}  # fmt: skip
        rt.at(now + delay, tp.CMD_VEL, m.VELOCITY_CMD, cmd, source="mpc")
        rt.at(now + delay, tp.PLAN, m.MPC_PLAN, plan, source="mpc")

    rt.reply(tp.TRACKS, m.TRACKS, answer)


def tracks_times(rt: FakeRuntime) -> np.ndarray:
    return np.array([t for t, _ in rt.published(tp.TRACKS, m.TRACKS)])


def test_lockstep_steps_as_soon_as_the_command_comes():
    rt, loop = sim(lockstep=True, until=2.0)
    rt.alive_at(0.0, "mpc")
    mpc(rt, delay=0.1)
    loop.run(on_episode=lambda: None)
    times = tracks_times(rt)
    assert len(times) >= 15 and np.allclose(np.diff(times), 0.1, atol=0.006)
    odom = [o for _, o in rt.published(tp.ODOM, m.ODOMETRY)]
    assert [o["t"] for o in odom[:3]] == pytest.approx([0.0, 0.25, 0.5])  # simulated time
    assert odom[-1]["v"] > 0.1 and rt.counters["cmd_timeouts"] == 0
    assert loop.src.meter is not None and loop.latencies[0] == pytest.approx(100.0, abs=1e-6)


def test_lockstep_steps_with_zero_when_a_live_mpc_stays_silent():
    rt, loop = sim(lockstep=True, until=3 * LOCKSTEP_CMD_TIMEOUT_S + 0.2)
    rt.alive_at(0.0, "mpc")
    loop.run(on_episode=lambda: None)
    times = tracks_times(rt)
    assert np.allclose(np.diff(times), LOCKSTEP_CMD_TIMEOUT_S, atol=0.006) and len(times) == 4
    assert rt.counters["cmd_timeouts"] == 3
    assert all(o["v"] == 0.0 for _, o in rt.published(tp.ODOM, m.ODOMETRY))


def test_lockstep_waits_while_the_mpc_is_down_and_steps_when_it_is_back():
    rt, loop = sim(lockstep=True, until=5.5)
    rt.alive_at(0.0, "mpc")
    mpc(rt, delay=0.1, upto=0.25)  # answers the first three Tracks, then dies
    rt.alive_at(0.35, "mpc", up=False)
    rt.alive_at(5.0, "mpc", up=True)  # a new process: it never saw the Tracks sent at 0.3
    loop.run(on_episode=lambda: None)
    times = tracks_times(rt)
    assert times[:4] == pytest.approx([0.0, 0.1, 0.2, 0.3], abs=0.006)
    assert times[4] == pytest.approx(5.0, abs=0.006)  # no step while it was down, one at once
    assert rt.counters["cmd_timeouts"] == 1  # the step it could not answer: zero


def test_realtime_steps_every_dt_with_the_freshest_command():
    rt, loop = sim(lockstep=False, until=2.0)
    mpc(rt, delay=0.05, upto=1.0)
    loop.run(on_episode=lambda: None)
    times = tracks_times(rt)
    assert np.allclose(np.diff(times), 0.25, atol=0.011) and len(times) == 9
    v = [o["v"] for _, o in rt.published(tp.ODOM, m.ODOMETRY)]
    # Moving while commands come; 3 steps (0.75 s) after the last one, zero.
    assert v[1] > 0.0 and v[-1] < v[4]
