"""The authenticated off-board link on loopback, with real certificates made in a temp dir.

Who may connect (mTLS: no certificate, a foreign CA's or plain TCP are refused), what each
certificate may do (the deny-by-default ACL of ohsn_common.security), and the split
deployment end to end: `ohsn up robot --secure` + `ohsn up workstation --secure --connect`.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from ohsn_common import messages as m
from ohsn_common import security
from ohsn_common import topics as tp
from ohsn_common.bus import Bus, Inbox, zenoh_config
from ohsn_common.cli import main as ohsn
from ohsn_common.errors import ConfigError
from tests.integration.secure import (
    Launch,
    client_bus,
    onboard_bus,
    robot_sim_profile,
    wait_mode,
)
from tests.integration.stack import ROOT, free_port, wait_alive

RID = "sec"


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    base = tmp_path_factory.mktemp("certs")
    security.init_certs(base / "ours", RID, [])
    security.init_certs(base / "foreign", RID, [])  # same names, another CA
    return base


@pytest.fixture
def router(certs, tmp_path):
    """The robot's router alone: loopback listener for onboard services + mTLS with the ACL."""
    port, tls_port = free_port(), free_port()
    cmd = [sys.executable, "-m", "services.router", "--robot-id", RID, "--zenoh", "router",
           "--listen", f"tcp/127.0.0.1:{port}", "--listen", f"tls/127.0.0.1:{tls_port}",
           "--secure", str(certs / "ours")]  # fmt: skip
    log = open(tmp_path / "router.log", "wb")  # noqa: SIM115 - the child owns it
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    log.close()
    deadline = time.monotonic() + 20
    while "listening on" not in (tmp_path / "router.log").read_text():
        assert p.poll() is None and time.monotonic() < deadline, (
            tmp_path / "router.log"
        ).read_text()
        time.sleep(0.05)
    yield port, f"tls/127.0.0.1:{tls_port}"
    p.send_signal(signal.SIGTERM)
    try:
        p.wait(5)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()


def test_only_certificates_of_our_ca_may_connect(router, certs):
    _, tls = router
    ours, foreign = certs / "ours", certs / "foreign"
    client_bus(tls, RID, ours, "workstation", "ws").close()
    # Each refused client trusts the robot's CA, so the refusal is the robot's, not its own.
    refused = {
        "no certificate": lambda: client_bus(tls, RID, None, "workstation", "x", trust=ours),
        "foreign CA": lambda: client_bus(tls, RID, foreign, "workstation", "x", trust=ours),
        "plain TCP": lambda: client_bus(tls.replace("tls/", "tcp/"), RID, None, "workstation", "x"),
    }
    for what, connect in refused.items():
        with pytest.raises(ConfigError, match="cannot open Zenoh session"):
            connect()
            pytest.fail(f"{what}: connected")


def test_each_certificate_may_do_only_its_part(router, certs):
    port, tls = router
    onboard, inbox = onboard_bus(port, RID)
    onboard.subscribe([tp.all_keys(RID)], inbox)
    seen_alive: set[str] = set()
    onboard.watch_alive(["coop_inference", "mpc"], lambda s, up: up and seen_alive.add(s))
    ws = client_bus(tls, RID, certs / "ours", "workstation", "coop_inference")
    op = client_bus(tls, RID, certs / "ours", "operator", "operator")
    view = client_bus(tls, RID, certs / "ours", "viewer", "viewer")  # receives all, sends none
    # A valid certificate of our CA whose name no ACL subject holds: it connects, does nothing.
    other = client_bus(tls, RID, certs / "ours", "robot", "stranger")
    # A ROS 2 bridge on the robot, in client mode (all through the router), with its own keys.
    bridge = Bus("bridge", RID, zenoh_config("workstation", [f"tcp/127.0.0.1:{port}"], []))
    onboard.subscribe(["robotA/**"], inbox)
    ws_inbox, view_inbox = Inbox(1000), Inbox(1000)
    try:
        view.subscribe([tp.all_keys(RID)], view_inbox)
        view.session.liveliness().declare_token(tp.alive_key(RID, "mpc"))  # denied
        ws.subscribe([tp.key(RID, t) for t in (tp.TRACKS, tp.CMD_VEL, tp.PLAN)], ws_inbox)
        ws.subscribe(["robotA/**"], ws_inbox)
        ws.announce()  # alive/coop_inference: allowed
        ws.session.liveliness().declare_token(tp.alive_key(RID, "mpc"))  # not its name: denied
        time.sleep(1.0)  # declarations travel
        everything = ["perception/tracks", "state/odom", "control/cmd_vel", "goal", "coop/probs",
                      "horizon/h", "mpc/plan", "health/coop_inference", "health/mpc"]  # fmt: skip
        for _ in range(5):  # session.put: sent whether or not the sender knows of a subscriber
            for topic in everything:
                for bus, tag in (
                    (ws, b"from-workstation"),
                    (op, b"from-operator"),
                    (view, b"from-viewer"),
                    (other, b"from-stranger"),
                    (onboard, b"from-onboard"),
                ):
                    bus.session.put(tp.key(RID, topic), tag)
            bridge.session.put("robotA/people", b"from-bridge")
            time.sleep(0.1)
        time.sleep(1.0)
        got: dict[str, set[str]] = {}
        for r in inbox.pop_all():
            if r.payload.startswith(b"from-"):  # not the router's own heartbeats
                got.setdefault(r.payload.decode(), set()).add(r.key.removeprefix(f"ohsn/{RID}/"))
        assert got["from-onboard"] == set(everything)  # the probe hears everything onboard
        assert got["from-workstation"] == {"coop/probs", "horizon/h", "health/coop_inference"}
        assert got["from-operator"] == {"goal"}
        assert "from-stranger" not in got and "from-viewer" not in got  # refused on every put
        assert got["from-bridge"] == {"robotA/people"}
        ws_got = {r.key.removeprefix(f"ohsn/{RID}/") for r in ws_inbox.pop_all()
                  if r.payload in (b"from-onboard", b"from-bridge")}  # fmt: skip
        assert ws_got == {"perception/tracks"}  # it asked for cmd_vel, the plan, robotA/**
        assert seen_alive == {"coop_inference"}
        view_got = {r.key.removeprefix(f"ohsn/{RID}/") for r in view_inbox.pop_all()
                    if r.payload == b"from-onboard"}  # fmt: skip
        assert view_got == set(everything)  # every topic of the robot reaches the viewer
    finally:
        for b in (ws, op, view, other, bridge, onboard):
            b.close()


