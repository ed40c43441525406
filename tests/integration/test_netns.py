"""Two real hosts, real faults: `ohsn up robot` and `ohsn up workstation` in two network
namespaces joined by a veth pair, over mTLS (issue 11, item 8).

- a 3 s partition (the link set down on both ends): the MPC falls back (Stage I and II
  outputs stale: everyone non-cooperative, the default horizon) within 0.5 s, keeps
  commanding every control period within the robot's limits, and returns to nominal
  within 1 s of the link's return;
- 50 ms added each way (a user-space proxy; this kernel has no netem): the robot keeps
  moving in nominal mode with the freshest estimates (those answering the previous Tracks).

In the default suite (about 40 s; `pytest -s tests/integration/test_netns.py` prints the
figures). Skipped, with the reason, where `ip netns` is missing or not permitted (not
root, or a container without CAP_SYS_ADMIN).
"""

from __future__ import annotations

import itertools
import os
import statistics
import subprocess
import sys
import time

import pytest

from ohsn_common import security
from tests.integration.netns import ROBOT_IP, Hosts, netns_unavailable, read_probe
from tests.integration.secure import Launch, robot_sim_profile
from tests.integration.stack import ROOT

RID = "nsbot"
PORT, TLS_PORT, PROXY_PORT = 7447, 7448, 9448  # a namespace of its own: fixed ports are free
PERIOD_S = 0.25
ROBOT_V_MAX, ROBOT_W_MAX = 1.0, 2.0
STALE = "coop_and_horizon_stale"


@pytest.fixture
def hosts():
    reason = netns_unavailable()
    if reason:
        pytest.skip(reason)
    with Hosts(f"ohsn{os.getpid() % 100000}") as h:
        yield h


def cmds(rows: list[dict], t0: float, t1: float = float("inf")) -> list[dict]:
    return [r for r in rows if r["topic"] == "control/cmd_vel" and t0 <= r["t"] < t1]


def wait_nominal(probe_out, since: float, timeout: float, why) -> float:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        hit = [c for c in cmds(read_probe(probe_out), since) if c["mode"] == "nominal"]
        if hit:
            return hit[0]["t"]
        time.sleep(0.1)
    pytest.fail(f"no nominal command within {timeout:.0f} s\n{why()}")


def check_partition(i: int, hosts, probe_out, logs) -> None:
    """Cut the link for 3 s and restore it: fallback within 0.5 s, conservative while cut,
    nominal again within 1 s."""
    t_cut = hosts.link(up=False)
    time.sleep(3.0)
    t_back = hosts.link(up=True)
    t_nominal = wait_nominal(probe_out, t_back, 5, logs)
    time.sleep(0.5)
    rows = read_probe(probe_out)
    after_cut = cmds(rows, t_cut, t_back)
    t_fallback = next(c["t"] for c in after_cut if c["mode"] != "nominal")
    cut_out = cmds(rows, t_fallback, t_back)
    gaps = [b["t"] - a["t"] for a, b in itertools.pairwise(after_cut)]
    print(f"partition {i}: fallback {t_fallback - t_cut:.3f} s after the cut, nominal "
          f"{t_nominal - t_back:.3f} s after the link's return; {len(cut_out)} commands "
          f"in fallback, longest gap {max(gaps):.3f} s, mean |v| "
          f"{statistics.mean(abs(c['v']) for c in cut_out):.2f} m/s")  # fmt: skip
    assert t_fallback - t_cut <= 0.5
    # Conservative from then on: each service's session expires 200 ms after its last
    # packet (so one stage may go stale a step before the other), and 0.5 s after the
    # cut no off-board estimate is used. (The solver's own "fallback" and an episode
    # boundary's "stopped" may come between.)
    assert "nominal" not in {c["mode"] for c in cut_out}
    modes = [c["mode"] for c in cmds(rows, t_cut + 0.5, t_back)]
    assert set(modes) <= {STALE, "fallback", "stopped"}, modes
    assert modes.count(STALE) >= 0.75 * len(modes), modes
    assert max(gaps) <= PERIOD_S + 0.1  # a command every control period
    assert all(abs(c["v"]) <= ROBOT_V_MAX and abs(c["omega"]) <= ROBOT_W_MAX for c in cut_out)
    assert t_nominal - t_back <= 1.0


