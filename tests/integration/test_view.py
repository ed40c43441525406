"""`ohsn view` against a running router: it receives every topic as the recorder does and
writes what it saw (`--rrd`); here without a viewer window (`--no-viewer`)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.replay import read_raw
from tests.integration.stack import Stack


def test_ohsn_view_receives_every_topic_and_writes_what_it_saw(tmp_path):
    stack = Stack(tmp_path)
    out = tmp_path / "view.rrd"
    try:
        stack.start("router")
        view = subprocess.Popen(
            [sys.executable, "-m", "ohsn_common.cli", "view", "--robot-id", stack.robot_id,
             "--connect", stack.endpoint, "--no-viewer", "--rrd", str(out), "--seconds", "12"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        probe, _ = stack.bus("sim_source")
        time.sleep(5.0)  # the viewer's subscription reaches the router
        sent = []
        for i in range(20):
            t = 0.25 * i
            for topic, schema, body in (
                (tp.TRACKS, m.TRACKS, {"t": t, "ids": np.arange(2), "pos": np.ones((2, 2)) * i,
                                       "vel": np.zeros((2, 2))}),
                (tp.ODOM, m.ODOMETRY, {"t": t, "x": 0.1 * i, "y": 0.0, "theta": 0.0, "v": 0.5,
                                       "omega": 0.0}),
            ):  # fmt: skip
                payload = m.encode(schema, body, i, time.time_ns(), "sim_source")
                probe.put_raw(stack.key(topic), payload)
                sent.append((stack.key(topic), payload))
            time.sleep(0.05)
        stdout, stderr = view.communicate(timeout=60)
    finally:
        stack.close()
    assert view.returncode == 0, stderr
    counts = json.loads(stdout.strip().splitlines()[-1])
    assert counts["rejected"] == 0 and counts["dropped"] == 0, counts
    got = {(key, payload) for _, key, payload in read_raw(out)}
    assert set(sent) <= got, f"{len(set(sent) - got)} of {len(sent)} messages missing"


def test_a_viewer_that_goes_away_stops_the_view_in_one_line_and_keeps_the_file(tmp_path):
    """The operator closes the viewer (here: a rerun relay, killed): `ohsn view` says so in one
    line, exits 0, and what it wrote to --rrd is a valid recording. SIGTERM stops it as cleanly."""
    from ohsn_common.recording import rerun_cli
    from tests.integration.stack import free_port

    stack = Stack(tmp_path)
    port = free_port()
    # A session of its own: `rerun` is a Python wrapper around the viewer's binary; both go.
    relay = subprocess.Popen([rerun_cli(), "--serve-relay", "--port", str(port)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             start_new_session=True)  # fmt: skip
    kill_relay = lambda: os.killpg(relay.pid, signal.SIGKILL) if relay.poll() is None else None  # noqa: E731
    views = {}
    try:
        stack.start("router")
        for name, viewer in (("gone", ["--viewer", f"rerun+http://127.0.0.1:{port}/proxy"]),
                             ("term", ["--no-viewer"])):  # fmt: skip
            views[name] = subprocess.Popen(
                [sys.executable, "-m", "ohsn_common.cli", "view", "--robot-id", stack.robot_id,
                 "--connect", stack.endpoint, "--rrd", str(tmp_path / f"{name}.rrd"), *viewer],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            )  # fmt: skip
        probe, _ = stack.bus("sim_source")
        time.sleep(4.0)
        for i in range(200):
            body = {"t": 0.05 * i, "x": 0.01 * i, "y": 0.0, "theta": 0.0, "v": 0.5, "omega": 0.0}
            probe.put_raw(
                stack.key(tp.ODOM), m.encode(m.ODOMETRY, body, i, time.time_ns(), "sim_source")
            )
            time.sleep(0.02)
            if i == 100:
                kill_relay()
                views["term"].terminate()
        results = {name: v.communicate(timeout=30) for name, v in views.items()}
    finally:
        kill_relay()
        for v in views.values():
            v.kill()
        stack.close()
    for name, (_stdout, stderr) in results.items():
        assert views[name].returncode == 0, (name, stderr)
        assert "Traceback" not in stderr, (name, stderr)
        verify = subprocess.run([rerun_cli(), "rrd", "verify", str(tmp_path / f"{name}.rrd")],
                                capture_output=True, text=True)  # fmt: skip
        assert verify.returncode == 0, (name, verify.stderr)
        assert read_raw(tmp_path / f"{name}.rrd"), f"{name}: nothing recorded"
    assert "the viewer went away" in results["gone"][1]
    assert json.loads(results["gone"][0].strip().splitlines()[-1])["viewer_gone"] == 1
