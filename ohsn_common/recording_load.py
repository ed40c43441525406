"""The recorder under load: what it may hold is bounded, and the control path goes first.

Memory, by construction (not by the CPU keeping up):
  - the inbox holds at most INBOX_BYTES, each message costing its payload plus the bus's
    ENTRY_OVERHEAD; a key off the control path loses its oldest first when the budget is hit
    (`priority`: perception/tracks, state/odom, control/cmd_vel, mpc/plan, goal are class 0);
  - the loop takes at most BATCH_BYTES at a time (`Inbox.pop_batch`, control first), records
    it and waits until rerun has written it to the file (a blocking flush), so rerun's own
    queues hold at most one batch; the batch's Python objects go before the next one;
  - while it is behind (a full batch still waiting, or the inbox dropped something), it is
    `degraded`: undecodable payloads are then counted (`rejected`, `not_recorded`) but not kept
    raw, a topic's viewer entities are drawn at most 20 times a second (`views_skipped`; the
    raw payload of every message is still recorded), and freed heap goes back to the system
    (malloc_trim).
What was dropped is counted by reason in the heartbeat (schemas.COUNTERS: `inbox_dropped_full`,
`inbox_dropped_budget`, `inbox_dropped_control`, `not_recorded`).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import time
from collections.abc import Callable, Iterable
from typing import Protocol

from ohsn_common import topics as tp
from ohsn_common.bus import Inbox, Received

CONTROL_PATH = (tp.TRACKS, tp.ODOM, tp.CMD_VEL, tp.PLAN, tp.GOAL)
INBOX_BYTES = 8 << 20  # all the recorder may queue (payloads + per-message overhead)
BATCH_BYTES = 1 << 20  # taken, recorded and flushed at a time
DEGRADED_HOLD_S = 2.0  # stays `degraded` this long after it last fell behind
# Behind, the loop still pauses after each batch for this share of the batch's time (at least
# MIN_PAUSE_S): Zenoh's callbacks need the GIL to queue (and count) what arrives, and a loop
# that never let go of it made them wait while messages were lost in Zenoh's own queues,
# uncounted (~30 % of a 1.1 M-message flood).
PAUSE_SHARE = 0.5
MIN_PAUSE_S = 0.005
SWITCH_INTERVAL_S = 0.001  # sys.setswitchinterval for the recorder: callbacks wait <= 1 ms
TRIM_EVERY_S = 1.0  # at most this often: malloc_trim walks the heap


def priority(robot_id: str) -> Callable[[str], int]:
    """A key's class for the recorder's inbox: 0 on the control path, 1 for the rest."""
    control = {tp.key(robot_id, t) for t in CONTROL_PATH}
    return lambda key: 0 if key in control else 1


class Sink(Protocol):
    """What the pump records into (recording.SegmentedRecorder)."""

    @property
    def view_errors(self) -> int: ...

    @property
    def views_skipped(self) -> int: ...

    def log_many(
        self, items: Iterable[tuple[str, bytes, int]], behind: bool = False
    ) -> tuple[int, int, int]: ...

    def flush(self) -> None: ...


def _malloc_trim() -> Callable[[], object] | None:
    """glibc's malloc_trim(0): freed payloads of a burst otherwise stay in the process's arenas
    (Zenoh's threads allocate them, the loop frees them), and RSS keeps the burst's peak."""
    name = ctypes.util.find_library("c")
    try:
        fn = ctypes.CDLL(name).malloc_trim if name else None
    except (OSError, AttributeError):
        return None
    return (lambda: fn(0)) if fn is not None else None


class Pump:
    """Moves the inbox into the recording, one bounded batch at a time; keeps the counts."""

    def __init__(
        self,
        inbox: Inbox,
        sink: Sink,
        batch_bytes: int = BATCH_BYTES,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.inbox, self.sink = inbox, sink
        self.batch_bytes = batch_bytes
        self.clock = clock
        self.counts = {"recorded": 0, "rejected": 0, "not_recorded": 0, "view_errors": 0}
        self._dropped_seen = 0
        self._degraded_until = -1.0
        self._trim = _malloc_trim()
        self._next_trim = 0.0
        self.busy_s = 0.0  # the last step's time

    @property
    def degraded(self) -> bool:
        return self.clock() < self._degraded_until

    def step(self) -> bool:
        """Record one batch; True when another full batch is already waiting (go on after
        `pause_s`)."""
        t0 = time.monotonic()
        behind = self.inbox.dropped > self._dropped_seen
        self._dropped_seen = self.inbox.dropped
        batch = self.inbox.pop_batch(self.batch_bytes)
        more = self.inbox.queued_bytes >= self.batch_bytes
        if behind or more:
            self._degraded_until = self.clock() + DEGRADED_HOLD_S
        if batch:
            self._record(batch, behind=self.degraded)
        del batch  # released before the next one is taken
        self.sink.flush()  # rerun holds no more than this batch
        if self.degraded and self._trim is not None and self.clock() >= self._next_trim:
            self._next_trim = self.clock() + TRIM_EVERY_S
            self._trim()
        self.busy_s = time.monotonic() - t0
        return more

    def pause_s(self, more: bool, period_s: float) -> float:
        """How long to wait before the next step: the rest of `period_s` while it keeps up,
        a share of the batch's time while it is behind (see PAUSE_SHARE)."""
        if more:
            return max(MIN_PAUSE_S, PAUSE_SHARE * self.busy_s)
        return max(MIN_PAUSE_S, period_s - self.busy_s)

    def _record(self, batch: list[Received], behind: bool) -> None:
        view_errors = self.sink.view_errors
        kept, bad, dropped = self.sink.log_many(
            ((r.key, r.payload, r.wall_ns) for r in batch), behind=behind
        )
        self.counts["recorded"] += kept
        self.counts["rejected"] += bad
        self.counts["not_recorded"] += dropped
        self.counts["view_errors"] += self.sink.view_errors - view_errors
        self.counts["views_skipped"] = self.sink.views_skipped
