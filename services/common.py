"""What every service shares: its flags, logging, the bus, SIGTERM handling, heartbeats, decoding."""

from __future__ import annotations

import argparse
import logging
import math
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
from ohsn_common.launch.cpus import parse_cpu_flag, pin_self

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
    p.add_argument(
        "--cpus",
        type=parse_cpu_flag,
        metavar="LIST",
        help="run on these CPUs only, e.g. 0 or 0,2 (Linux; `ohsn up` sets it from the profile)",
    )
    p.add_argument("--log-level", default="INFO")
    return p


def rss_kb() -> int:
    """Resident memory of this process (Linux; 0 elsewhere)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") // 1024
    except (OSError, ValueError, IndexError):
        return 0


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
    """A service's plumbing; the service's main owns the loop and the core.

    Nothing a peer sends may stop a service: decoding rejects and counts, a step that raises
    is logged (rate-limited), counted and answered by the caller's safe output, and an output
    that fails its own validation is counted instead of sent (`publish`).
    """

    def __init__(
        self,
        name: str,
        args: argparse.Namespace,
        inbox_depth: int = 256,
        inbox_bytes: int = 16 << 20,
        priority: Callable[[str], int] | None = None,
    ) -> None:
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
        self.inbox = Inbox(inbox_depth, max_bytes=inbox_bytes, priority=priority)
        conf = zenoh_config(args.zenoh, args.connect, args.listen, secure_settings(name, args))
        self.bus = Bus(name, args.robot_id, conf)
        self.robot_id = args.robot_id
        self._next_beat = 0.0
        self._started = time.monotonic()
        self._warned: dict[str, tuple[float, int]] = {}  # kind -> (last logged, suppressed since)
        self.state = "starting"

    def clock(self) -> float:
        """Monotonic seconds: the time every loop and pairing rule judges by (tests fake it)."""
        return time.monotonic()

    def count(self, name: str, n: int = 1) -> None:
        """Add to a heartbeat counter; every name is documented in messages.COUNTERS."""
        self.counters[name] += n

    def warn(self, kind: str, text: str, *args: Any, exc_info: bool = False) -> None:
        """A warning at most once a second per kind: a flood of bad input must not flood the log."""
        now = time.monotonic()
        last, suppressed = self._warned.get(kind, (-math.inf, 0))
        if now - last < 1.0:
            self._warned[kind] = (last, suppressed + 1)
            return
        self._warned[kind] = (now, 0)
        more = f" (and {suppressed} more like it in the last second)" if suppressed else ""
        self.log.warning(text + more, *args, exc_info=exc_info)

    def decode(self, r: Received, schema: m.Schema) -> m.Message | None:
        try:
            msg = m.decode(r.payload, schema)
        except m.DecodeError as exc:
            self.count("rejected")
            self.warn("rejected", "rejected a message on %s: %s", r.key, exc)
            return None
        self.count("received")
        return msg

    def step_failed(self, what: str, exc: BaseException) -> None:
        """An input made a step raise: count it, say where (rate-limited); the caller answers safely."""
        self.count("step_errors")
        self.warn(f"step:{what}", "%s failed (%s: %s); answered safely", what,
                  type(exc).__name__, str(exc)[:200], exc_info=True)  # fmt: skip

    def publish(
        self, topic, schema: m.Schema, body: dict[str, Any], safe: dict[str, Any] | None = None
    ) -> int | None:
        """Publish `body`; if it fails validation, count it and publish `safe` instead (if any).
        Returns the seq used, or None when nothing went out."""
        for attempt in (body, safe):
            if attempt is None:
                break
            try:
                return self.bus.publish(topic, schema, attempt)
            except (ValueError, TypeError, OverflowError) as exc:  # DecodeError is a ValueError
                self.count("publish_errors")
                self.warn(f"publish:{schema.name}", "refused to publish an invalid %s: %s",
                          schema.id, str(exc)[:200])  # fmt: skip
        return None

    def beat(self, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        if now >= self._next_beat:
            self._next_beat = now + HEARTBEAT_PERIOD_S
            counters = dict(self.counters) | {
                "rejected": self.counters["rejected"] + self.inbox.oversize,
                "inbox_dropped": self.inbox.dropped,
                "inbox_dropped_full": self.inbox.drops["full"],
                "inbox_dropped_budget": self.inbox.drops["budget"],
                "inbox_kb": self.inbox.queued_bytes // 1024,
                "rss_kb": rss_kb(),
                "uptime_s": int(min(now, time.monotonic()) - self._started),
            }
            body = {"service": self.name, "state": self.state, "counters": counters}
            self.publish(f"health/{self.name}", m.HEARTBEAT, body)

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
        pin_self(args.cpus)  # before Zenoh or torch start threads: they inherit it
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
