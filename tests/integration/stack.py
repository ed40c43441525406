"""Real service processes on loopback for integration tests (fixed free port, multicast off)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.bus import Bus, Inbox, zenoh_config

ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Stack:
    def __init__(self, tmp: Path, robot_id: str = "itest") -> None:
        self.port = free_port()
        self.robot_id = robot_id
        self.tmp = tmp
        self.procs: dict[str, subprocess.Popen] = {}
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.probes: list[Bus] = []  # the tests' own sessions, closed with the stack

    def start(self, name: str, *args: str) -> subprocess.Popen:
        cmd = [sys.executable, "-m", f"services.{name}", "--robot-id", self.robot_id]
        if name == "router":
            cmd += ["--zenoh", "router", "--listen", self.endpoint]
        else:
            cmd += ["--zenoh", "local", "--connect", self.endpoint]
        cmd += list(args)
        log = open(self.tmp / f"{name}.log", "ab")  # noqa: SIM115 - the child owns it
        env = dict(os.environ, OMP_NUM_THREADS="1")
        p = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, env=env)
        log.close()
        self.procs[name] = p
        if name == "router":
            deadline = time.monotonic() + 15
            while time.monotonic() < deadline:
                try:
                    socket.create_connection(("127.0.0.1", self.port), 0.2).close()
                    break
                except OSError:
                    time.sleep(0.05)
        return p

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text(errors="replace")

    def kill(self, name: str, sig: int = signal.SIGKILL) -> float:
        self.procs[name].send_signal(sig)
        return time.monotonic()

    def bus(self, name: str = "itest_probe") -> tuple[Bus, Inbox]:
        bus = Bus(name, self.robot_id, zenoh_config("local", [self.endpoint]))
        self.probes.append(bus)
        return bus, Inbox(depth=100_000)

    def key(self, topic) -> str:
        return tp.key(self.robot_id, topic)

    def close(self) -> None:
        for bus in self.probes:  # also when the test failed before closing its own
            bus.close()
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 5
        for p in self.procs.values():
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def wait_alive(bus: Bus, services: list[str], timeout: float) -> set[str]:
    alive: set[str] = set()
    bus.watch_alive(services, lambda s, up: alive.add(s) if up else alive.discard(s))
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not set(services) <= alive:
        time.sleep(0.05)
    return alive


def decode_all(inbox: Inbox, key: str, schema: m.Schema) -> list[tuple[float, m.Message]]:
    out = []
    for r in inbox.pop_all():
        if r.key == key:
            out.append((r.t_recv, m.decode(r.payload, schema)))
    return out


class Launched:
    """`ohsn up local` (or another `profile`) as a user runs it (supervisor, restarts,
    recorder), in a folder of its own."""

    def __init__(
        self, tmp: Path, clock: str, robot_id: str = "itest", *extra: str, profile: str = "local"
    ) -> None:
        self.tmp = tmp
        self.port = free_port()
        self.robot_id = robot_id
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.log_path = tmp / "launcher.log"
        self.probes: list[Bus] = []  # the tests' own sessions, closed with the stack
        cmd = [sys.executable, "-m", "ohsn_common.cli", "up", profile, "--clock", clock,
               "--robot-id", robot_id, "--port", str(self.port), *extra]  # fmt: skip
        env = dict(os.environ, OMP_NUM_THREADS="1")
        with open(self.log_path, "wb") as fh:
            self.proc = subprocess.Popen(cmd, cwd=tmp, stdout=fh, stderr=subprocess.STDOUT, env=env)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def pid(self, service: str) -> int:
        """The pid of the newest process of `service` (from the supervisor's log lines)."""
        pids = [int(line.split("(pid ")[1].split(")")[0].split(",")[0])
                for line in self.log().splitlines()
                if (f"] started {service} (" in line or f"] restarted {service} (" in line)]  # fmt: skip
        return pids[-1]

    def bus(self, name: str = "itest_probe") -> tuple[Bus, Inbox]:
        deadline = time.monotonic() + 30
        while True:
            try:
                bus = Bus(name, self.robot_id, zenoh_config("local", [self.endpoint]))
                self.probes.append(bus)
                return bus, Inbox(depth=100_000, max_bytes=512 << 20)
            except Exception:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.3)

    def run_dir(self) -> Path:
        return next((self.tmp / "runs" / "up").iterdir())

    def close(self) -> None:
        for bus in self.probes:  # also when the test failed before closing its own
            bus.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for line in self.log().splitlines():  # a supervisor that died must not leave orphans
            if "(pid " in line:
                pid = int(line.split("(pid ")[1].split(")")[0].split(",")[0])
                try:
                    cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
                except OSError:
                    continue
                if b"services." in cmdline and self.robot_id.encode() in cmdline:
                    os.kill(pid, signal.SIGKILL)
