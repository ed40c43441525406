"""Tracks and Odometry arrive on separate keys; the stages need them as pairs of the same step."""

from __future__ import annotations

import time
from collections.abc import Iterator

from ohsn_common import topics as tp
from ohsn_common.messages import Message

PAIR_WAIT_S = 1.0  # a Tracks message without its Odometry after this long is dropped


class TracksWithOdom:
    """Pairs each Tracks message with the Odometry of the same time stamp.

    Lockstep: every pair, in order. Realtime: only the newest pair (older
    ones are skipped and counted). Calls `on_reset` when time runs backwards
    (a new simulated episode restarts at t = 0), just before the first pair of
    the new episode is handed out. The time stamps decide, not the episode
    events: messages on different keys may overtake each other.
    """

    def __init__(
        self, rt, robot_id: str, lockstep: bool, extra: tuple[tp.Topic, ...] = (), on_reset=None
    ) -> None:
        self.rt = rt
        self.lockstep = lockstep
        self.keys = {tp.key(robot_id, t): t for t in (tp.TRACKS, tp.ODOM, *extra)}
        rt.bus.subscribe(self.keys, rt.inbox)
        self.tracks: list[tuple[Message, float]] = []
        self.odom: dict[float, Message] = {}
        self.latest: dict[str, Message] = {}
        self.latest_recv: dict[str, float] = {}
        # Stage outputs (they carry tracks_seq) by the Tracks message they answer.
        self.answers: dict[str, dict[int, tuple[Message, float]]] = {
            t.topic: {} for t in extra if any(f.name == "tracks_seq" for f in t.schema.fields)
        }
        self.on_reset = on_reset or (lambda: None)
        self.last_t = -1.0

    def _ingest(self) -> None:
        for r in self.rt.inbox.pop_all():
            topic = self.keys.get(r.key)
            if topic is None:
                continue
            msg = self.rt.decode(r, topic.schema)
            if msg is None:
                continue
            self.latest[topic.topic] = msg
            self.latest_recv[topic.topic] = r.t_recv
            if topic.topic in self.answers:
                table = self.answers[topic.topic]
                table[msg["tracks_seq"]] = (msg, r.t_recv)
                for old in [k for k in table if k < msg["tracks_seq"] - 64]:
                    del table[old]
            if topic is tp.TRACKS:
                self.tracks.append((msg, r.t_recv))
            elif topic is tp.ODOM:
                self.odom[msg["t"]] = msg

    def ready(self) -> Iterator[tuple[Message, Message]]:
        self._ingest()
        now = time.monotonic()
        out = []
        keep = []
        for tr, t_recv in self.tracks:
            od = self.odom.get(tr["t"])
            if od is not None:
                out.append((tr, od))
            elif now - t_recv < PAIR_WAIT_S:
                keep.append((tr, t_recv))
            else:
                self.rt.counters["unpaired_tracks"] += 1
        self.tracks = keep
        if out:
            newest_t = out[-1][0]["t"]
            self.odom = {t: o for t, o in self.odom.items() if t > newest_t}
        if not self.lockstep and len(out) > 1:
            self.rt.counters["tracks_skipped"] += len(out) - 1
            out = out[-1:]
        for tr, od in out:
            if tr["t"] < self.last_t:
                self.on_reset()
                self.rt.counters["resets"] += 1
            self.last_t = tr["t"]
            yield tr, od