def test_operator_sends_goals_with_its_certificate(router, certs, capsys):
    port, tls = router
    onboard, inbox = onboard_bus(port, RID)
    onboard.subscribe([tp.key(RID, tp.GOAL)], inbox)
    time.sleep(0.3)
    try:
        args = ["goal", "3.5", "-2", "--robot-id", RID, "--connect", tls, "--rate", "20"]
        assert ohsn([*args, "--secure", str(certs / "ours")]) == 0
        time.sleep(0.5)
        goals = [m.decode(r.payload, m.GOAL) for r in inbox.pop_all()]
        assert goals and all((g["x"], g["y"]) == (3.5, -2.0) for g in goals)
        assert goals[0].header.source == "operator"
        assert goals[0]["ttl_s"] == 300.0  # an operator's goal holds (default --ttl)
        # The workstation's certificate cannot send one; no certificate cannot connect.
        ws = client_bus(tls, RID, certs / "ours", "workstation", "ws")
        for _ in range(5):
            ws.publish(tp.GOAL, m.GOAL, {"x": 9.0, "y": 9.0, "ttl_s": 5.0})
            time.sleep(0.05)
        ws.close()
        assert ohsn(args) == 2  # tls/ without --secure: one line, exit 2
        assert "needs --secure" in capsys.readouterr().err
        time.sleep(0.5)
        assert inbox.pop_all() == []
    finally:
        onboard.close()


def test_robot_and_workstation_over_mtls_end_to_end(certs, tmp_path):
    port, tls_port = free_port(), free_port()
    profile = robot_sim_profile(tmp_path, f"tls/127.0.0.1:{tls_port}")
    ours = str(certs / "ours")
    robot = Launch(tmp_path, "robot", [str(profile), "--secure", ours, "--robot-id", RID,
                                       "--port", str(port), "--scenario", "high", "--forever"])  # fmt: skip
    ws = None
    probe = None
    try:
        deadline = time.monotonic() + 60
        while "started mpc" not in robot.output():
            assert robot.popen.poll() is None and time.monotonic() < deadline, robot.output()
            time.sleep(0.1)
        assert "mTLS off-board endpoint" in robot.output()
        probe, inbox = onboard_bus(port, RID)
        probe.subscribe([tp.key(RID, tp.CMD_VEL), tp.health_key(RID, "*")], inbox)
        ws = Launch(tmp_path, "workstation", ["workstation", "--secure", ours, "--robot-id", RID,
                                              "--connect", f"tls/127.0.0.1:{tls_port}",
                                              "--fixed-horizon", "6"])  # fmt: skip
        stages = ["coop_inference", "horizon_policy"]
        assert wait_alive(probe, stages, 90) >= set(stages), ws.output() + ws.service_logs()
        key = tp.key(RID, tp.CMD_VEL)
        beats: set[str] = set()
        nominal = wait_mode(inbox, key, lambda c: c["mode"] == "nominal", 60, beats)
        assert nominal is not None, robot.service_logs() + ws.service_logs()
        time.sleep(1.0)  # two heartbeat periods
        wait_mode(inbox, key, lambda c: False, 0.1, beats)
        assert {"coop_inference", "horizon_policy"} <= beats  # heartbeats cross the link too
        # A second workstation for the same robot is refused before it starts anything.
        twin = Launch(tmp_path, "twin", ["workstation", "--secure", ours, "--robot-id", RID,
                                         "--connect", f"tls/127.0.0.1:{tls_port}"])  # fmt: skip
        assert twin.popen.wait(30) == 2 and "already running" in twin.output(), twin.output()
        # The workstation goes away: its liveliness tokens vanish across the link, the MPC
        # falls back at once and keeps driving.
        t_stop = time.monotonic()
        assert ws.stop() == 130
        stale = wait_mode(inbox, key, lambda c: c["mode"] == "coop_and_horizon_stale", 10)
        assert stale is not None and stale[0] - t_stop < 5.0
    finally:
        if probe is not None:
            probe.close()
        if ws is not None:
            ws.stop()
        robot.stop()
