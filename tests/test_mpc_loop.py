"""The MPC service's loop on a fake runtime: scripted Tracks, Odometry, CoopProbs and Horizon
in, the commands it publishes (and when) out. Lockstep waits for this step's answers while the
peers can still give them; realtime answers the freshest pair; blind, it stops the robot."""

import numpy as np
import pytest

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.interfaces.fallback import FallbackConfig
from ohsn_common.mpc.config import MpcConfig
from ohsn_common.mpc.planner import Planner
from ohsn_common.sim.config import RobotConfig
from services import pairing
from services.mpc.core import MpcNode
from services.mpc.loop import WAIT_S, MpcLoop
from services.mpc.rehearsal import GAPS, LEAD_S
from tests.fake_runtime import FakeRuntime

PEERS = ("coop_inference", "horizon_policy")


def stack(lockstep: bool, until: float = 3.0, rehearse: bool = True) -> tuple[FakeRuntime, MpcLoop]:
    rt = FakeRuntime("mpc", until=until)
    node = MpcNode(Planner(RobotConfig(), 0.3, MpcConfig()), 6, FallbackConfig())
    loop = MpcLoop(rt, node, rt.robot_id, lockstep, rehearse)
    for peer in PEERS:
        rt.alive_at(0.0, peer)
    rt.at(0.5, tp.GOAL, m.GOAL, {"x": 6.0, "y": 0.0, "ttl_s": 60.0}, source="operator")
    return rt, loop


def perceive(rt: FakeRuntime, at: float, seq: int, t: float) -> None:
    """The source's step: its Odometry, then its Tracks, both at `t`."""
    rt.at(at, tp.ODOM, m.ODOMETRY, {"t": t, "x": 0.0, "y": 0.0, "theta": 0.0, "v": 0.5,
                                    "omega": 0.0}, source="sim_source")  # fmt: skip
    rt.at(at, tp.TRACKS, m.TRACKS, {"t": t, "ids": np.array([7]), "pos": np.array([[2.0, 0.5]]),
                                    "vel": np.zeros((1, 2))}, seq=seq, source="sim_source")  # fmt: skip


def coop(rt: FakeRuntime, at: float, seq: int, t: float) -> None:
    rt.at(at, tp.COOP, m.COOP_PROBS, {"t": t, "tracks_seq": seq, "ids": np.array([7]),
                                      "p": np.array([0.9])}, source="coop_inference")  # fmt: skip


def horizon(rt: FakeRuntime, at: float, seq: int, t: float, h: int = 3) -> None:
    rt.at(at, tp.HORIZON, m.HORIZON, {"t": t, "tracks_seq": seq, "h": h}, source="horizon_policy")


def run(rt: FakeRuntime, loop: MpcLoop):
    loop.run()
    plans = {p["tracks_seq"]: p for _, p in rt.published(tp.PLAN, m.MPC_PLAN)}
    return [(t, c, plans.get(c["tracks_seq"])) for t, c in rt.published(tp.CMD_VEL, m.VELOCITY_CMD)]


def split(cmds, t: float):
    """The commands sent before `t`, and those from `t` on."""
    return [c for c in cmds if c[0] < t], [c for c in cmds if c[0] >= t]


def test_lockstep_waits_for_both_answers_to_this_step():
    rt, loop = stack(lockstep=True)
    perceive(rt, 1.0, seq=0, t=0.25)
    coop(rt, 1.3, 0, 0.25)
    horizon(rt, 1.6, 0, 0.25, h=3)
    cmds = run(rt, loop)
    # One command, the moment the last answer came, using both; and no blind stop afterwards
    # (in lockstep the simulator waits for us).
    assert [(t, c["tracks_seq"], c["mode"], p["h"]) for t, c, p in cmds] == [(1.6, 0, "nominal", 3)]
    assert rt.counters["commands"] == 1 and rt.counters["lockstep_gave_up"] == 0
    assert rt.counters["stops"] == 0 and rt.state == "running"


def test_lockstep_answers_in_order():
    rt, loop = stack(lockstep=True)
    perceive(rt, 1.0, seq=0, t=0.25)
    perceive(rt, 1.1, seq=1, t=0.5)
    for seq, t, at in ((0, 0.25, 1.3), (1, 0.5, 1.5)):
        coop(rt, at, seq, t)
        horizon(rt, at, seq, t, h=4 + seq)
    cmds = run(rt, loop)
    assert [(t, c["tracks_seq"], c["mode"], p["h"]) for t, c, p in cmds] == [
        (1.3, 0, "nominal", 4),
        (1.5, 1, "nominal", 5),
    ]


