"""The onboard MPC node's rules, without transport: staleness, dead and frozen peers, stops."""

import numpy as np

from ohsn_common import messages as m
from ohsn_common.interfaces.fallback import FallbackConfig
from ohsn_common.mpc.config import MpcConfig
from ohsn_common.mpc.planner import Planner
from ohsn_common.sim.config import RobotConfig
from services.mpc.core import Decision, MpcNode
from services.pairing import Stamped


def msg(schema, body, seq=0):
    return m.decode(m.encode(schema, body, seq, 0, "test"), schema)


TRACKS = msg(
    m.TRACKS,
    {"t": 1.0, "ids": np.array([7]), "pos": np.array([[2.0, 0.5]]), "vel": np.zeros((1, 2))},
    5,
)
ODOM = msg(m.ODOMETRY, {"t": 1.0, "x": 0.0, "y": 0.0, "theta": 0.0, "v": 0.5, "omega": 0.0})
GOAL = msg(m.GOAL, {"x": 6.0, "y": 0.0, "ttl_s": 2.0})


def coop(seq=5, p=0.9):
    return msg(
        m.COOP_PROBS, {"t": 1.0, "tracks_seq": seq, "ids": np.array([7]), "p": np.array([p])}
    )


def horizon(seq=5, h=8):
    return msg(m.HORIZON, {"t": 1.0, "tracks_seq": seq, "h": h})


def node(peers_up: bool = True):
    n = MpcNode(Planner(RobotConfig(), 0.3, MpcConfig()), 6, FallbackConfig())
    for p in n.PEERS:
        n.peers.on_alive(p, peers_up, now=0.0)
    return n


def test_fresh_inputs_are_nominal_and_used():
    n = node()
    d = n.decide(
        TRACKS, ODOM, GOAL, Stamped(coop(), 10.0), Stamped(horizon(), 10.0), 10.2, lockstep=False
    )
    assert d.cmd["mode"] == "nominal" and d.plan["h"] == 8 and d.cmd["tracks_seq"] == 5


def test_stale_inputs_fall_back_to_conservative_defaults():
    n = node()
    d = n.decide(
        TRACKS, ODOM, GOAL, Stamped(coop(), 10.0), Stamped(horizon(), 10.0), 10.6, lockstep=False
    )
    assert d.cmd["mode"] == "coop_and_horizon_stale" and d.plan["h"] == 6
    d = n.decide(
        TRACKS, ODOM, GOAL, Stamped(coop(), 10.3), Stamped(horizon(), 10.0), 10.6, lockstep=False
    )
    assert d.cmd["mode"] == "horizon_stale"


def test_dead_or_frozen_peer_counts_as_stale():
    n = node()
    n.peers.on_alive("coop_inference", False)
    d = n.decide(
        TRACKS, ODOM, GOAL, Stamped(coop(), 10.0), Stamped(horizon(), 10.0), 10.1, lockstep=False
    )
    assert d.cmd["mode"] == "coop_stale"
    n = node()
    n.peers.beat("horizon_policy", 8.0)  # last heartbeat 2 s ago: frozen
    d = n.decide(
        TRACKS, ODOM, GOAL, Stamped(coop(), 10.0), Stamped(horizon(), 10.0), 10.1, lockstep=False
    )
    assert d.cmd["mode"] == "horizon_stale"


def test_lockstep_pairs_by_sequence_not_age():
    n = node()
    # Old by the clock but answering this very Tracks message: used.
    d = n.decide(
        TRACKS, ODOM, GOAL, Stamped(coop(5), 0.0), Stamped(horizon(5), 0.0), 99.0, lockstep=True
    )
    assert d.cmd["mode"] == "nominal"
    d = n.decide(
        TRACKS, ODOM, GOAL, Stamped(coop(4), 99.0), Stamped(horizon(5), 99.0), 99.0, lockstep=True
    )
    assert d.cmd["mode"] == "coop_stale"


