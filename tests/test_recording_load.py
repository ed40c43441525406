"""The recorder under a flood (issue 25): its inbox stays within its byte budget, the control
path is kept and recorded first, drops are counted by reason; `ohsn fuzz --load` leaves no
busy process behind. Fast: a fake flood into the real Inbox and Pump, no Zenoh session."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.bus import ENTRY_OVERHEAD, Inbox
from ohsn_common.busy import BusyLoad
from ohsn_common.recording_load import CONTROL_PATH, Pump, priority

RID = "r1"
CONTROL = [tp.key(RID, t) for t in CONTROL_PATH]
OTHER = [tp.key(RID, t) for t in (tp.TRUTH, tp.COOP, tp.HORIZON)] + [f"ohsn/{RID}/health/x"]


def _flood(box: Inbox, n: int, every: int = 50) -> list[tuple[str, bytes]]:
    """n messages of 1 KiB off the control path, one control message every `every`; returns
    the control ones in the order sent. Checks the budget after every put."""
    control = []
    for i in range(n):
        if i % every == 0:
            key = CONTROL[(i // every) % len(CONTROL)]
            payload = b"c%08d" % i + bytes(200)
            control.append((key, payload))
        else:
            key, payload = OTHER[i % len(OTHER)], b"o%08d" % i + bytes(1024)
        box.put(key, payload)
        assert box.queued_bytes <= box.max_bytes
    return control


def test_a_flood_stays_within_the_byte_budget_and_keeps_the_control_path():
    budget = 64 << 10
    box = Inbox(depth=4096, max_bytes=budget, priority=priority(RID))
    control = _flood(box, 5000)
    held = box.pop_all()
    kept = [(r.key, r.payload) for r in held]
    # every control message is still there, although the flood was ~80x the budget
    assert [c for c in kept if c[0] in CONTROL] == control
    assert sum(len(r.payload) + ENTRY_OVERHEAD for r in held) <= budget
    assert box.dropped_by_class[0] == 0 and box.dropped_by_class[1] > 4000
    assert box.dropped == box.drops["budget"] == 5000 - len(held)


def test_control_messages_beyond_their_share_drop_their_own_oldest_and_are_counted():
    box = Inbox(depth=4096, max_bytes=16 << 10, priority=priority(RID))
    for i in range(200):
        box.put(CONTROL[0], b"%06d" % i + bytes(500))
    held = box.pop_all()
    assert held and held[-1].payload.startswith(b"000199")  # the newest are kept
    assert box.dropped_by_class[0] == 200 - len(held) == box.drops["budget"]


def test_a_full_key_queue_drops_its_oldest_as_full():
    box = Inbox(depth=3, max_bytes=1 << 20)
    for i in range(5):
        box.put(OTHER[0], b"%d" % i)
    assert [r.payload for r in box.pop_all()] == [b"2", b"3", b"4"]
    assert box.drops["full"] == 2 and box.dropped == 2


def test_a_batch_is_bounded_and_takes_the_control_path_first():
    box = Inbox(depth=4096, max_bytes=1 << 20, priority=priority(RID))
    control = _flood(box, 400, every=20)
    first = box.pop_batch(12 << 10)  # 20 control messages of ~460 B, then others
    assert sum(len(r.payload) + ENTRY_OVERHEAD for r in first) <= (12 << 10) + 1290
    assert [(r.key, r.payload) for r in first[: len(control)]] == control
    assert len(first) > len(control) and all(r.key in OTHER for r in first[len(control) :])
    rest = box.pop_batch(8 << 10)
    assert rest and all(r.key in OTHER for r in rest)
    assert {r.key for r in rest} == set(OTHER)  # the other keys in turn, none starved


class FakeSink:
    """Records what the pump hands over, as the SegmentedRecorder would."""

    def __init__(self) -> None:
        self.batches: list[tuple[list[str], bool]] = []
        self.view_errors = 0
        self.flushes = 0

    views_skipped = 0

    def log_many(self, items, behind=False):
        rows = list(items)
        keep_invalid = not behind
        self.batches.append(([k for k, _, _ in rows], keep_invalid))
        bad = sum(1 for _, p, _ in rows if p.startswith(b"o"))  # stands for "undecodable"
        return len(rows) - (0 if keep_invalid else bad), bad, 0 if keep_invalid else bad

    def flush(self) -> None:
        self.flushes += 1


def test_an_overloaded_pump_records_control_first_degrades_and_stops_keeping_garbage():
    box = Inbox(depth=4096, max_bytes=64 << 10, priority=priority(RID))
    control = _flood(box, 2000)
    sink = FakeSink()
    now = [0.0]
    pump = Pump(box, sink, batch_bytes=24 << 10, clock=lambda: now[0])  # 40 control: ~18 KiB
    assert pump.step() is True  # more than a batch still waits: go on after a short pause
    assert pump.pause_s(True, 0.25) == max(0.005, 0.5 * pump.busy_s) < 0.25
    keys, keep = sink.batches[0]
    assert pump.degraded and keep is False  # the inbox dropped: behind
    assert keys[: len(control)] == [k for k, _ in control]  # every control message, first
    while pump.step():
        pass
    pump.step()  # less than a batch was left: the loop takes it at its next tick
    assert box.queued_bytes == 0 and sink.flushes == len(sink.batches)
    total = sum(len(k) for k, _ in sink.batches)
    assert pump.counts["recorded"] + pump.counts["not_recorded"] == total
    assert pump.counts["rejected"] == pump.counts["not_recorded"] > 0
    now[0] += 10.0  # caught up, nothing dropped since: running again, garbage kept as evidence
    box.put(OTHER[0], b"o" + bytes(10))
    pump.step()
    assert not pump.degraded and sink.batches[-1][1] is True


def test_the_recorder_decodes_first_and_overloaded_keeps_no_undecodable_payload(tmp_path):
    pytest.importorskip("rerun")
    from ohsn_common.recording import Recorder

    rec = Recorder(tmp_path / "x.rrd", RID)
    good = m.encode(m.GOAL, {"x": 1.0, "y": 2.0, "ttl_s": 2.0}, 0, time.time_ns(), "t")
    goal = tp.key(RID, tp.GOAL)
    try:
        assert rec.log_many([(goal, b"\xc1junk", 1), (goal, good, 2)]) == (2, 1, 0)
        assert rec.log_many([(goal, b"\xc1junk", 3), (goal, good, 4)], behind=True) == (
            1, 1, 1)  # fmt: skip
        # behind, a topic is drawn at most 20 times a second; every message is still kept raw
        skipped = rec.views_skipped  # 1: the goal at 4 ns came 2 ns after the one drawn
        flood = [(goal, good, 10**9 + k * 10**6) for k in range(100)]  # 100 in 0.1 s
        assert rec.log_many(flood, behind=True) == (100, 0, 0)
        assert (skipped, rec.views_skipped - skipped) == (1, 98)  # drawn at 0 and 50 ms
        rec.flush()
    finally:
        rec.close()
    assert rec.view_errors == 0 and (tmp_path / "x.rrd").stat().st_size > 0


def test_busy_load_runs_n_processes_and_stops_them():
    with BusyLoad(2) as load:
        assert load.alive() == 2
    assert load.alive() == 0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_busy_processes_die_with_a_killed_parent():
    code = "import sys, time\nfrom ohsn_common.busy import BusyLoad\nb = BusyLoad(1).__enter__()\n"
    code += "print(b.procs[0].pid, flush=True)\ntime.sleep(60)\n"
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert parent.stdout is not None
        child = int(parent.stdout.readline())
    finally:
        parent.kill()  # SIGKILL: no finally, no atexit in the parent
        parent.wait()
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and _alive(child):
        time.sleep(0.05)
    assert not _alive(child)


def _alive(pid: int) -> bool:
    """Running (a zombie, dead and not yet reaped by init, is not)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_a_segment_ends_when_reruns_index_of_it_reaches_its_budget(tmp_path):
    pytest.importorskip("rerun")
    from ohsn_common.recording import VIEW_ROW_BYTES, SegmentedRecorder

    rec = SegmentedRecorder(tmp_path / "run.rrd", RID, segment_index_bytes=40 * VIEW_ROW_BYTES)
    goal = tp.key(RID, tp.GOAL)
    good = m.encode(m.GOAL, {"x": 1.0, "y": 2.0, "ttl_s": 2.0}, 0, time.time_ns(), "t")
    try:
        for k in range(100):  # one drawn row each (world/goal): ~2.5 budgets
            rec.log_many([(goal, good, 10**9 + k * 10**8)])
    finally:
        rec.close()
    assert [p.name for p in rec.paths] == ["run.rrd", "run.1.rrd", "run.2.rrd"]
    assert all(p.exists() for p in rec.paths) and rec.count == 100