def test_lockstep_stops_waiting_for_a_peer_that_dies():
    rt, loop = stack(lockstep=True)
    perceive(rt, 1.0, seq=0, t=0.25)
    coop(rt, 1.1, 0, 0.25)
    rt.alive_at(1.4, "horizon_policy", up=False)
    cmds = run(rt, loop)
    assert [(t, c["mode"], p["h"]) for t, c, p in cmds] == [(1.4, "horizon_stale", 6)]
    assert rt.counters["lockstep_gave_up"] == 1


def test_lockstep_gives_up_on_a_live_peer_after_the_window():
    rt, loop = stack(lockstep=True, until=1.0 + pairing.LOCKSTEP_WAIT_S + 1.0)
    perceive(rt, 1.0, seq=0, t=0.25)
    horizon(rt, 1.2, 0, 0.25)  # the coop answer never comes, its peer stays alive
    cmds = run(rt, loop)
    assert len(cmds) == 1
    t, c, _ = cmds[0]
    assert 1.0 + pairing.LOCKSTEP_WAIT_S <= t < 1.0 + pairing.LOCKSTEP_WAIT_S + WAIT_S + 1e-9
    assert c["mode"] == "coop_stale" and rt.counters["lockstep_gave_up"] == 1


def test_lockstep_does_not_wait_for_a_peer_restarted_after_the_tracks():
    rt, loop = stack(lockstep=True)
    perceive(rt, 1.0, seq=0, t=0.25)
    horizon(rt, 1.1, 0, 0.25)
    rt.alive_at(1.2, "coop_inference", up=False)
    rt.alive_at(1.2, "coop_inference", up=True)  # a new process: it never saw these Tracks
    cmds = run(rt, loop)
    assert [(t, c["mode"]) for t, c, _ in cmds] == [(1.2, "coop_stale")]


def test_realtime_answers_the_freshest_pair_with_fresh_outputs():
    rt, loop = stack(lockstep=False, until=1.5)
    coop(rt, 0.9, 1, 0.5)
    horizon(rt, 0.9, 1, 0.5, h=5)
    for seq, t in ((0, 0.25), (1, 0.5), (2, 0.75)):
        perceive(rt, 1.0, seq, t)
    before, cmds = split(run(rt, loop), 1.0)
    # Blind until the first pair (the goal came at 0.5 s): zero, every control period.
    assert [(c["tracks_seq"], c["mode"]) for _, c, _ in before] == [(-1, "stopped")] * 2
    assert [t for t, _, _ in before] == pytest.approx([0.5, 0.75], abs=WAIT_S + 1e-9)
    # The three pairs arrived together: only the newest is answered, with the newest outputs
    # (they answer an older Tracks, but they are fresh and their senders are alive).
    assert [(t, c["tracks_seq"], c["mode"], p["h"]) for t, c, p in cmds] == [(1.0, 2, "nominal", 5)]
    assert rt.counters["tracks_skipped"] == 2 and rt.counters["commands"] == 1
    assert rt.counters["stops"] == 2


def test_realtime_falls_back_on_outputs_too_old():
    rt, loop = stack(lockstep=False, until=1.5)
    coop(rt, 0.4, 0, 0.25)  # 0.6 s old when the Tracks come
    horizon(rt, 0.9, 0, 0.25, h=5)
    perceive(rt, 1.0, 0, 0.25)
    _, cmds = split(run(rt, loop), 1.0)
    assert [(c["mode"], p["h"]) for _, c, p in cmds] == [("coop_stale", 5)]


def test_realtime_stops_the_robot_when_tracks_go_stale():
    rt, loop = stack(lockstep=False, until=3.0)
    perceive(rt, 1.0, 0, 0.25)
    early, cmds = split(run(rt, loop), 1.0)
    assert cmds[0][0] == 1.0 and cmds[0][1]["mode"] != "stopped"
    stops = cmds[1:]
    fb = FallbackConfig()
    # Blind from 0.75 s after the last pair: a zero command every control period, until the end.
    assert stops and all(
        c["mode"] == "stopped" and c["v"] == c["omega"] == 0.0 for _, c, _ in stops
    )
    assert 1.0 + fb.tracks_max_age_s < stops[0][0] <= 1.0 + fb.tracks_max_age_s + WAIT_S + 1e-9
    gaps = np.diff([t for t, _, _ in stops])
    assert np.all(gaps >= fb.period_s - 1e-9) and np.all(gaps <= fb.period_s + WAIT_S + 1e-9)
    assert len(early) + len(stops) == rt.counters["stops"] and len(stops) >= 5
    assert rt.state == "degraded"
    assert all(c["tracks_seq"] == 0 for _, c, _ in stops)


