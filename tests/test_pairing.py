"""Bounded state: every table keyed by what a peer chose is windowed and capped; the lockstep
wait ends whenever the awaited answer can no longer come."""

import time
from types import SimpleNamespace

import numpy as np

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.bus import Inbox
from services import pairing
from services.pairing import AnswerTable, OdomTable, Peers, Stamped, TracksWithOdom, must_wait


def msg(schema, body, seq=0, stamp_ns=0):
    return m.decode(m.encode(schema, body, seq, stamp_ns, "test"), schema)


def tracks(seq, t=1.0):
    return msg(m.TRACKS, {"t": t, "ids": np.arange(1), "pos": np.ones((1, 2)),
                          "vel": np.zeros((1, 2))}, seq)  # fmt: skip


def odom(t):
    return msg(m.ODOMETRY, {"t": t, "x": 0.0, "y": 0.0, "theta": 0.0, "v": 0.0, "omega": 0.0})


def horizon(tracks_seq, t=1.0):
    return msg(m.HORIZON, {"t": t, "tracks_seq": tracks_seq, "h": 3})


def test_answer_table_accepts_a_window_around_the_tracks_and_is_capped():
    tb = AnswerTable()
    tb.centre("paired", 1000)
    assert tb.add(Stamped(horizon(1000), 0.0)) and tb.add(Stamped(horizon(1000 + 4), 0.0))
    assert tb.add(Stamped(horizon(1000 - 64), 0.0))
    for future in (1005, 10**9, 2**62):
        assert not tb.add(Stamped(horizon(future), 0.0))
    assert not tb.add(Stamped(horizon(1000 - 65), 0.0))
    for k in range(936, 1005):
        tb.add(Stamped(horizon(k), 0.0))
    assert len(tb.rows) <= AnswerTable.CAP


def test_moving_a_centre_keeps_exactly_the_answers_some_window_accepts():
    """centre() has a fast path for overlapping windows: it must keep what accepts() keeps."""
    rng = np.random.default_rng(0)
    for _ in range(300):
        tb = AnswerTable()
        base = int(rng.integers(80, 400))
        tb.centre("received", base)
        for k in rng.integers(base - 70, base + 10, size=40):
            tb.add(Stamped(horizon(int(k)), 0.0))
        before = set(tb.rows)
        tb.centre("paired", base + int(rng.integers(-150, 150)))
        assert set(tb.rows) == {k for k in before if tb.accepts(k)}


def test_answer_table_follows_a_restarted_perception():
    """After a restart the sequence starts again at 0: the newest received Tracks opens the window
    for the new answers, before the first new pair; the old rows go."""
    tb = AnswerTable()
    tb.centre("paired", 5000)
    tb.add(Stamped(horizon(4999), 0.0))
    tb.centre("received", 0)
    assert tb.add(Stamped(horizon(0), 0.0))
    tb.centre("paired", 0)
    assert set(tb.rows) == {0} and tb.latest.msg["tracks_seq"] == 0


def test_answer_table_pairs_by_seq_and_t():
    tb = AnswerTable()
    tb.add(Stamped(horizon(7, t=3.0), 0.0))
    assert tb.get(tracks(7, t=3.0)) is not None
    assert tb.get(tracks(7, t=0.0)) is None  # same seq, another run: not an answer to this one


def test_hostile_answers_never_grow_the_table():
    tb = AnswerTable()
    tb.centre("paired", 10)
    for k in range(100_000):
        tb.add(Stamped(horizon(10**9 + k), 0.0))  # future: refused
    before_any = AnswerTable()
    for k in range(100_000):
        before_any.add(Stamped(horizon(10**9 + k), 0.0))  # no Tracks yet: accepted, capped
    assert tb.rows == {} and len(before_any.rows) == AnswerTable.CAP


def test_odometry_table_is_capped_and_counts_what_never_paired():
    od = OdomTable()
    for k in range(1000):
        od.add(odom(1e6 + k))
    assert len(od.rows) == pairing.ODOM_CAP and od.evicted == 1000 - pairing.ODOM_CAP
    od.add(odom(0.75))
    od.add(odom(1.0))
    od.add(odom(0.0))  # arrived after 1.0: a new episode's first step
    od.evicted = 0
    assert od.take(1.0)["t"] == 1.0  # what came before 1.0 can never pair now ...
    assert od.evicted == pairing.ODOM_CAP - 2 and list(od.rows) == [0.0]  # ... what came after can


