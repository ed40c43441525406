"""Pairing what arrives on separate keys, in bounded tables (docs/protocol.md, "Pairing").

Tracks and Odometry pair by their time stamp `t`; stage outputs (CoopProbs,
Horizon) pair with the Tracks they answer by `tracks_seq` (and `t`). Every
table here is keyed by something a peer chose, so every table is windowed
around the Tracks this service has seen and capped: no sequence of messages,
valid or not, can grow a service's memory.

Lockstep: a stage waits for the answer to *this* Tracks message, but only while
that answer can still come (`must_wait`): its peer is alive, not frozen, was
already up when the Tracks arrived, and has not answered a later Tracks. So a
lost message or a restarted peer costs one step, never the run.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from ohsn_common import bodies
from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.messages import Message

PAIR_WAIT_S = 1.0  # a Tracks message without its Odometry after this long is dropped
MAX_PENDING = 64  # Tracks waiting for their Odometry (lockstep: for their stage answers)
ODOM_CAP = 64  # Odometry waiting for its Tracks
BEHIND = 64  # an answer may be this many Tracks behind the newest one seen ...
AHEAD = 4  # ... or this many ahead (an answer may overtake its Tracks on another key)
HEARTBEAT_TIMEOUT_S = 1.5  # a peer whose heartbeats (2 Hz) stop this long is frozen
LOCKSTEP_WAIT_S = 10.0  # lockstep: the longest wait for a live peer's answer


@dataclass
class Stamped:
    msg: Message
    t_recv: float  # monotonic seconds at arrival


class AnswerTable:
    """Stage outputs by the `tracks_seq` they answer.

    An answer is accepted only within [c - BEHIND, c + AHEAD] of a centre c: the newest
    Tracks this service paired, or the newest it received (after the source restarts the
    sequence starts again at 0, and the new answers must be accepted before the first new
    pair). Before any Tracks, anything is accepted, capped. `latest` is the newest answer
    accepted (realtime uses it, fresh enough).
    """

    CAP = BEHIND + AHEAD + 1

    def __init__(self) -> None:
        self.rows: dict[int, Stamped] = {}
        self.centres: dict[str, int] = {}  # "paired" / "received" -> tracks seq
        self.latest: Stamped | None = None

    def accepts(self, seq: int) -> bool:
        if not self.centres:
            return True
        return any(c - BEHIND <= seq <= c + AHEAD for c in self.centres.values())

    def add(self, s: Stamped) -> bool:
        seq = s.msg["tracks_seq"]
        if not self.accepts(seq):
            return False
        self.rows.pop(seq, None)  # re-insert: the newest arrival goes last
        self.rows[seq] = s
        while len(self.rows) > self.CAP:
            del self.rows[next(iter(self.rows))]
        self.latest = s
        return True

    def centre(self, kind: str, seq: int) -> None:
        self.centres[kind] = seq
        lo, hi = min(self.centres.values()), max(self.centres.values())
        if hi - lo <= BEHIND + AHEAD + 1:  # the windows overlap: one interval (the usual case,
            stale = [k for k in self.rows if not lo - BEHIND <= k <= hi + AHEAD]  # and cheap)
        else:
            stale = [k for k in self.rows if not self.accepts(k)]
        for k in stale:
            del self.rows[k]
        if self.latest is not None and not self.accepts(self.latest.msg["tracks_seq"]):
            self.latest = None

    def get(self, tracks: Message) -> Stamped | None:
        """The answer to exactly this Tracks message (same seq and same t), if it came."""
        s = self.rows.get(tracks.header.seq)
        return s if s is not None and s.msg["t"] == tracks["t"] else None

    def answered_after(self, seq: int) -> bool:
        return any(k > seq for k in self.rows)

    def drop_upto(self, seq: int) -> None:
        for k in [k for k in self.rows if k <= seq]:
            del self.rows[k]


class Peers:
    """What this service knows of the peers it waits for: liveliness, heartbeats, restarts.

    A peer counts as alive only once its liveliness token was seen (with history, the
    tokens that exist come right after subscribing); `up_since` is when it last appeared.
    """

    def __init__(self, names, heartbeat_timeout_s: float = HEARTBEAT_TIMEOUT_S) -> None:
        self.alive = {n: False for n in names}
        self.up_since = {n: math.inf for n in names}
        self.last_beat: dict[str, float] = {}
        self.timeout = heartbeat_timeout_s

    def on_alive(self, name: str, up: bool, now: float | None = None) -> None:
        """From Zenoh's thread: plain stores only."""
        if up:
            self.up_since[name] = time.monotonic() if now is None else now
            self.last_beat.pop(name, None)  # a new process: its old heartbeats say nothing
        self.alive[name] = up

    def beat(self, name: str, t_recv: float) -> None:
        self.last_beat[name] = t_recv

    def ok(self, name: str, now: float) -> bool:
        """Alive (liveliness token present) and not frozen (heartbeats still coming)."""
        beat = self.last_beat.get(name)
        frozen = beat is not None and now - beat > self.timeout
        return self.alive.get(name, False) and not frozen

    def may_answer(self, name: str, arrived: float, now: float) -> bool:
        """Can `name` still answer an input that arrived here at `arrived`? Not if it is dead or
        frozen, nor if it came up after that input (a restarted peer never saw it)."""
        return self.ok(name, now) and self.up_since.get(name, math.inf) <= arrived


