"""The only library module that imports zenoh: sessions, publishing, an inbox, liveliness.

Zenoh callbacks do nothing but append the raw payload to a bounded per-key
queue (drop oldest) and wake the service's loop; decoding, validation and
all real work happen in the loop. Every service counts what it rejects.
"""

from __future__ import annotations

import atexit
import json
import threading
import time
import weakref
from collections import Counter, deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from ohsn_common import messages as m
from ohsn_common import paths, topics
from ohsn_common.errors import ConfigError, OhsnError

DEPLOY_DIR = paths.deploy_dir()  # the checkout's deploy/, or the wheel's copy


@dataclass(frozen=True, slots=True)
class Received:
    key: str
    payload: bytes
    t_recv: float  # time.monotonic() at arrival
    wall_ns: int  # time.time_ns() at arrival
    attachment: bytes | None = None  # the sample's Zenoh attachment (rmw_zenoh's keys have one)


# What one queued message costs beyond its payload: the Received (slots), its key, floats and
# ints, the bytes header and the deque slot (~245 B measured on CPython 3.11). Counted in the
# byte budget, so that many tiny payloads cannot hold more memory than the budget says.
ENTRY_OVERHEAD = 256


def zenoh_config(
    profile_or_path: str,
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    settings: dict[str, Any] | None = None,
):
    """A Zenoh config from deploy/zenoh/<profile>.json5 (or a path), endpoints overridable.

    `settings` (config path -> value) adds what a file cannot know, e.g. the TLS files and
    the access control of ohsn_common.security.zenoh_settings.
    """
    path = Path(profile_or_path)
    if not path.suffix:
        path = DEPLOY_DIR / "zenoh" / f"{profile_or_path}.json5"
    try:
        conf = zenoh.Config.from_file(str(path))
    except Exception as exc:  # zenoh reports parse and I/O errors alike
        raise ConfigError(f"{path}: cannot load Zenoh config ({exc})") from None
    if connect is not None:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if listen is not None:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    for path_, value in (settings or {}).items():
        try:
            conf.insert_json5(path_, json.dumps(value))
        except Exception as exc:  # a bad value is ours, but say which one
            raise ConfigError(f"Zenoh config {path_}: {exc}") from None
    return conf


class _Queue:
    """One key's messages, their bytes (with ENTRY_OVERHEAD) and its priority class."""

    __slots__ = ("cls", "items", "nbytes")

    def __init__(self, cls: int) -> None:
        self.items: deque[Received] = deque()
        self.nbytes = 0
        self.cls = cls