def test_a_step_that_raises_is_answered_with_a_brake(monkeypatch):
    rt, loop = stack(lockstep=True)

    def broken(*args, **kwargs):
        raise RuntimeError("a bug met by some input")

    monkeypatch.setattr(loop.node, "decide", broken)
    perceive(rt, 1.0, seq=0, t=0.25)
    coop(rt, 1.0, 0, 0.25)
    horizon(rt, 1.0, 0, 0.25)
    cmds = run(rt, loop)
    assert [(t, c["mode"], c["v"], p["fallback"]) for t, c, p in cmds] == [
        (1.0, "fallback", 0.0, "brake")
    ]
    assert rt.counters["step_errors"] == 1 and rt.state == "degraded"


def test_heartbeats_carry_the_counters():
    rt, loop = stack(lockstep=True, until=1.2)
    perceive(rt, 1.0, seq=0, t=0.25)
    coop(rt, 1.0, 0, 0.25)
    horizon(rt, 1.0, 0, 0.25)
    run(rt, loop)
    beats = rt.published("health/mpc", m.HEARTBEAT)
    assert beats and beats[-1][1]["counters"]["commands"] == 1
    assert [t for t, _ in beats] == pytest.approx([0.0, 0.5, 1.0], abs=WAIT_S + 1e-9)


def test_realtime_rehearses_before_each_steady_tracks_and_sends_the_same_commands():
    def periodic(rehearse: bool):
        rt, loop = stack(lockstep=False, until=5.0, rehearse=rehearse)
        when = []
        if rehearse:
            real = loop.rehearse
            loop.rehearsal.rehearse = lambda inputs: (
                when.append(rt.now),
                real(inputs),
            )
        for k in range(16):  # a tracker at 4 Hz; its answers follow 3 ms later
            perceive(rt, 1.0 + 0.25 * k, k, 0.25 * (k + 1))
            coop(rt, 1.003 + 0.25 * k, k, 0.25 * (k + 1))
            horizon(rt, 1.003 + 0.25 * k, k, 0.25 * (k + 1), h=3 + k % 3)
        return rt, run(rt, loop), when

    rt_a, alone, _ = periodic(rehearse=False)
    rt_b, rehearsed, when = periodic(rehearse=True)
    # Each Tracks once the rate is known (GAPS gaps) gets a rehearsal LEAD_S before it is due.
    expect = [1.0 + 0.25 * k - LEAD_S for k in range(GAPS + 1, 17)]
    assert when == pytest.approx(expect) and rt_b.counters["rehearsals"] == len(expect)
    assert rt_a.counters["rehearsals"] == 0
    # Nothing of it went out, and every command and plan is what it was without it.
    assert len(rt_b.bus.sent) == len(rt_a.bus.sent) and rt_b.counters["step_errors"] == 0
    assert len(alone) == len(rehearsed) == 16 + 2  # two blind stops before the first pair
    for (ta, ca, pa), (tb, cb, pb) in zip(alone, rehearsed):
        assert ta == tb and ca.body == cb.body
        if pa is not None:
            np.testing.assert_array_equal(pa["plan"], pb["plan"])


def test_realtime_a_step_that_raises_is_counted_once_and_not_rehearsed():
    rt, loop = stack(lockstep=False, until=5.0)
    decide = loop.node.decide

    def broken_at_12(tracks, *args):
        if tracks.header.seq == 12:
            raise RuntimeError("a bug met by some input")
        return decide(tracks, *args)

    loop.node.decide = broken_at_12
    for k in range(16):
        perceive(rt, 1.0 + 0.25 * k, k, 0.25 * (k + 1))
    cmds = run(rt, loop)
    assert [c["mode"] for _, c, _ in cmds if c["tracks_seq"] == 12] == ["fallback"]
    assert rt.counters["step_errors"] == 1  # the rehearsal did not meet it again
    assert rt.counters["rehearsals"] == len(range(GAPS + 1, 17)) - 1


def test_lockstep_never_rehearses():
    _, loop = stack(lockstep=True)
    assert loop.rehearsal is None and loop.twin is None