def must_wait(
    table: AnswerTable, peer: str, peers: Peers, tracks: Message, arrived: float, now: float
) -> bool:
    """Lockstep: keep waiting for `peer`'s answer to `tracks`? (else: use the fallback)"""
    if table.get(tracks) is not None:
        return False
    return (
        peers.may_answer(peer, arrived, now)
        and not table.answered_after(tracks.header.seq)  # peers answer in order: it skipped
        and now - arrived < LOCKSTEP_WAIT_S
    )


class OdomTable:
    """Odometry by stamp, waiting for the Tracks of the same `t`; the oldest arrival goes
    first beyond ODOM_CAP (counted: it never paired)."""

    def __init__(self) -> None:
        self.rows: dict[float, Message] = {}
        self.evicted = 0

    def add(self, msg: Message) -> None:
        self.rows.pop(msg["t"], None)
        self.rows[msg["t"]] = msg
        while len(self.rows) > ODOM_CAP:
            del self.rows[next(iter(self.rows))]
            self.evicted += 1

    def take(self, t: float) -> Message:
        """The odometry at `t`, for a pair. The rows that arrived before it can no longer pair
        (odometry comes in order: theirs were earlier steps) and go too, counted. Rows that
        arrived after it stay, whatever their stamps: a new episode starts at t = 0 again."""
        keys = list(self.rows)  # insertion order is arrival order (`add` re-inserts)
        older = keys[: keys.index(t)]
        for k in older:
            del self.rows[k]
        self.evicted += len(older)
        return self.rows.pop(t)


