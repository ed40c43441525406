"""Service plumbing without transport: a step never dies on its input, outputs are safe, state
survives restarts (issue 11)."""

import json
import logging
import math
import subprocess
import sys
from collections import Counter
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.bus import Inbox, Received
from ohsn_common.errors import OhsnError
from ohsn_common.recording import next_segment, segments
from ohsn_common.sim.metrics import EpisodeRecord
from services.common import Runtime


class FakeBus:
    def __init__(self) -> None:
        self.sent: list[tuple[str, bytes]] = []

    def publish(self, topic, schema, body, key=None):
        payload = m.encode(schema, body, len(self.sent), 0, "test")  # validates, like the real one
        self.sent.append((str(topic), payload))
        return len(self.sent) - 1


def bare_runtime() -> Runtime:
    rt = Runtime.__new__(Runtime)
    rt.log = logging.getLogger("test")
    rt.name = "test"
    rt.counters = Counter()
    rt.inbox = Inbox()
    rt.bus = FakeBus()
    rt._warned = {}
    rt._next_beat = 0.0
    rt._started = 0.0
    rt.state = "running"
    return rt


def test_an_output_that_fails_validation_is_replaced_by_the_safe_one():
    rt = bare_runtime()
    bad = {"t": 1.0, "tracks_seq": 3, "v": math.nan, "omega": 0.0, "mode": "nominal"}
    safe = bad | {"v": 0.0, "mode": "fallback"}
    assert rt.publish(tp.CMD_VEL, m.VELOCITY_CMD, bad, safe) == 0
    assert rt.counters["publish_errors"] == 1
    assert m.decode(rt.bus.sent[0][1], m.VELOCITY_CMD)["v"] == 0.0
    assert rt.publish(tp.CMD_VEL, m.VELOCITY_CMD, bad) is None  # no safe answer: nothing sent
    assert rt.counters["publish_errors"] == 2 and len(rt.bus.sent) == 1


def test_a_deeply_nested_message_is_a_counted_rejection(caplog):
    rt = bare_runtime()
    w = {"header": {"schema": "ohsn.Tracks/1", "seq": "\0hole\0", "stamp_ns": 0, "frame": "w",
                    "source": "x"}, "body": {}}  # fmt: skip
    import msgpack

    raw = msgpack.packb(w).replace(msgpack.packb("\0hole\0"), b"\x91" * 1000 + b"\x00")
    with caplog.at_level(logging.WARNING):
        for _ in range(100):
            assert rt.decode(Received("ohsn/r/perception/tracks", raw, 0.0, 0), m.TRACKS) is None
    assert rt.counters["rejected"] == 100
    assert len(caplog.records) == 1 and len(caplog.records[0].getMessage()) < 200  # rate-limited


def test_step_failures_are_counted_and_logged_once_a_second(caplog):
    rt = bare_runtime()
    with caplog.at_level(logging.WARNING):
        for _ in range(50):
            rt.step_failed("MPC step", RuntimeError("boom"))
    assert rt.counters["step_errors"] == 50 and len(caplog.records) == 1


def test_stage_one_answers_conservatively_when_its_output_is_not_finite():
    from services.coop_inference.__main__ import safe_probs

    p, replaced = safe_probs(np.array([0.2, math.nan]), 2)
    assert replaced and p.tolist() == [0.0, 0.0]
    p, replaced = safe_probs(np.array([0.5]), 2)  # a bug gave the wrong size
    assert replaced and p.tolist() == [0.0, 0.0]
    p, replaced = safe_probs(np.array([1.0000001, -1e-9]), 2)
    assert not replaced and p.tolist() == [1.0, 0.0]


def test_stage_one_at_the_edge_of_the_world_stays_publishable():
    """The person at x = 1e20 m is now refused by the schema; at the range's edge (1e5 m) the
    answer, after safe_probs, is still a valid message."""
    from ohsn_common.coop.infer import CoopEstimator
    from ohsn_common.state import Observation, RobotState
    from services.coop_inference.__main__ import safe_probs

    est = CoopEstimator(trace=False)
    for k in range(3):
        obs = Observation(0.25 * k, np.arange(3), np.array([[1e5, -1e5], [-1e5, 1e5], [0.0, 1.0]]),
                          np.array([[20.0, -20.0], [0.0, 0.0], [1.0, 0.0]]))  # fmt: skip
        p, _ = safe_probs(est.step(RobotState(-1e5, 1e5, 100.0, 20.0, -20.0), obs), 3)
        body = {"t": obs.t, "tracks_seq": k, "ids": obs.ids, "p": p}
        m.encode(m.COOP_PROBS, body, 0, 0, "test")


def test_stage_two_answers_the_default_horizon_without_a_goal():
    from ohsn_common.mpc.policy import FixedHorizon
    from ohsn_common.state import Observation
    from services.horizon_policy.__main__ import horizon_for

    assert horizon_for(FixedHorizon(3), Observation(0.0), None, None, None, 6) == 6


def test_horizon_fixed_out_of_range_is_a_user_error():
    from services.horizon_policy.__main__ import make_source

    with pytest.raises(OhsnError, match="--fixed"):
        make_source(SimpleNamespace(fixed=100, weights=None))


