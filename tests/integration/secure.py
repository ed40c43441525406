"""The split deployment for integration tests: real certificates, `ohsn up` processes, probes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from ohsn_common import messages as m
from ohsn_common import security
from ohsn_common.bus import Bus, Inbox, zenoh_config

ROBOT_SIM_PROFILE = """# the robot profile with the simulator as its source
zenoh = "robot"
clock = "realtime"
offboard_listen = "{offboard}"
[[service]]
name = "router"
[[service]]
name = "sim_source"
main = true
[[service]]
name = "mpc"
"""


def robot_sim_profile(tmp: Path, offboard: str) -> Path:
    path = tmp / "robot-sim.toml"
    path.write_text(ROBOT_SIM_PROFILE.format(offboard=offboard))
    return path


def onboard_bus(port: int, robot_id: str, name: str = "probe") -> tuple[Bus, Inbox]:
    """A peer on the robot, over the router's loopback listener (the ACL's onboard subject)."""
    bus = Bus(name, robot_id, zenoh_config("local", [f"tcp/127.0.0.1:{port}"]))
    return bus, Inbox(depth=10_000)


def client_bus(
    endpoint: str,
    robot_id: str,
    certs: Path | None,
    role: str,
    name: str,
    trust: Path | None = None,
) -> Bus:
    """An off-board client presenting `role`'s certificate from `certs` (None: none at all)
    and trusting the CA in `trust` (default: the one in `certs`)."""
    tls: dict = {}
    if certs is not None:
        tls = security.tls_settings(security.CertDir(certs), role, listener=False)
    if trust is not None:
        tls["root_ca_certificate"] = str(security.CertDir(trust).ca)
    settings = {"transport/link/tls": tls} if tls else None
    return Bus(name, robot_id, zenoh_config("workstation", [endpoint], [], settings))


class Launch:
    """One `ohsn up ...` process (optionally inside `ip netns exec NS`), stopped cleanly."""

    def __init__(self, cwd: Path, name: str, args: list[str], prefix: tuple[str, ...] = ()):
        self.cwd, self.name = cwd, name
        self.log_path = cwd / f"launch-{name}.log"
        cmd = [*prefix, sys.executable, "-m", "ohsn_common.cli", "up", *args]
        env = dict(os.environ, OMP_NUM_THREADS="1")
        with open(self.log_path, "ab") as log:
            self.popen = subprocess.Popen(
                cmd, cwd=cwd, stdout=log, stderr=subprocess.STDOUT, env=env
            )

    def output(self) -> str:
        return self.log_path.read_text(errors="replace")

    def service_logs(self) -> str:
        return "\n".join(f"== {p}\n{p.read_text(errors='replace')[-3000:]}"
                         for p in sorted(self.cwd.glob("runs/up/*/*.log")))  # fmt: skip

    def stop(self, timeout: float = 15.0) -> int | None:
        """SIGTERM: the launcher stops its services (they run in sessions of their own)."""
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.popen.wait()
            return None


def wait_mode(
    inbox: Inbox, key: str, want, timeout: float, beats: set[str] | None = None
) -> tuple[float, dict] | None:
    """The arrival time and body of the first VelocityCmd on `key` for which want(cmd); the
    services whose heartbeats came meanwhile are added to `beats`."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        inbox.wait(0.05)
        for r in inbox.pop_all():
            if "/health/" in r.key and beats is not None:
                beats.add(m.decode(r.payload, m.HEARTBEAT)["service"])
            elif r.key == key:
                cmd = m.decode(r.payload, m.VELOCITY_CMD)
                if want(cmd):
                    return r.t_recv, cmd
    return None
