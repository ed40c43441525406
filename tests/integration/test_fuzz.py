"""`ohsn fuzz` as a user runs it: its own stack (`ohsn up local --clock realtime`), hostile traffic
of every category on every subscribed key, a report on stdout that is pure JSON. The long run
(100 000 per key) is the benchmark command `ohsn fuzz --count 100000` (docs/deployment.md)."""

from __future__ import annotations

import json
import subprocess
import sys

from ohsn_common import fuzz


def test_ohsn_fuzz_runs_its_own_stack_and_reports_json(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "ohsn_common.cli", "fuzz", "--count", "300", "--rate", "2000",
         "--settle", "3", "--json"],
        cwd=tmp_path, capture_output=True, text=True, timeout=280,
    )  # fmt: skip
    rep = json.loads(out.stdout)  # the whole of stdout: progress goes to stderr
    assert "[ohsn fuzz]" in out.stderr
    assert out.returncode == (0 if rep["ok"] else 1)
    keys = {name for name, _ in fuzz.fuzz_topics()}
    assert set(rep["sent"]) == keys
    for k, per_cat in rep["sent"].items():
        assert sum(per_cat.values()) == 300 and set(per_cat) == set(fuzz.CATEGORIES), k
    assert rep["crashes"] == 0 and rep["restarts"] == 0, rep["services"]
    assert rep["checks"]["every_rejection_counted"], rep["services"]
    for svc in ("sim_source", "coop_inference", "horizon_policy", "mpc", "recorder"):
        s = rep["services"][svc]
        assert s["hostile_in"] > 0 and s["rss_mb_end"] > 0, (svc, s)
        assert s["counters"].get("step_errors", 0) == 0, (svc, s)
    assert rep["cmd_vel_ratio"] >= 0.75, rep["cmd_vel_hz"]
    assert list(tmp_path.glob("runs/fuzz/*/runs/up/*/*.log")), "the stack logs are kept"


def test_ohsn_fuzz_ros2_floods_the_bridge_and_a_ros_robot_keeps_its_commands(tmp_path):
    """`ohsn fuzz --ros2`: the bridge on rmw_zenoh drives a stand-in ROS robot while every
    input topic gets samples that each break one wire rule; each is counted by its reason."""
    from ohsn_common.ros2 import fuzz as ros_fuzz

    out = subprocess.run(
        [sys.executable, "-m", "ohsn_common.cli", "fuzz", "--ros2", "--count", "1200", "--rate",
         "1000", "--settle", "3", "--json"],
        cwd=tmp_path, capture_output=True, text=True, timeout=280,
    )  # fmt: skip
    rep = json.loads(out.stdout)
    assert out.returncode == (0 if rep["ok"] else 1), out.stderr[-2000:]
    assert rep["count"] == 1200 and set(rep["sent"]) == set(ros_fuzz.ros_inputs())
    for role, per_cat in rep["sent"].items():
        assert set(per_cat) == set(ros_fuzz.CATEGORIES), role
    assert rep["crashes"] == 0 and rep["restarts"] == 0
    assert rep["checks"]["every_rejection_counted"], (
        rep["must_count_by_reason"],
        rep["bridge_counters"],
    )
    assert (
        rep["bridge_counters"].get("routes", 0) > 0 and rep["bridge_counters"].get("goals", 0) > 0
    )
    assert rep["cmd_vel_hz_before"] >= 3.0 and rep["cmd_vel_ratio"] >= 0.75, rep["cmd_vel_hz"]
