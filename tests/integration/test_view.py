"""`ohsn view` against a running router: it receives every topic as the recorder does and
writes what it saw (`--rrd`); here without a viewer window (`--no-viewer`)."""

from __future__ import annotations

import json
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
