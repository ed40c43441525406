"""A Runtime without Zenoh, to unit-test a service's loop (as dora's MockNode does a node's).

Messages and liveliness changes are scripted at times of a fake clock; the clock moves only
when the loop waits on its inbox (to the next scripted event, or by the wait's timeout), so
a run is exact and instant. Everything the loop publishes is kept with the fake time it went
out; the Runtime's own publish / decode / count / beat code runs unchanged on top.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import threading
from collections import Counter
from collections.abc import Callable
from typing import Any

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.bus import Received
from services.common import Runtime

WALL0_NS = 1_700_000_000 * 10**9  # the fake wall clock at fake time 0


class FakeInbox:
    def __init__(self, rt: FakeRuntime) -> None:
        self.rt = rt
        self.due: list[Received] = []
        self.dropped = 0
        self.drops: Counter[str] = Counter()
        self.oversize = 0
        self.queued_bytes = 0

    def wait(self, timeout: float) -> None:
        if not self.due:
            self.rt.advance(timeout)

    def pop_all(self) -> list[Received]:
        items, self.due = self.due, []
        return items


class FakeBus:
    def __init__(self, rt: FakeRuntime, name: str, robot_id: str) -> None:
        self.rt = rt
        self.name = name
        self.robot_id = robot_id
        self.subscribed: list[str] = []
        self.watchers: list[tuple[set[str], Callable[[str, bool], None]]] = []
        self.announced = False
        self.sent: list[tuple[float, str, bytes]] = []  # (fake time, key, payload)
        self._seq: dict[str, int] = {}

    def subscribe(self, keys, inbox) -> None:
        self.subscribed += list(keys)

    def watch_alive(self, services, on_change) -> None:
        self.watchers.append((set(services), on_change))

    def announce(self, settle_s: float = 0.3) -> None:
        """As the real Bus: the token is declared `settle_s` after the call (what arrives
        meanwhile is queued, before the token)."""
        token_at = self.rt.now + settle_s
        while self.rt.now < token_at:
            self.rt.advance(token_at - self.rt.now)
        self.announced = True

    def publish(self, topic, schema: m.Schema, body: dict[str, Any], key: str | None = None) -> int:
        k = key or tp.key(self.robot_id, topic)
        seq = self._seq.get(k, 0)
        payload = m.encode(schema, body, seq, self.rt.wall_ns(), self.name)  # raises if invalid
        self._seq[k] = seq + 1
        self.put_raw(k, payload)
        return seq

    def put_raw(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        self.sent.append((self.rt.now, key, payload))
        for topic_key, schema, react in self.rt.replies:
            if topic_key == key:
                react(self.rt.now, m.decode(payload, schema))
        for raw_key, react_raw in self.rt.raw_replies:
            if raw_key == key:
                react_raw(self.rt.now, payload, attachment)

    def close(self) -> None:
        pass


class FakeRuntime(Runtime):
    """Runtime's methods over a scripted inbox, a recording bus and a fake clock; the run
    stops (`stop` is set) once the clock reaches `until`."""

    inbox: FakeInbox  # type: ignore[assignment]  # the same methods, scripted
    bus: FakeBus  # type: ignore[assignment]

    def __init__(self, name: str, robot_id: str = "r1", until: float = 10.0) -> None:
        # What Runtime.__init__ sets, without Zenoh, logging setup or signal handlers.
        self.log = logging.getLogger(f"fake.{name}")
        self.name = name
        self.robot_id = robot_id
        self.stop = threading.Event()
        self.counters: Counter[str] = Counter()
        self.now = 0.0
        self.until = until
        self.inbox = FakeInbox(self)
        self.bus = FakeBus(self, name, robot_id)
        self._next_beat = 0.0
        self._started = 0.0
        self._warned: dict[str, tuple[float, int]] = {}
        self.state = "starting"
        self._script: list[tuple[float, int, Callable[[], None]]] = []
        self._order = itertools.count()
        self._seqs: dict[tuple[str, str], int] = {}
        self.replies: list[tuple[str, m.Schema, Callable[[float, m.Message], None]]] = []
        self.raw_replies: list[tuple[str, Callable[[float, bytes, bytes | None], None]]] = []

    def clock(self) -> float:
        return self.now

    def wall_ns(self) -> int:
        return WALL0_NS + round(self.now * 1e9)

    # -- the script -------------------------------------------------------------------------
    def at(self, t: float, topic, schema: m.Schema, body: dict[str, Any], seq: int | None = None,
           source: str = "peer") -> None:  # fmt: skip
        """`body` arrives at fake time `t`, sent then by `source` (seq: the next of its key)."""
        key = tp.key(self.robot_id, topic)
        if seq is None:
            seq = self._seqs.get((source, key), 0)
        self._seqs[(source, key)] = seq + 1

        def deliver() -> None:
            payload = m.encode(schema, body, seq, self.wall_ns(), source)
            self.inbox.due.append(Received(key, payload, self.now, self.wall_ns()))

        self._push(t, deliver)

    def raw_at(self, t: float, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        """A sample on any key (a ROS topic's), as it is, arrives at fake time `t`."""

        def deliver() -> None:
            self.inbox.due.append(Received(key, payload, self.now, self.wall_ns(), attachment))

        self._push(t, deliver)

    def reply_raw(self, key: str, react: Callable[[float, bytes, bytes | None], None]) -> None:
        """A scripted peer of raw samples: `react(now, payload, attachment)` for each the loop
        puts on `key`."""
        self.raw_replies.append((key, react))

    def alive_at(self, t: float, service: str, up: bool = True) -> None:
        """`service`'s liveliness token appears (or goes) at fake time `t`."""

        def change() -> None:
            for names, on_change in self.bus.watchers:
                if service in names:
                    on_change(service, up)

        self._push(t, change)

    def reply(self, topic, schema: m.Schema, react: Callable[[float, m.Message], None]) -> None:
        """A scripted peer: `react(now, msg)` for every message the loop publishes on `topic`
        (it answers with `at(...)`)."""
        self.replies.append((tp.key(self.robot_id, topic), schema, react))

    def _push(self, t: float, action: Callable[[], None]) -> None:
        heapq.heappush(self._script, (t, next(self._order), action))

    def advance(self, dt: float) -> None:
        """The clock moves on by `dt`, or to the next scripted event if that comes first."""
        target = self.now + dt
        if self._script and self._script[0][0] <= target:
            target = max(self.now, self._script[0][0])
        self.now = target
        while self._script and self._script[0][0] <= self.now:
            heapq.heappop(self._script)[2]()
        if self.now >= self.until:
            self.stop.set()

    # -- what the loop did ------------------------------------------------------------------
    def published(self, topic, schema: m.Schema) -> list[tuple[float, m.Message]]:
        """(fake time, decoded message) of everything published on `topic`, in order."""
        key = tp.key(self.robot_id, topic)
        return [(t, m.decode(p, schema)) for t, k, p in self.bus.sent if k == key]