class TracksWithOdom:
    """Pairs each Tracks message with the Odometry of the same time stamp.

    Lockstep: every pair, in order. Realtime: only the newest pair (older
    ones are skipped and counted). Calls `on_reset` when time runs backwards
    (a new simulated episode restarts at t = 0), just before the first pair of
    the new episode is handed out. The time stamps decide, not the episode
    events: messages on different keys may overtake each other.

    Pairs are made message by message in arrival order, so a batch that spans
    an episode's end (a restarted service's backlog) pairs each stamp with its
    own episode's: both streams come in order, so whatever waits from before a
    pair was made can no longer pair, and goes (counted).

    `extra` topics are kept too: stage outputs in an AnswerTable each, the goal
    while it is valid (`goal_at`), anything else as its latest message. Heartbeats of
    `peers` update them. `on_arrival` (topic -> callable) sees each accepted message of those
    topics as it comes, so that none is replaced unjudged (the MPC judges every Map).
    """

    def __init__(
        self,
        rt,
        robot_id: str,
        lockstep: bool,
        extra: tuple[tp.Topic, ...] = (),
        on_reset=None,
        peers: Peers | None = None,
        on_arrival: dict[str, Callable[[Message], None]] | None = None,
    ) -> None:
        self.rt = rt
        self.on_arrival = on_arrival or {}
        self.lockstep = lockstep
        self.keys = {tp.key(robot_id, t): t for t in (tp.TRACKS, tp.ODOM, *extra)}
        self.peers = peers
        self.beats = {tp.health_key(robot_id, p): p for p in (peers.alive if peers else ())}
        rt.bus.subscribe([*self.keys, *self.beats], rt.inbox)
        if peers is not None:
            clock = rt.clock
            rt.bus.watch_alive(peers.alive, lambda name, up: peers.on_alive(name, up, clock()))
        self.tracks: list[Stamped] = []  # waiting for their Odometry, in arrival order
        self.odom = OdomTable()
        self.made: list[tuple[Message, Message, float]] = []  # paired since the last `ready`
        self.latest: dict[str, Message] = {}
        self.latest_recv: dict[str, float] = {}
        self.answers = {
            t.topic: AnswerTable()
            for t in extra
            if any(f.name == "tracks_seq" for f in t.schema.fields)
        }
        self.goal: Stamped | None = None
        self.goal_deadline = -math.inf
        self.route: Stamped | None = None  # a global route from outside (Nav2), valid as a goal
        self.route_deadline = -math.inf
        self.on_reset = on_reset or (lambda: None)
        self.last_t = -1.0

    def goal_at(self, now: float) -> Message | None:
        """The goal, while it has not expired (docs/protocol.md, "Goals")."""
        return self.goal.msg if self.goal is not None and now < self.goal_deadline else None

    def route_at(self, now: float) -> Message | None:
        """The route, while it has not expired (docs/protocol.md, "Routes": as a goal)."""
        return self.route.msg if self.route is not None and now < self.route_deadline else None

    def _ingest(self) -> None:
        for r in self.rt.inbox.pop_all():
            peer = self.beats.get(r.key)
            if peer is not None:
                hb = self.rt.decode(r, m.HEARTBEAT)
                if hb is not None and hb["service"] != peer:
                    self.rt.count("rejected")  # someone else's heartbeat on this peer's key
                elif hb is not None and self.peers is not None:
                    self.peers.beat(peer, r.t_recv)
                continue
            topic = self.keys.get(r.key)
            if topic is None:
                continue
            msg = self.rt.decode(r, topic.schema)
            if msg is not None:
                self._accept(topic, msg, r)

    def _accept(self, topic: tp.Topic, msg: Message, r) -> None:
        s = Stamped(msg, r.t_recv)
        if topic.topic in self.answers:
            if not self.answers[topic.topic].add(s):
                self.rt.count("out_of_window")
                return
        elif topic is tp.GOAL:
            deadline = bodies.goal_deadline(msg, r.t_recv, r.wall_ns)
            if deadline <= r.t_recv:
                self.rt.count("out_of_window")  # expired, or stamped in the future
                return
            self.goal, self.goal_deadline = s, deadline
        elif topic is tp.ROUTE:
            deadline = bodies.goal_deadline(msg, r.t_recv, r.wall_ns)
            if deadline <= r.t_recv or msg["points"].shape[0] < 2:
                self.rt.count("out_of_window" if deadline <= r.t_recv else "rejected")
                return
            self.route, self.route_deadline = s, deadline
        elif topic is tp.TRACKS:
            self.tracks.append(s)
            if len(self.tracks) > MAX_PENDING:
                self.tracks.pop(0)
                self.rt.count("unpaired_tracks")
            for table in self.answers.values():
                table.centre("received", msg.header.seq)
            if msg["t"] in self.odom.rows:
                self._pair(len(self.tracks) - 1)
        elif topic is tp.ODOM:
            self.odom.add(msg)
            i = next((i for i, w in enumerate(self.tracks) if w.msg["t"] == msg["t"]), None)
            if i is not None:
                self._pair(i)
        self.latest[topic.topic] = msg
        self.latest_recv[topic.topic] = r.t_recv
        hook = self.on_arrival.get(topic.topic)
        if hook is not None:
            hook(msg)

    def _pair(self, i: int) -> None:
        """Pair the i-th waiting Tracks with the odometry of its stamp; the Tracks that came
        before it can no longer pair (their odometry would have come before this one's)."""
        s = self.tracks[i]
        if i:
            self.rt.count("unpaired_tracks", i)
        self.tracks = self.tracks[i + 1 :]
        self.made.append((s.msg, self.odom.take(s.msg["t"]), s.t_recv))

    def ready(self) -> Iterator[tuple[Message, Message, float]]:
        """(tracks, odometry, arrival time of the tracks) for each pair made."""
        self._ingest()
        now = self.rt.clock()
        out, self.made = self.made, []
        keep = [s for s in self.tracks if now - s.t_recv < PAIR_WAIT_S]
        if len(keep) < len(self.tracks):
            self.rt.count("unpaired_tracks", len(self.tracks) - len(keep))
        self.tracks = keep
        evicted, self.odom.evicted = self.odom.evicted, 0
        if evicted:
            self.rt.count("out_of_window", evicted)  # odometry no Tracks ever paired with
        if out:
            for table in self.answers.values():
                table.centre("paired", out[-1][0].header.seq)
        if not self.lockstep and len(out) > 1:
            self.rt.count("tracks_skipped", len(out) - 1)
            out = out[-1:]
        for tr, od, arrived in out:
            if tr["t"] < self.last_t:
                self.on_reset()
                self.rt.count("resets")
            self.last_t = tr["t"]
            yield tr, od, arrived