def delayed_window(rows: list[dict], t0: float) -> tuple[float, float, float, float]:
    """(share nominal, share on fresh estimates, mean |v|, median tracks -> coop/probs) of the
    commands from t0 on; the estimates before t0 count for freshness."""
    tracks_t = {r["seq"]: r["t"] for r in rows if r["topic"] == "perception/tracks"}
    newest = {"coop/probs": -1, "horizon/h": -1}
    lags, round_trips, window = [], [], []
    for r in rows:
        if r["topic"] in newest:
            newest[r["topic"]] = max(newest[r["topic"]], r["tracks_seq"])
            if r["topic"] == "coop/probs" and r["t"] >= t0 and r["tracks_seq"] in tracks_t:
                round_trips.append(r["t"] - tracks_t[r["tracks_seq"]])
        elif r["topic"] == "control/cmd_vel" and r["t"] >= t0:
            window.append(r)
            lags.append(max(r["tracks_seq"] - s for s in newest.values()))
    nominal = sum(c["mode"] == "nominal" for c in window) / len(window)
    fresh = sum(lag <= 1 for lag in lags) / len(lags)
    speed = statistics.mean(abs(c["v"]) for c in window)
    rtt = statistics.median(round_trips)
    print(f"50 ms each way: {len(window)} commands, {100 * nominal:.1f} % nominal, "
          f"{100 * fresh:.1f} % with the estimates of the previous Tracks (or newer), "
          f"mean |v| {speed:.2f} m/s, tracks -> coop/probs median {1e3 * rtt:.0f} ms")  # fmt: skip
    return nominal, fresh, speed, rtt


def test_partition_and_delay_between_two_hosts(hosts, tmp_path):
    certs = tmp_path / "certs"
    security.init_certs(certs, RID, [ROBOT_IP])
    profile = robot_sim_profile(tmp_path, f"tls/{ROBOT_IP}:{TLS_PORT}")
    probe_out = tmp_path / "probe.jsonl"
    launches: list[Launch] = []
    helpers: list[subprocess.Popen] = []

    def workstation(name: str, endpoint: str) -> Launch:
        ws = Launch(tmp_path, name, ["workstation", "--secure", str(certs), "--robot-id", RID,
                                     "--connect", endpoint, "--fixed-horizon", "6"],
                    prefix=hosts.exec(hosts.ws))  # fmt: skip
        launches.append(ws)
        return ws

    def logs() -> str:
        return "\n".join(x.output() for x in launches) + launches[0].service_logs()

    try:
        robot = Launch(tmp_path, "robot", [str(profile), "--secure", str(certs), "--robot-id", RID,
                                           "--port", str(PORT), "--scenario", "mid", "--forever"],
                       prefix=hosts.exec(hosts.robot))  # fmt: skip
        launches.append(robot)
        deadline = time.monotonic() + 60
        while "started mpc" not in robot.output():
            assert robot.popen.poll() is None and time.monotonic() < deadline, robot.output()
            time.sleep(0.1)
        helpers.append(subprocess.Popen(
            [*hosts.exec(hosts.robot), sys.executable, "-m", "tests.integration.netns", "probe",
             "--port", str(PORT), "--robot-id", RID, "--out", str(probe_out)], cwd=ROOT))  # fmt: skip
        ws = workstation("ws", f"tls/{ROBOT_IP}:{TLS_PORT}")
        wait_nominal(probe_out, time.monotonic(), 90, logs)
        time.sleep(1.0)

        for i in range(2):
            check_partition(i, hosts, probe_out, logs)

        # 50 ms each way: a second workstation through the delaying proxy.
        assert ws.stop() == 130
        helpers.append(subprocess.Popen(
            [*hosts.exec(hosts.ws), sys.executable, "-m", "tests.integration.netns", "proxy",
             "--listen-port", str(PROXY_PORT), "--to", f"{ROBOT_IP}:{TLS_PORT}",
             "--delay-ms", "50"], cwd=ROOT))  # fmt: skip
        time.sleep(0.5)
        workstation("ws-delayed", f"tls/127.0.0.1:{PROXY_PORT}")  # 127.0.0.1 is in robot.pem
        # Steady state: the first second after the delayed link is nominal is its catch-up.
        t0 = wait_nominal(probe_out, time.monotonic(), 90, logs) + 1.0
        time.sleep(9.0)
        rows = read_probe(probe_out)
        nominal, fresh, speed, rtt = delayed_window(rows, t0)
        assert rtt >= 0.1  # the delay is really there, both ways
        assert nominal >= 0.95 and fresh >= 0.95
        assert speed > 0.2
    finally:
        for launch in reversed(launches):
            launch.stop()
        for p in helpers:
            p.terminate()
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