class FakeRt:
    def __init__(self) -> None:
        self.inbox = Inbox(depth=10_000)
        self.counters: dict[str, int] = {}
        self.bus = SimpleNamespace(subscribe=lambda *a: None, watch_alive=lambda *a: None)

    def clock(self):
        return time.monotonic()

    def count(self, name, n=1):
        self.counters[name] = self.counters.get(name, 0) + n

    def decode(self, r, schema):
        try:
            return m.decode(r.payload, schema)
        except m.DecodeError:
            self.count("rejected")
            return None


def put(rt, topic, schema, body, seq=0, stamp_ns=None):
    stamp = time.time_ns() if stamp_ns is None else stamp_ns
    rt.inbox.put(tp.key("r1", topic), m.encode(schema, body, seq, stamp, "test"))


def put_odom(rt, t, episode=0):
    """Odometry at `t`; its x says which episode it belongs to."""
    put(rt, tp.ODOM, m.ODOMETRY, {"t": t, "x": float(episode), "y": 0.0, "theta": 0.0, "v": 0.0,
                                  "omega": 0.0})  # fmt: skip


def put_tracks(rt, t, seq):
    put(rt, tp.TRACKS, m.TRACKS, {"t": t, "ids": np.arange(0), "pos": np.zeros((0, 2)),
                                  "vel": np.zeros((0, 2))}, seq=seq)  # fmt: skip


def perceive(rt, t, seq, episode, odom_first=True):
    """One simulator step: its Odometry and Tracks, in either order."""
    if odom_first:
        put_odom(rt, t, episode)
    put_tracks(rt, t, seq)
    if not odom_first:
        put_odom(rt, t, episode)


def test_a_backlog_across_an_episodes_end_pairs_each_stamp_with_its_own_episode():
    """A restarted stage reads its backlog in one batch: the end of one episode and the start of
    the next, with the same stamps again. Each Tracks pairs with its own step's odometry, and
    none is left waiting to steal a later episode's odometry of the same stamp (it did: the
    stage then never answered that episode's first step, and a lockstep run stalled)."""
    rt = FakeRt()
    p = TracksWithOdom(rt, "r1", lockstep=True)
    steps = [(0, 2.0 + 0.25 * k) for k in range(5)] + [(1, 0.25 * k) for k in range(5)]
    for seq, (ep, t) in enumerate(steps):
        perceive(rt, t, seq, ep, odom_first=seq % 2 == 0)  # either may come first
    got = [(tr.header.seq, tr["t"], od["t"], od["x"]) for tr, od, _ in p.ready()]
    assert got == [(seq, t, t, ep) for seq, (ep, t) in enumerate(steps)]
    # The next episode's first step, its odometry read on its own before its Tracks
    put_odom(rt, 0.0, episode=2)
    assert list(p.ready()) == []
    put_tracks(rt, 0.0, seq=10)
    got = [(tr.header.seq, od["x"]) for tr, od, _ in p.ready()]
    assert got == [(10, 2.0)] and rt.counters.get("unpaired_tracks", 0) == 0


def test_what_waits_from_before_a_pair_goes_counted():
    """A Tracks whose odometry was lost, and odometry whose Tracks was lost, go at the next pair
    (both streams come in order): neither can pair with a later episode's step of its stamp."""
    rt = FakeRt()
    p = TracksWithOdom(rt, "r1", lockstep=True)
    put_tracks(rt, 0.5, seq=0)
    put_odom(rt, 0.75)
    perceive(rt, 1.0, 2, 0)
    assert [tr.header.seq for tr, _, _ in p.ready()] == [2]
    assert rt.counters["unpaired_tracks"] == 1 and rt.counters["out_of_window"] == 1
    perceive(rt, 0.5, 3, 1, odom_first=False)
    perceive(rt, 0.75, 4, 1)
    assert [(tr.header.seq, od["x"]) for tr, od, _ in p.ready()] == [(3, 1.0), (4, 1.0)]