@dataclass
class Step:
    """A paired Tracks to answer now, with the stage outputs to use (one per awaited topic)."""

    tracks: Message
    odom: Message
    arrived: float  # monotonic arrival of the Tracks
    answers: tuple[Stamped | None, ...]


class Steps:
    """The pairs of a TracksWithOdom waiting to be answered, oldest first, and the one rule
    for the stage outputs each waits for (`awaited`: (topic, peer) pairs).

    Lockstep: a pair is due once every awaited answer to it came or can no longer come
    (`must_wait`); the answers are exactly those to it, an answer that never came is None
    (counted `lockstep_gave_up`). Realtime: only the newest pair, with the newest answers
    accepted (the caller judges their age). At most MAX_PENDING pairs wait (the oldest go,
    counted `lockstep_gave_up`).
    """

    def __init__(
        self, rt, pairs: TracksWithOdom, awaited: tuple[tuple[tp.Topic, str], ...], peers: Peers
    ) -> None:
        self.rt = rt
        self.pairs = pairs
        self.peers = peers
        self.tables = [(pairs.answers[t.topic], peer) for t, peer in awaited]
        self.waiting: list[tuple[Message, Message, float]] = []
        self.last_pair: tuple[Message, Message, float] | None = None  # the newest pair made

    def due(self, now: float) -> Iterator[Step]:
        """Take the new pairs, then hand out every pair that is due now, in order."""
        new = list(self.pairs.ready())
        if new:
            self.last_pair = new[-1]
        self.waiting += new
        lockstep = self.pairs.lockstep  # realtime: ready() hands out only the newest pair
        while len(self.waiting) > MAX_PENDING:  # lockstep, far behind (a replay faster than us)
            self.waiting.pop(0)
            self.rt.count("lockstep_gave_up")
        while self.waiting:
            tracks, odom, arrived = self.waiting[0]
            if lockstep:
                if any(must_wait(tb, p, self.peers, tracks, arrived, now) for tb, p in self.tables):
                    return  # the stage outputs answering this very Tracks message are on their way
                answers = tuple(tb.get(tracks) for tb, _ in self.tables)
                self.rt.count("lockstep_gave_up", sum(a is None for a in answers))
                for tb, _ in self.tables:
                    tb.drop_upto(tracks.header.seq)
            else:
                answers = tuple(tb.latest for tb, _ in self.tables)
            self.waiting.pop(0)
            yield Step(tracks, odom, arrived, answers)

    @property
    def pending(self) -> bool:
        """Whether a pair waits for its answers (lockstep)."""
        return bool(self.waiting)
