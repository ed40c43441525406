"""What every service shares: its flags, logging, the bus, SIGTERM handling, heartbeats, decoding."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time
import traceback
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ohsn_common import messages as m
from ohsn_common import security
from ohsn_common.bus import Bus, Inbox, Received, zenoh_config
from ohsn_common.errors import OhsnError

HEARTBEAT_PERIOD_S = 0.5


def add_common_args(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument(
        "--robot-id", default="robot1", help="namespace of every key: ohsn/<robot-id>/..."
    )
    p.add_argument(
        "--zenoh", default="local", help="deploy/zenoh/<name>.json5 or a path to a Zenoh config"
    )
    p.add_argument("--connect", action="append", help="Zenoh endpoint to connect to (repeatable)")
    p.add_argument("--listen", action="append", help="Zenoh endpoint to listen on (repeatable)")
    p.add_argument(
        "--secure",
        type=Path,
        metavar="DIR",
        help="mutual TLS with the certificates of `ohsn certs init DIR` (the router: + the ACL)",
    )
    p.add_argument("--log-level", default="INFO")
    return p


def secure_settings(name: str, args: argparse.Namespace) -> dict[str, Any] | None:
    """With --secure: the router listens with the robot's certificate and enforces the ACL;
    any other service is an off-board client with the workstation's certificate."""
    if args.secure is None:
        return None
    role = "robot" if name == "router" else "workstation"
    return security.zenoh_settings(
        security.CertDir(args.secure), role, args.robot_id, listener=name == "router"
    )


class Runtime:
    """A service's plumbing; the service's main owns the loop and the core."""

    def __init__(self, name: str, args: argparse.Namespace, inbox_depth: int = 64) -> None:
        logging.basicConfig(
            level=getattr(logging, str(args.log_level).upper(), logging.INFO),
            format=f"%(asctime)s {name} %(levelname)s %(message)s",
            stream=sys.stderr,
        )
        self.log = logging.getLogger(name)
        self.name = name
        self.stop = threading.Event()
        signal.signal(signal.SIGTERM, lambda *_: self.stop.set())
        signal.signal(signal.SIGINT, lambda *_: self.stop.set())
        self.counters: Counter[str] = Counter()
        self.inbox = Inbox(inbox_depth)
        conf = zenoh_config(args.zenoh, args.connect, args.listen, secure_settings(name, args))
        self.bus = Bus(name, args.robot_id, conf)
        self.robot_id = args.robot_id
        self._next_beat = 0.0
        self.state = "starting"

    def decode(self, r: Received, schema: m.Schema) -> m.Message | None:
        try:
            msg = m.decode(r.payload, schema)
        except m.DecodeError as exc:
            self.counters["rejected"] += 1
            if self.counters["rejected"] <= 5 or self.counters["rejected"] % 1000 == 0:
                self.log.warning(
                    "rejected message #%d on %s: %s", self.counters["rejected"], r.key, exc
                )
            return None
        self.counters["received"] += 1
        return msg

    def beat(self, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        if now >= self._next_beat:
            self._next_beat = now + HEARTBEAT_PERIOD_S
            counters = dict(self.counters) | {"inbox_dropped": self.inbox.dropped}
            self.bus.heartbeat(self.state, counters)

    def close(self) -> None:
        self.state = "stopping"
        try:
            self.beat(now=float("inf"))
        finally:
            self.bus.close()


def run_main(
    name: str, parser: argparse.ArgumentParser, main: Callable[[argparse.Namespace], Any]
) -> None:
    """`python -m services.<name>`: parse flags, run, turn user mistakes into one clear line."""
    args = parser.parse_args()
    try:
        code = main(args)
    except OhsnError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr, flush=True)
        os._exit(2)
    except KeyboardInterrupt:
        code = 0
    except Exception:
        # A bug, not a user mistake: say where, then really exit (Zenoh's threads would keep a
        # dead service's process alive) so that the supervisor restarts it.
        traceback.print_exc()
        sys.stderr.flush()
        os._exit(1)
    sys.stdout.flush()
    os._exit(int(code or 0))