class Inbox:
    """Bounded per-key queues fed by Zenoh callbacks; one condition wakes the owner.

    Bounded three ways, so that no peer can grow a service's memory: at most `depth`
    messages per key (the oldest goes: fresh data beats complete data), at most `max_keys`
    distinct keys (a wildcard subscription meets any key a peer invents: the rest share one
    queue), and at most `max_bytes` queued in all, each message costing its payload plus
    ENTRY_OVERHEAD. When the byte budget is hit, keys of a lower priority class lose their
    oldest first (the fullest such key); then the key's own oldest; if other keys of the same
    class hold the budget, the newcomer is dropped. `priority(key)` gives a key's class
    (0 is the highest; default: every key 0). Payloads over `max_payload` (the protocol's
    size limit unless a foreign input needs more: a ROS map) are refused on arrival
    (`oversize`). `drops` counts the rest by reason: "full" (the key's
    queue was at `depth`), "budget" (the byte budget); `dropped_by_class` by priority class.
    """

    OVERFLOW = "\0other"  # the shared queue of keys beyond max_keys (no real key has a NUL)

    def __init__(
        self,
        depth: int = 64,
        max_keys: int = 64,
        max_bytes: int = 16 << 20,
        priority: Callable[[str], int] | None = None,
        max_payload: int = m.MAX_PAYLOAD_BYTES,
    ) -> None:
        self.depth = depth
        self.max_payload = max_payload
        self.max_keys = max_keys
        self.max_bytes = max_bytes
        self._priority = priority or (lambda _key: 0)
        self._queues: dict[str, _Queue] = {}
        self._bytes = 0
        self._cv = threading.Condition()
        self.drops: Counter[str] = Counter()
        self.dropped_by_class: Counter[int] = Counter()
        self.oversize = 0

    @property
    def dropped(self) -> int:
        return self.drops.total()

    def put(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        with self._cv:
            if len(payload) > self.max_payload:
                self.oversize += 1
                return
            q = self._queues.get(key)
            if q is None:
                slot = key if len(self._queues) < self.max_keys else self.OVERFLOW
                q = self._queues.get(slot)
                if q is None:
                    q = self._queues[slot] = _Queue(self._priority(key))
            need = len(payload) + ENTRY_OVERHEAD
            while q.items and len(q.items) >= self.depth:
                self._evict(q, "full")
            while self._bytes + need > self.max_bytes:
                victim = self._victim(q)
                if victim is None:  # other keys of this class hold the budget: drop the newcomer
                    self.drops["budget"] += 1
                    self.dropped_by_class[q.cls] += 1
                    return
                self._evict(victim, "budget")
            q.items.append(Received(key, payload, time.monotonic(), time.time_ns(), attachment))
            q.nbytes += need
            self._bytes += need
            self._cv.notify_all()

    def _victim(self, own: _Queue) -> _Queue | None:
        """Whose oldest goes to make room for `own`'s newcomer: the fullest queue of the lowest
        class below `own`'s, else `own` itself (None when it is empty)."""
        lower = [q for q in self._queues.values() if q.cls > own.cls and q.items]
        if lower:
            low = max(q.cls for q in lower)
            return max((q for q in lower if q.cls == low), key=lambda q: q.nbytes)
        return own if own.items else None

    def _evict(self, q: _Queue, reason: str) -> None:
        r = q.items.popleft()
        cost = len(r.payload) + ENTRY_OVERHEAD
        q.nbytes -= cost
        self._bytes -= cost
        self.drops[reason] += 1
        self.dropped_by_class[q.cls] += 1

    @property
    def queued_bytes(self) -> int:
        return self._bytes

    def wait(self, timeout: float) -> None:
        with self._cv:
            if not self._bytes:
                self._cv.wait(timeout)

    def pop_all(self) -> list[Received]:
        """Everything queued, oldest first across keys."""
        with self._cv:
            items = [r for q in self._queues.values() for r in q.items]
            for q in self._queues.values():
                q.items.clear()
                q.nbytes = 0
            self._bytes = 0
        items.sort(key=lambda r: r.t_recv)
        return items

    def pop_batch(self, max_bytes: int) -> list[Received]:
        """At most `max_bytes` (payloads + ENTRY_OVERHEAD; at least one message) of what is
        queued: the highest class first, its keys in turn (one message each per round, oldest
        first), so that a backlog is worked off control first and no key starves another."""
        out: list[Received] = []
        taken = 0
        with self._cv:
            for cls in sorted({q.cls for q in self._queues.values()}):
                ring = [q for q in self._queues.values() if q.cls == cls and q.items]
                while ring:
                    for q in ring:
                        if taken >= max_bytes and out:
                            return out
                        r = q.items.popleft()
                        cost = len(r.payload) + ENTRY_OVERHEAD
                        q.nbytes -= cost
                        self._bytes -= cost
                        taken += cost
                        out.append(r)
                    ring = [q for q in ring if q.items]
        return out


# Sessions still open when the program ends. Zenoh runs each subscriber's Python callback in a
# non-daemon thread, so a session nobody closed holds the interpreter's exit for good (a test
# that failed before its close() held CI until its deadline). Whatever a program forgets to
# close is closed as the main thread ends: threading's exit hook runs before the interpreter
# joins those threads (plain atexit runs after, too late); it is what concurrent.futures uses.
_OPEN: weakref.WeakSet[Bus] = weakref.WeakSet()


def _close_forgotten_sessions() -> None:
    for bus in list(_OPEN):
        bus.close()


getattr(threading, "_register_atexit", atexit.register)(_close_forgotten_sessions)


class Bus:
    def __init__(self, name: str, robot_id: str, conf: Any) -> None:
        self.name = name
        self.robot_id = topics.check_robot_id(robot_id)
        try:
            self.session = zenoh.open(conf)
        except Exception as exc:  # zenoh appends its source location: not for a user
            reason = str(exc).split(" at /")[0].strip()
            raise ConfigError(f"cannot open Zenoh session ({reason})") from None
        self._pubs: dict[str, Any] = {}
        self._seq: dict[str, int] = {}
        self._subs: list[Any] = []
        self._token: Any = None
        self._tokens: list[Any] = []  # declare_token's, undeclared at close
        self.block = False  # puts wait for a congested link instead of dropping (tools only)
        _OPEN.add(self)

    def announce(self, settle_s: float = 0.3) -> None:
        """Declare this service alive; call it once its subscriptions are in place. A moment
        passes first: a peer that sees the token waits for this service's answers, so the
        routes from publishers to the new subscriptions must exist by then (a stage restarted
        under lockstep otherwise missed the first Tracks after its token, costing a timeout)."""
        if self._token is None:
            time.sleep(settle_s)
            self._token = self.session.liveliness().declare_token(
                topics.alive_key(self.robot_id, self.name)
            )

    # -- publishing -----------------------------------------------------------
    def publish(
        self,
        topic: topics.Topic | str,
        schema: m.Schema,
        body: dict[str, Any],
        key: str | None = None,
    ) -> int:
        """Encode, validate and put; returns the header.seq used."""
        k = key or topics.key(self.robot_id, topic)
        seq = self._seq.get(k, 0)
        payload = m.encode(schema, body, seq, time.time_ns(), self.name)  # raises if invalid
        self._seq[k] = seq + 1  # only sent messages use up a seq: receivers see no gaps
        self.put_raw(k, payload)
        return seq

    def put_raw(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        """`payload` as it is on `key`; `attachment` rides along (rmw_zenoh requires one)."""
        pub = self._pubs.get(key)
        if pub is None:
            cc = zenoh.CongestionControl.BLOCK if self.block else zenoh.CongestionControl.DROP
            pub = self._pubs[key] = self.session.declare_publisher(
                key,
                congestion_control=cc,
                priority=zenoh.Priority.DATA_HIGH,
            )
        pub.put(payload, attachment=attachment)

    # -- subscribing ------------------------------------------------------------
    def subscribe(self, key_exprs: Iterable[str], inbox: Inbox) -> None:
        def on_sample(sample: zenoh.Sample, _inbox: Inbox = inbox) -> None:
            att = sample.attachment
            _inbox.put(str(sample.key_expr), sample.payload.to_bytes(),
                       None if att is None else att.to_bytes())  # fmt: skip

        for k in key_exprs:
            self._subs.append(self.session.declare_subscriber(k, on_sample))

    def subscribe_history(self, key_expr: str, inbox: Inbox, max_samples: int = 1) -> None:
        """`subscribe`, plus what publishers with a cache hold (zenoh-ext's AdvancedPublisher:
        rmw_zenoh's transient-local publishers, e.g. a map_server's /map): asked for now and
        again whenever a late publisher appears (its liveliness), `max_samples` per publisher."""
        import zenoh.ext as zext

        def on_sample(sample: zenoh.Sample, _inbox: Inbox = inbox) -> None:
            att = sample.attachment
            _inbox.put(str(sample.key_expr), sample.payload.to_bytes(),
                       None if att is None else att.to_bytes())  # fmt: skip

        history = zext.HistoryConfig(detect_late_publishers=True, max_samples=max_samples)
        self._subs.append(zext.declare_advanced_subscriber(
            self.session, key_expr, on_sample, history=history, subscriber_detection=True
        ))  # fmt: skip

    def query_into(self, selector: str, inbox: Inbox, timeout: float = 2.0) -> None:
        """Ask `selector` once, in the background; each reply goes into `inbox` under its own
        key, whatever the selector (a cache behind a prefixed queryable answers with the data's
        key: zenoh-bridge-ros2dds' `@ros2_pub_cache/<bridge>/<topic>`)."""

        def on_reply(reply: zenoh.Reply, _inbox: Inbox = inbox) -> None:
            s = reply.ok
            if s is not None:
                att = s.attachment
                _inbox.put(str(s.key_expr), s.payload.to_bytes(),
                           None if att is None else att.to_bytes())  # fmt: skip

        self.session.get(selector, on_reply, accept_replies=zenoh.ReplyKeyExpr.ANY,
                         timeout=timeout)  # fmt: skip

    def zid(self) -> str:
        return str(self.session.info.zid())

    def declare_token(self, key: str) -> None:
        """A liveliness token on `key` for this session's life (e.g. ROS 2 graph entries)."""
        self._tokens.append(self.session.liveliness().declare_token(key))

    def watch_alive(self, services: Iterable[str], on_change) -> None:
        """on_change(service, alive: bool) from Zenoh's thread; keep it trivial."""
        wanted = set(services)
        prefix = topics.alive_key(self.robot_id, "")

        def on_token(sample: zenoh.Sample) -> None:
            svc = str(sample.key_expr)[len(prefix) :]
            if svc in wanted:
                on_change(svc, sample.kind == zenoh.SampleKind.PUT)

        self._subs.append(
            self.session.liveliness().declare_subscriber(
                topics.alive_key(self.robot_id, "*"), on_token, history=True
            )
        )

    def is_alive(self, service: str, settle: float = 1.0, timeout: float = 3.0) -> bool:
        """Whether a liveliness token of `service` exists on this robot id. A session just
        opened may not have its routes yet, and then a query finds nothing although the token
        exists: so this listens (with history) and asks again for `settle` seconds after the
        first link before it says no. No link within `timeout`: OhsnError (no answer is not no)."""
        deadline = time.monotonic() + timeout
        info = self.session.info
        while not (list(info.routers_zid()) or list(info.peers_zid())):
            if time.monotonic() > deadline:
                raise OhsnError("not connected to any Zenoh router or peer: cannot tell whether "
                                f"{service} is alive")  # fmt: skip
            time.sleep(0.02)
        seen = threading.Event()
        key = topics.alive_key(self.robot_id, service)
        sub = self.session.liveliness().declare_subscriber(
            key, lambda s: seen.set() if s.kind == zenoh.SampleKind.PUT else None, history=True
        )
        try:
            until = time.monotonic() + settle
            while not seen.is_set() and time.monotonic() < until:
                if any(r.ok is not None for r in self.session.liveliness().get(key, timeout=0.2)):
                    return True
                seen.wait(0.1)
            return seen.is_set()
        finally:
            sub.undeclare()

    def close(self) -> None:
        if self not in _OPEN:
            return  # closed already
        _OPEN.discard(self)
        try:
            for t in [self._token, *self._tokens]:
                if t is not None:
                    t.undeclare()
            for s in self._subs:
                s.undeclare()
            self.session.close()
        except Exception:  # closing a session whose router is gone must not raise at exit
            pass
