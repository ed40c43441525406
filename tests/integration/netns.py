"""Two hosts on one machine: network namespaces joined by a veth pair, a delaying TCP proxy
and a probe that records what the robot's bus carries.

`Hosts` makes namespaces `<prefix>-r` (the robot, ROBOT_IP) and `<prefix>-w` (the
workstation, WS_IP) and removes them, even after a failure. This kernel has no netem, so
added delay comes from `python -m tests.integration.netns proxy` (each chunk held for the
delay in each direction) and a partition from setting the link down on both ends.
`python -m tests.integration.netns probe` runs inside the robot's namespace (it reaches the
router's loopback listener, as the onboard services do) and writes one JSON line per
message: CLOCK_MONOTONIC is shared by all namespaces, so its times compare with the test's.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

ROBOT_IP, WS_IP = "10.77.0.1", "10.77.0.2"


def run(*cmd: str) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, check=False)


def netns_unavailable() -> str | None:
    """Why namespaces cannot be made here (a reason to skip), or None."""
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2) on this machine"
    name = f"ohsn-probe-{os.getpid()}"
    r = run("ip", "netns", "add", name)
    if r.returncode != 0:
        return f"ip netns add not permitted: {(r.stderr or r.stdout).strip()[:120]}"
    run("ip", "netns", "del", name)
    return None


class Hosts:
    """Robot and workstation namespaces with a veth link; `with Hosts(...) as h:`."""

    def __init__(self, prefix: str) -> None:
        self.robot, self.ws = f"{prefix}-r", f"{prefix}-w"
        tag = prefix[-6:]
        self.robot_if, self.ws_if = f"vr{tag}", f"vw{tag}"  # interface names: <= 15 chars

    def exec(self, ns: str) -> tuple[str, ...]:
        return ("ip", "netns", "exec", ns)

    def _ok(self, *cmd: str) -> None:
        r = run(*cmd)
        if r.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)}: {r.stderr.strip()}")

    def __enter__(self) -> Hosts:
        try:
            for ns in (self.robot, self.ws):
                self._ok("ip", "netns", "add", ns)
                self._ok(*self.exec(ns), "ip", "link", "set", "lo", "up")
            self._ok("ip", "link", "add", self.robot_if, "netns", self.robot, "type", "veth",
                     "peer", "name", self.ws_if, "netns", self.ws)  # fmt: skip
            for ns, dev, ip in (
                (self.robot, self.robot_if, ROBOT_IP),
                (self.ws, self.ws_if, WS_IP),
            ):
                self._ok(*self.exec(ns), "ip", "addr", "add", f"{ip}/24", "dev", dev)
                self._ok(*self.exec(ns), "ip", "link", "set", dev, "up")
        except Exception:
            self.__exit__()
            raise
        return self

    def link(self, up: bool) -> float:
        """Both ends down (a cut cable) or up; the monotonic time it took effect."""
        state = "up" if up else "down"
        for ns, dev in ((self.robot, self.robot_if), (self.ws, self.ws_if)):
            self._ok(*self.exec(ns), "ip", "link", "set", dev, state)
        if up:  # routes come back with the carrier: wait for it, then time the return
            deadline = time.monotonic() + 5
            while (
                "LOWER_UP" not in run(*self.exec(self.ws), "ip", "link", "show", self.ws_if).stdout
            ):
                if time.monotonic() > deadline:
                    raise RuntimeError("veth link did not come back up")
                time.sleep(0.01)
        return time.monotonic()

    def __exit__(self, *_exc) -> None:
        for ns in (self.robot, self.ws):  # deleting a namespace deletes its veth end too
            pids = run("ip", "netns", "pids", ns).stdout.split()
            for pid in pids:  # only processes inside our own namespaces
                with contextlib.suppress(ProcessLookupError, ValueError):
                    os.kill(int(pid), signal.SIGKILL)
            run("ip", "netns", "del", ns)


# -- the probe ------------------------------------------------------------------------------


def probe(port: int, robot_id: str, out: Path) -> None:
    from ohsn_common import messages as m
    from ohsn_common import topics as tp
    from ohsn_common.bus import Bus, Inbox, zenoh_config

    bus = Bus("netprobe", robot_id, zenoh_config("local", [f"tcp/127.0.0.1:{port}"]))
    inbox = Inbox(depth=10_000)
    keys = {
        tp.key(robot_id, t): t for t in (tp.CMD_VEL, tp.COOP, tp.HORIZON, tp.TRACKS, tp.EPISODE)
    }
    bus.subscribe(keys, inbox)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    with open(out, "w") as fh:
        while not stop:
            inbox.wait(0.05)
            for r in inbox.pop_all():
                topic = keys[r.key]
                msg = m.decode(r.payload, topic.schema)
                row = {"t": r.t_recv, "topic": topic.topic, "seq": msg.header.seq}
                if topic is tp.CMD_VEL:
                    row |= {"mode": msg["mode"], "v": msg["v"], "omega": msg["omega"],
                            "tracks_seq": msg["tracks_seq"]}  # fmt: skip
                elif topic in (tp.COOP, tp.HORIZON):
                    row["tracks_seq"] = msg["tracks_seq"]
                elif topic is tp.EPISODE:
                    row |= {"event": msg["event"], "outcome": msg["outcome"]}
                fh.write(json.dumps(row) + "\n")
            fh.flush()
    bus.close()


def read_probe(path: Path) -> list[dict]:
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:  # a line being written
            break
    return rows


# -- the delaying proxy ---------------------------------------------------------------------


async def _pump(reader, writer, delay: float) -> None:
    """Forward chunks in order, each `delay` seconds after it arrived (a longer wire)."""
    queue: asyncio.Queue = asyncio.Queue()

    async def send() -> None:
        while True:
            due, data = await queue.get()
            if data is None:
                break
            await asyncio.sleep(max(0.0, due - time.monotonic()))
            writer.write(data)
            await writer.drain()
        writer.close()

    sender = asyncio.create_task(send())
    try:
        while data := await reader.read(65536):
            queue.put_nowait((time.monotonic() + delay, data))
    except ConnectionError:
        pass
    queue.put_nowait((0.0, None))
    with contextlib.suppress(ConnectionError):
        await sender


async def _proxy(listen_port: int, host: str, port: int, delay: float) -> None:
    async def handle(c_reader, c_writer) -> None:
        try:
            u_reader, u_writer = await asyncio.wait_for(asyncio.open_connection(host, port), 1.0)
        except (OSError, TimeoutError):
            c_writer.close()
            return
        await asyncio.gather(_pump(c_reader, u_writer, delay), _pump(u_reader, c_writer, delay))

    server = await asyncio.start_server(handle, "127.0.0.1", listen_port)
    async with server:
        await server.serve_forever()


def main() -> None:
    p = argparse.ArgumentParser(prog="python -m tests.integration.netns")
    sub = p.add_subparsers(dest="what", required=True)
    pr = sub.add_parser("probe")
    pr.add_argument("--port", type=int, required=True)
    pr.add_argument("--robot-id", required=True)
    pr.add_argument("--out", type=Path, required=True)
    px = sub.add_parser("proxy")
    px.add_argument("--listen-port", type=int, required=True)
    px.add_argument("--to", required=True, help="HOST:PORT")
    px.add_argument("--delay-ms", type=float, required=True, help="added each way")
    a = p.parse_args()
    if a.what == "probe":
        probe(a.port, a.robot_id, a.out)
    else:
        host, port = a.to.rsplit(":", 1)
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
        asyncio.run(_proxy(a.listen_port, host, int(port), a.delay_ms / 1000))


if __name__ == "__main__":
    main()