def test_pairing_under_a_flood_of_well_formed_strangers():
    """Tracks and odometry that never pair, answers for Tracks never sent: all bounded, all
    counted, and the genuine pair still comes out."""
    rt = FakeRt()
    p = TracksWithOdom(rt, "r1", lockstep=True, extra=(tp.HORIZON,))
    for k in range(5000):
        put_tracks(rt, 2e9 + k, seq=10**12 + k)
        put_odom(rt, 3e9 + k)
        if k % 100 == 0:
            list(p.ready())
    perceive(rt, 1.0, 5, 0)
    got = list(p.ready())
    assert [(tr.header.seq, tr["t"]) for tr, _, _ in got] == [(5, 1.0)]
    assert len(p.tracks) <= pairing.MAX_PENDING and len(p.odom.rows) <= pairing.ODOM_CAP
    for k in range(5000):
        put(rt, tp.HORIZON, m.HORIZON, {"t": 1.0, "tracks_seq": 10**9 + k, "h": 3})
    list(p.ready())
    table = p.answers[tp.HORIZON.topic]
    assert len(table.rows) <= AnswerTable.CAP
    assert rt.counters["out_of_window"] >= 5000 + 5000 - pairing.ODOM_CAP
    assert rt.counters["unpaired_tracks"] >= 5000 - pairing.MAX_PENDING


def test_goals_expire_and_future_stamps_are_refused():
    rt = FakeRt()
    p = TracksWithOdom(rt, "r1", lockstep=False, extra=(tp.GOAL,))
    now_ns = time.time_ns()
    put(rt, tp.GOAL, m.GOAL, {"x": 1.0, "y": 2.0, "ttl_s": 2.0}, stamp_ns=now_ns - 5 * 10**9)
    list(p.ready())
    assert p.goal_at(time.monotonic()) is None and rt.counters["out_of_window"] == 1
    put(rt, tp.GOAL, m.GOAL, {"x": 1.0, "y": 2.0, "ttl_s": 600.0}, stamp_ns=now_ns + 3600 * 10**9)
    list(p.ready())
    assert p.goal_at(time.monotonic()) is None and rt.counters["out_of_window"] == 2
    put(rt, tp.GOAL, m.GOAL, {"x": 1.0, "y": 2.0, "ttl_s": 0.3})
    list(p.ready())
    t = time.monotonic()
    assert p.goal_at(t)["x"] == 1.0
    assert p.goal_at(t + 0.31) is None  # and the robot stops when the sender goes quiet


def test_peers_unknown_dead_frozen_restarted():
    peers = Peers(["coop_inference"], heartbeat_timeout_s=1.5)
    assert not peers.ok("coop_inference", 0.0)  # never seen: not trusted
    peers.on_alive("coop_inference", True, now=10.0)
    assert peers.ok("coop_inference", 10.5)
    assert peers.may_answer("coop_inference", arrived=10.2, now=10.5)
    assert not peers.may_answer("coop_inference", arrived=9.0, now=10.5)  # came up after it
    peers.beat("coop_inference", 11.0)
    assert not peers.ok("coop_inference", 12.6)  # heartbeats stopped: frozen
    peers.on_alive("coop_inference", False)
    assert not peers.ok("coop_inference", 12.0)


def test_lockstep_wait_ends_when_the_answer_cannot_come():
    peers = Peers(["coop_inference"])
    peers.on_alive("coop_inference", True, now=0.0)
    tb = AnswerTable()
    tr = tracks(7, t=2.0)
    assert must_wait(tb, "coop_inference", peers, tr, arrived=1.0, now=1.1)  # on its way
    tb.add(Stamped(msg(m.COOP_PROBS, {"t": 2.25, "tracks_seq": 8, "ids": np.arange(0),
                                      "p": np.zeros(0)}), 1.2))  # fmt: skip
    assert not must_wait(tb, "coop_inference", peers, tr, 1.0, 1.3)  # it answered a later one
    tb = AnswerTable()
    assert not must_wait(tb, "coop_inference", peers, tr, 1.0, 1.0 + pairing.LOCKSTEP_WAIT_S)
    peers.on_alive("coop_inference", True, now=1.5)  # restarted after the Tracks arrived
    assert not must_wait(tb, "coop_inference", peers, tr, 1.0, 1.6)
    peers.on_alive("coop_inference", False)
    assert not must_wait(tb, "coop_inference", peers, tracks(9), 2.0, 2.1)  # dead


def test_inbox_is_bounded_in_keys_bytes_and_size():
    box = Inbox(depth=8, max_keys=4, max_bytes=10_000)
    for k in range(1000):
        box.put(f"ohsn/r1/health/svc{k}", b"x" * 100)
    assert len(box._queues) <= 5  # 4 keys + the shared overflow queue
    box.put("ohsn/r1/goal", b"x" * (m.MAX_PAYLOAD_BYTES + 1))
    assert box.oversize == 1
    for _ in range(100):
        box.put("ohsn/r1/goal", b"y" * 3000)
    assert sum(len(r.payload) for r in box.pop_all()) <= 10_000