def test_cooperation_widens_or_narrows_the_margin():
    a = node().decide(
        TRACKS, ODOM, GOAL, Stamped(coop(p=1.0), 0), Stamped(horizon(), 0), 0.1, lockstep=False
    )
    b = node().decide(TRACKS, ODOM, GOAL, None, Stamped(horizon(), 0), 0.1, lockstep=False)
    assert b.cmd["mode"] == "coop_stale"
    # Passing a cooperative person, the plan may come closer than past a non-cooperative one.
    da = np.min(np.hypot(*(a.plan["plan"][:, :2] - [2.0, 0.5]).T))
    db = np.min(np.hypot(*(b.plan["plan"][:, :2] - [2.0, 0.5]).T))
    assert da <= db + 1e-9


def test_no_goal_or_stale_tracks_stop():
    n = node()
    assert n.decide(TRACKS, ODOM, None, None, None, 0.0, lockstep=False).cmd["mode"] == "stopped"
    assert n.inputs_stale(0.0, 0.8) and n.inputs_stale(None, 0.0)
    assert not n.inputs_stale(0.0, 0.7)
    s = n.stop(1.0, 5)
    assert s.cmd["v"] == 0.0 and s.cmd["omega"] == 0.0 and s.plan["mode"] == "stopped"


def test_unknown_peers_are_not_trusted():
    """A peer whose liveliness token was never seen is not alive: its stale output is not used."""
    n = node(peers_up=False)
    d = n.decide(TRACKS, ODOM, GOAL, Stamped(coop(), 10.0), Stamped(horizon(), 10.0), 10.1, False)
    assert d.cmd["mode"] == "coop_and_horizon_stale"


def test_every_command_is_within_the_robots_limits():
    """Whatever the solver or a fallback computes (odometry says 20 m/s: the brake fallback
    starts from there), what leaves the node is within [v_min, v_max] x [-w_max, w_max]."""
    rc = RobotConfig()
    n = node()
    fast = msg(m.ODOMETRY, {"t": 1.0, "x": 0.0, "y": 0.0, "theta": 0.0, "v": 20.0, "omega": -20.0})
    for od in (ODOM, fast):
        d = n.decide(TRACKS, od, GOAL, None, None, 0.0, lockstep=False)
        assert rc.v_min <= d.cmd["v"] <= rc.v_max and abs(d.cmd["omega"]) <= rc.omega_max
        m.encode(m.VELOCITY_CMD, d.cmd, 0, 0, "test")  # and it is a valid message
    wild = Decision({"t": 1.0, "tracks_seq": 5, "v": 7.0, "omega": -9.0, "mode": "nominal"},
                    {"plan": np.zeros((2, 3))})  # fmt: skip
    d = n.safe(wild)
    assert (d.cmd["v"], d.cmd["omega"], d.note) == (rc.v_max, -rc.omega_max, "clamped")


def test_a_non_finite_result_becomes_a_brake():
    n = node()
    bad = Decision({"t": 1.0, "tracks_seq": 5, "v": float("nan"), "omega": 0.0, "mode": "nominal"},
                   {"plan": np.zeros((2, 3))})  # fmt: skip
    d = n.safe(bad, ODOM)
    assert d.note == "nonfinite_outputs" and d.cmd["v"] == 0.0 and d.cmd["mode"] == "fallback"
    assert d.plan["fallback"] == "brake"
    m.encode(m.MPC_PLAN, d.plan, 0, 0, "test")
    far = {"t": 1.0, "ids": np.array([7]), "pos": np.array([[1e5, -1e5]]), "vel": np.zeros((1, 2))}
    d = n.decide(msg(m.TRACKS, far, 5), ODOM, GOAL, None, None, 0.0, lockstep=False)
    assert np.isfinite(d.cmd["v"]) and np.all(np.isfinite(d.plan["plan"]))
