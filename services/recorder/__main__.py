"""The recorder: every message under ohsn/<robot-id>/** into a rerun recording.

Restarted on the same `--out` (the launcher does that after a crash), it writes the next
segment `<run>.<i>.rrd` and never touches the earlier ones (it also moves on to a new segment
every 10 minutes, 200 000 messages or 8 MB of rerun index); once it records, it repairs
segments whose recorder was killed (docs/protocol.md, "Recordings"). Under load it stays
bounded and records the control path first (ohsn_common/recording_load.py).
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

from ohsn_common import paths
from ohsn_common import topics as tp
from ohsn_common.recording import FLUSH_S, SegmentedRecorder, repair_unfinished
from ohsn_common.recording_load import (
    BATCH_BYTES,
    INBOX_BYTES,
    SWITCH_INTERVAL_S,
    Pump,
    priority,
)
from services.common import Runtime, add_common_args, run_main

NAME = "recorder"


def main(args: argparse.Namespace) -> int:
    base = args.out or paths.recordings() / f"{time.strftime('%Y%m%d-%H%M%S')}-{args.robot_id}.rrd"
    rt = Runtime(NAME, args, inbox_depth=4096, inbox_bytes=INBOX_BYTES,
                 priority=priority(args.robot_id))  # fmt: skip
    recorder = SegmentedRecorder(base, args.robot_id)
    out = recorder.paths[0]
    rt.bus.subscribe([tp.all_keys(args.robot_id)], rt.inbox)
    rt.state = "running"
    rt.bus.announce()
    rt.log.info("recording to %s", out)

    def repair() -> None:  # in the background: recording must not wait for an old file
        for fixed in repair_unfinished(out.parent, skip=recorder.paths):
            rt.log.warning("repaired %s (its recorder was killed)", fixed)

    threading.Thread(target=repair, name="repair", daemon=True).start()
    pump = Pump(rt.inbox, recorder)
    try:
        # A fixed cadence while it keeps up, not "whenever something came": each batch writes
        # one chunk per entity, and rerun keeps an index entry per chunk until the file closes
        # (a flood logged message by message grew this process by ~1.4 KiB per message).
        # Behind, it goes on after a short pause, one bounded batch at a time (recording_load).
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        while not rt.stop.is_set():
            more = _step(rt, pump)
            rt.stop.wait(pump.pause_s(bool(more), FLUSH_S))
        for _ in range(INBOX_BYTES // BATCH_BYTES + 1):  # what came while stopping: bounded
            if not rt.inbox.queued_bytes or _step(rt, pump) is None:
                break
    finally:
        recorder.close()
        rt.log.info("wrote %d messages to %s", recorder.count, ", ".join(map(str, recorder.paths)))
        rt.close()
    return 0


def _step(rt: Runtime, pump: Pump) -> bool | None:
    """One batch; its counts and state into the heartbeat. None: the batch failed."""
    try:
        more: bool | None = pump.step()
    except Exception as exc:  # a batch rerun cannot take: count it, keep recording
        rt.step_failed("recording", exc)
        more = None
    for name, n in pump.counts.items():  # the pump's totals: set, not added
        rt.counters[name] = n
    rt.counters["inbox_dropped_control"] = rt.inbox.dropped_by_class[0]
    rt.state = "degraded" if pump.degraded else "running"
    rt.beat()
    return more


def parser() -> argparse.ArgumentParser:
    p = add_common_args(
        argparse.ArgumentParser(prog="python -m services.recorder", description=__doc__)
    )
    p.add_argument(
        "--out",
        type=Path,
        help="the .rrd file (default: recordings/<time>-<robot-id>.rrd); if it exists, the next "
        "free segment <out>.<i>.rrd",
    )
    return p


if __name__ == "__main__":
    run_main(NAME, parser(), main)