def record(i: int, scenario: str = "mid", seed: int = 0) -> EpisodeRecord:
    return EpisodeRecord("stack", scenario, seed, i, "success", 10.0, 9.0, 40, 0, 0, 0.5, 0)


def test_a_restarted_simulator_resumes_its_results(tmp_path):
    from services.sim_source.__main__ import resume_records

    path = tmp_path / "results.json"
    assert resume_records(path, "mid", 0) == []
    path.write_text(json.dumps({"episodes": [record(0).to_dict(), record(1).to_dict()]}))
    done = resume_records(path, "mid", 0)
    assert [r.index for r in done] == [0, 1] and done[0] == record(0)
    with pytest.raises(OhsnError, match="another scenario"):
        resume_records(path, "high", 0)
    path.write_text("{not json")
    with pytest.raises(OhsnError, match="cannot be resumed"):
        resume_records(path, "mid", 0)


def test_recorder_segments_never_reuse_a_file(tmp_path):
    base = tmp_path / "run.rrd"
    assert next_segment(base) == base
    base.write_bytes(b"x")
    assert next_segment(base) == tmp_path / "run.1.rrd"
    (tmp_path / "run.1.rrd.open").write_text("")  # being written (or its writer was killed)
    assert next_segment(base) == tmp_path / "run.2.rrd"
    (tmp_path / "run.1.rrd").write_bytes(b"x")
    (tmp_path / "run.10.rrd").write_bytes(b"x")
    (tmp_path / "run.other.rrd").write_bytes(b"x")
    assert segments(base) == [base, tmp_path / "run.1.rrd", tmp_path / "run.10.rrd"]


def test_the_recorder_moves_to_a_new_segment_and_every_segment_verifies(tmp_path):
    import subprocess
    import time

    from ohsn_common.recording import SegmentedRecorder, rerun_cli
    from ohsn_common.replay import read_raw

    base = tmp_path / "run.rrd"
    rec = SegmentedRecorder(base, "r1", segment_s=0.3)
    body = {"x": 1.0, "y": 2.0, "ttl_s": 1.0}
    for k in range(6):
        rec.log_many([(tp.key("r1", tp.GOAL), m.encode(m.GOAL, body, k, 0, "x"), time.time_ns())])
        time.sleep(0.12)
    rec.close()
    assert len(rec.paths) >= 2 and rec.paths == segments(base) and rec.count == 6
    total = 0
    for p in rec.paths:
        ok = subprocess.run([rerun_cli(), "rrd", "verify", str(p)], capture_output=True, text=True)
        assert ok.returncode == 0, ok.stderr
        total += len(read_raw(p))
        assert not p.with_name(p.name + ".open").exists()
    assert total == 6
    by_rows = SegmentedRecorder(tmp_path / "rows.rrd", "r1", segment_rows=2)
    for k in range(5):
        by_rows.log_many([(tp.key("r1", tp.GOAL), m.encode(m.GOAL, body, k, 0, "x"), k)])
    by_rows.close()
    assert len(by_rows.paths) == 3 and sum(len(read_raw(p)) for p in by_rows.paths) == 5


def test_replay_leaves_control_topics_out_unless_asked(tmp_path):
    from ohsn_common.replay import CONTROL_NAMES, replay

    assert {"control/cmd_vel", "goal", "mpc/plan"} == CONTROL_NAMES
    with pytest.raises(OhsnError, match="control topics"):
        replay(tmp_path / "x.rrd", None, "r1", ["perception/tracks", "goal"], 1.0, None)


def test_a_runtime_bounds_its_inbox_as_asked():
    """The recorder asks for a deeper, larger inbox than the stages (a real Zenoh session)."""
    import argparse
    import signal

    from services.common import add_common_args

    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    args = add_common_args(argparse.ArgumentParser()).parse_args(
        ["--listen", "tcp/127.0.0.1:0", "--connect", "tcp/127.0.0.1:9"]  # nobody there
    )
    rt = Runtime("recorder", args, inbox_depth=4096, inbox_bytes=64 << 20)
    try:
        assert (rt.inbox.depth, rt.inbox.max_bytes) == (4096, 64 << 20)
    finally:
        rt.close()
        for s, h in handlers.items():
            signal.signal(s, h)


@pytest.mark.parametrize("stage", [["coop"], ["planner", "cv"], ["planner", "social"]])
def test_a_stage_built_as_its_service_builds_it_is_warm_for_its_first_steps(stage):
    """In a new process, numba's kernels load (or, on a fresh install, compile) at their first
    call: 0.4-1 s that fell on the first real steps (a restarted Stage I held a lockstep run
    for ~1 s; on a fresh install the MPC's first command came after the simulator gave up).
    Stage I's constructor and the MPC's `warm_up` now pay it, and leave no state behind."""
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-m", "tests.first_steps", *stage], cwd=root,
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    got = json.loads(out.stdout)
    assert got["kernels"] and got["fresh"]
    assert got["loaded_by_steps"] == [], got
