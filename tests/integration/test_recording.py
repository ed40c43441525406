"""Recording every topic with rerun, repairing a crashed recording, replaying it onto the bus."""

from __future__ import annotations

import signal
import subprocess
import time

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.recording import rerun_cli
from ohsn_common.replay import read_raw
from tests.integration.stack import Stack, wait_alive

STAGES = ["coop_inference", "horizon_policy", "mpc"]


def run_lockstep_episode(stack: Stack, rec, episodes: int = 1):
    stack.start("router")
    stack.start("recorder", "--out", str(rec))
    for name in STAGES:
        stack.start(name, "--lockstep", *(["--fixed", "4"] if name == "horizon_policy" else []))
    probe, _ = stack.bus()
    assert wait_alive(probe, [*STAGES, "recorder"], 60) >= {*STAGES, "recorder"}
    probe.close()
    sim = stack.start("sim_source", "--clock", "lockstep", "--scenario", "high", "--episodes", str(episodes),
                      "--wait-for", ",".join(STAGES))  # fmt: skip
    assert sim.wait(300) == 0, stack.log("sim_source")


def test_recording_has_every_topic_verifies_and_replays(tmp_path):
    rec = tmp_path / "run.rrd"
    stack = Stack(tmp_path)
    try:
        run_lockstep_episode(stack, rec)
        time.sleep(0.5)
        stack.kill("recorder", signal.SIGTERM)
        assert stack.procs["recorder"].wait(5) == 0
    finally:
        stack.close()
    verify = subprocess.run(
        [rerun_cli(), "rrd", "verify", str(rec)], capture_output=True, text=True
    )
    assert verify.returncode == 0, verify.stderr
    printed = subprocess.run(
        [rerun_cli(), "rrd", "print", str(rec)], capture_output=True, text=True
    ).stdout
    for topic in ("perception/tracks", "state/odom", "goal", "coop/probs", "horizon/h", "control/cmd_vel",
                  "mpc/plan", "sim/truth", "sim/episode", "health/mpc"):  # fmt: skip
        assert f"/raw/{topic}" in printed, f"{topic} missing from the recording"
    for view in ("/world/people", "/world/robot", "/world/goal", "/world/mpc/plan", "/plots/horizon",
                 "/plots/solve_ms", "/log/episodes"):  # fmt: skip
        assert view in printed, f"{view} missing"
    rows = read_raw(rec)
    assert not rec.with_name(rec.name + ".open").exists()
    tracks = [r for r in rows if r[1].endswith("/perception/tracks")]
    assert tracks and all(m.decode(p, m.TRACKS) for _, _, p in tracks[:5])
    assert [w for w, _, _ in rows] == sorted(w for w, _, _ in rows)

    # Replay the perception topics into fresh stages at the recorded pace: they drive the MPC
    # again. The stages run in lockstep, so they answer every replayed Tracks message however
    # fast the recording was made (realtime stages would skip to the freshest). Recorded goals
    # have expired (and control topics are left out): an operator gives a fresh one.
    goal = next(m.decode(p, m.GOAL) for _, k, p in rows if k.endswith("/goal"))
    (tmp_path / "replay").mkdir()
    stack = Stack(tmp_path / "replay")
    try:
        stack.start("router")
        stack.start("coop_inference", "--lockstep")
        stack.start("horizon_policy", "--fixed", "4", "--lockstep")
        stack.start("mpc", "--lockstep")
        probe, inbox = stack.bus()
        probe.subscribe([stack.key(tp.CMD_VEL)], inbox)
        assert wait_alive(probe, STAGES, 60) >= set(STAGES)
        refused = subprocess.run(
            [*_ohsn(), "replay", str(rec), "--robot-id", stack.robot_id, "--connect",
             stack.endpoint, "--control"], capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert refused.returncode == 2 and "an MPC is alive" in refused.stderr, refused.stderr
        assert len(refused.stderr.strip().splitlines()) == 1  # one line, no traceback
        probe.publish(tp.GOAL, m.GOAL, {"x": goal["x"], "y": goal["y"], "ttl_s": 600.0})
        out = subprocess.run(
            [*_ohsn(), "replay", str(rec), "--speed", "1", "--robot-id", stack.robot_id,
             "--connect", stack.endpoint],
            capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert out.returncode == 0, out.stderr
        time.sleep(0.5)
        answered = []
        for r in inbox.pop_all():
            c = m.decode(r.payload, m.VELOCITY_CMD)
            assert c.header.source == "mpc", "replay republished a recorded command"
            if c["mode"] != "stopped":
                answered.append(c["tracks_seq"])
        assert len(set(answered)) >= 0.9 * len(tracks), (len(set(answered)), len(tracks))
        probe.close()
    finally:
        stack.close()


def _ohsn():
    import sys

    return [sys.executable, "-m", "ohsn_common.cli"]


def test_crashed_recording_is_repaired_on_next_start(tmp_path):
    rec = tmp_path / "crash.rrd"
    stack = Stack(tmp_path)
    try:
        run_lockstep_episode(stack, rec, episodes=1)
        stack.kill("recorder", signal.SIGKILL)  # no footer, marker left behind
        stack.procs["recorder"].wait(5)
    finally:
        stack.close()
    assert rec.with_name(rec.name + ".open").exists()
    broken = subprocess.run(
        [rerun_cli(), "rrd", "verify", str(rec)], capture_output=True, text=True
    )
    # The next recorder start repairs it (keeps every complete chunk) before recording anew.
    stack = Stack(tmp_path)
    try:
        stack.start("router")
        stack.start("recorder", "--out", str(tmp_path / "next.rrd"))
        deadline = time.monotonic() + 60
        while rec.with_name(rec.name + ".open").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
    finally:
        stack.close()
    assert not rec.with_name(rec.name + ".open").exists()
    fixed = subprocess.run([rerun_cli(), "rrd", "verify", str(rec)], capture_output=True, text=True)
    assert fixed.returncode == 0, (broken.stderr, fixed.stderr)
    rows = read_raw(rec)
    assert any(k.endswith("/perception/tracks") for _, k, _ in rows)


def test_recorder_killed_mid_run_loses_at_most_a_second(tmp_path):
    """kill -9 of the recorder under `ohsn up`: the run goes on, the supervisor restarts it into
    a new segment (the old file untouched), the killed segment is repaired until `rerun rrd
    verify` accepts it, and it holds everything that arrived up to 1 s before the kill."""
    import os

    from ohsn_common.recording import segments
    from tests.integration.stack import Launched

    up = Launched(tmp_path, "lockstep", "reckill", "--forever", "--fixed-horizon", "4")
    try:
        probe, inbox = up.bus()
        probe.subscribe([tp.all_keys(up.robot_id)], inbox)
        seen: list[tuple[int, bytes]] = []  # (arrival wall ns, payload) of every message

        def collect(seconds: float) -> None:
            deadline = time.monotonic() + seconds
            while time.monotonic() < deadline:
                inbox.wait(0.1)
                seen.extend((r.wall_ns, r.payload) for r in inbox.pop_all())

        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not any(b"VelocityCmd" in p for _, p in seen):
            collect(0.5)
        collect(3.0)  # a few seconds of recording
        rec = next((tmp_path / "recordings").glob("*.rrd"))
        os.kill(up.pid("recorder"), signal.SIGKILL)
        t_kill = time.time_ns()
        collect(1.0)
        n_before = len(seen)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and (
            rec.with_name(rec.name + ".open").exists() or len(segments(rec)) < 2
        ):
            collect(0.5)
        collect(2.0)
        assert len(seen) > n_before, "the run stopped when the recorder died"
        assert "restarted recorder" in up.log()
    finally:
        probe.close()
        up.close()
    files = segments(rec)
    assert len(files) == 2 and not rec.with_name(rec.name + ".open").exists(), files
    for f in files:
        verify = subprocess.run(
            [rerun_cli(), "rrd", "verify", str(f)], capture_output=True, text=True
        )
        assert verify.returncode == 0, (f, verify.stderr)
    rows = read_raw(files[0])
    kept = {p for _, _, p in rows}
    t_first = rows[0][0] + 100_000_000  # from when the recorder listened (+0.1 s of slack)
    before = [(w, p) for w, p in seen if t_first < w < t_kill]
    missing = [w for w, p in before if p not in kept]
    lost_s = (t_kill - min(missing)) / 1e9 if missing else 0.0
    print(f"kill -9: {len(before)} messages before the kill, {len(missing)} missing from the "
          f"repaired segment, covering the last {lost_s:.2f} s")  # fmt: skip
    assert lost_s <= 1.0, f"{len(missing)} messages of the last {lost_s:.2f} s are missing"
    after = read_raw(files[1])
    assert after and after[0][0] > t_kill


def test_a_realtime_run_on_a_busy_host_records_every_control_message(tmp_path):
    """`ohsn up local --clock realtime` with both cores kept busy (`ohsn fuzz --load 2`'s load):
    every message of the control path that a bystander heard on the bus is in the recording,
    byte for byte. The recorder may drop other traffic under overload, never these."""
    from ohsn_common.busy import BusyLoad
    from ohsn_common.recording_load import CONTROL_PATH
    from tests.integration.stack import Launched

    with BusyLoad(2):
        up = Launched(tmp_path, "realtime", "recload", "--episodes", "2")
        try:
            probe, inbox = up.bus()
            probe.subscribe([tp.key(up.robot_id, t) for t in CONTROL_PATH], inbox)
            heard: list[tuple[int, str, bytes]] = []
            deadline = time.monotonic() + 240
            while up.proc.poll() is None and time.monotonic() < deadline:
                inbox.wait(0.2)
                heard.extend((r.wall_ns, r.key, r.payload) for r in inbox.pop_all())
            assert up.proc.poll() == 0, up.log()[-3000:]
        finally:
            up.close()
    rec = next((tmp_path / "recordings").glob("*.rrd"))
    rows = read_raw(rec)
    recorded = {(k, p) for _, k, p in rows}
    t_first = rows[0][0] + 100_000_000  # from when the recorder listened (+0.1 s of slack)
    wanted = [(w, k, p) for w, k, p in heard if w > t_first]
    by_topic = {
        t.topic: sum(1 for _, k, _ in wanted if k == tp.key(up.robot_id, t)) for t in CONTROL_PATH
    }
    assert by_topic["control/cmd_vel"] > 20 and by_topic["perception/tracks"] > 20, by_topic
    print(f"control path heard and recorded on a busy host: {by_topic}")
    missing = [(k, w) for w, k, p in wanted if (k, p) not in recorded]
    assert not missing, (
        f"{len(missing)} of {len(wanted)} control-path messages not recorded: {missing[:5]}"
    )
