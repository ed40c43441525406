"""Where a profile's services listen and connect, and what `ohsn up` refuses to do.

- Plain text (no TLS, no access control) only ever runs over loopback: the router
  listens on tcp/127.0.0.1:<port>, and a plain --connect must name a loopback host.
- With --secure DIR the robot's router also listens on the profile's off-board
  endpoint (mTLS, deny-by-default ACL: ohsn_common.security); onboard services
  still use the loopback listener, which nothing off the robot can reach; off-board
  services (the workstation) connect over tls/ with the workstation's certificate.
- `ohsn up` never joins a router it did not start unless told to with --connect; a
  taken port is named; joining on purpose is refused when services of the same names
  already run there under the same robot id.
"""

from __future__ import annotations

import errno
import re
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ohsn_common import security
from ohsn_common.errors import ConfigError, OhsnError

LOOPBACK = "127.0.0.1"
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
ENDPOINT = re.compile(r"^(tcp|tls)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):([0-9]{1,5})$")
TWIN_PROBE_S = 1.0  # how long to listen for liveliness tokens already on a router we join


@dataclass(frozen=True)
class Endpoint:
    proto: str
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.proto}/{self.host}:{self.port}"

    @property
    def loopback(self) -> bool:
        return self.host.strip("[]") in LOOPBACK_HOSTS or self.host.startswith("127.")


def parse_endpoint(text: str, what: str) -> Endpoint:
    m = ENDPOINT.match(text.strip())
    if not m or not 0 < int(m.group(3)) < 65536:
        raise ConfigError(f"{what} {text!r}: expected tcp/HOST:PORT or tls/HOST:PORT")
    return Endpoint(m.group(1), m.group(2), int(m.group(3)))


@dataclass(frozen=True)
class Links:
    start_router: bool
    router_listen: tuple[Endpoint, ...]  # loopback first, then the off-board one (secure)
    onboard: Endpoint | None  # what onboard services connect to
    offboard: Endpoint | None  # what off-board services (the workstation's) connect to
    secure: Path | None

    def banner(self) -> str:
        """The one line that says how this host is linked."""
        if self.secure is None:
            where = self.router_listen[0] if self.start_router else (self.onboard or self.offboard)
            return (
                f"plain text over loopback ({where}): no TLS, no access control; "
                "an off-board link needs --secure DIR"
            )
        if self.start_router:
            return (
                f"mTLS off-board endpoint {self.router_listen[-1]} (deny-by-default ACL, "
                f"certificates in {self.secure}); onboard services on {self.router_listen[0]}"
            )
        return f"mTLS to {self.offboard} with the workstation certificate in {self.secure}"


def plan(
    has_router: bool, has_offboard: bool, profile_offboard: str | None, opts: dict[str, Any]
) -> Links:
    """The endpoints of a launch, or one ConfigError line saying what is wrong."""
    secure = Path(opts["secure"]) if opts.get("secure") else None
    connect = parse_endpoint(opts["connect"], "--connect") if opts.get("connect") else None
    port = int(opts["port"])
    if not 0 < port < 65536:
        raise ConfigError(f"--port {port}: expected 1..65535")
    if connect is not None:
        _check_connect(connect, secure)
        return Links(False, (), connect, connect, secure)
    if not has_router:
        raise ConfigError(
            "this profile starts no router: name the robot's with --connect "
            "(tls/ROBOT:7448 with --secure DIR, or tcp/127.0.0.1:PORT on one host)"
        )
    local = Endpoint("tcp", LOOPBACK, port)
    if secure is None:
        return Links(True, (local,), local, local if has_offboard else None, None)
    spec = opts.get("offboard_listen") or profile_offboard
    if not spec:
        raise ConfigError(
            "--secure: this profile has no off-board endpoint (set offboard_listen in it "
            "or pass --offboard-listen tls/0.0.0.0:7448)"
        )
    listen = parse_endpoint(spec, "off-board endpoint")
    if listen.proto != "tls":
        raise ConfigError(f"off-board endpoint {listen}: must be tls/ (mutual TLS)")
    if listen.port == port:
        raise ConfigError(f"off-board endpoint {listen}: port {port} is the loopback router's")
    security.CertDir(secure).check("robot", opts["robot_id"])
    offboard = None
    if has_offboard:  # a one-host rehearsal: off-board services dial the TLS endpoint locally
        security.CertDir(secure).check("workstation", opts["robot_id"])
        host = LOOPBACK if listen.host in ("0.0.0.0", "[::]") else listen.host
        offboard = Endpoint("tls", host, listen.port)
    return Links(True, (local, listen), local, offboard, secure)


def _check_connect(ep: Endpoint, secure: Path | None) -> None:
    if secure is None and ep.proto == "tls":
        raise ConfigError(f"--connect {ep}: tls/ needs --secure DIR (the certificates)")
    if secure is None and not ep.loopback:
        raise ConfigError(
            f"--connect {ep}: plain text is for loopback only; for another host use "
            "--secure DIR --connect tls/HOST:PORT"
        )
    if secure is not None and ep.proto != "tls":
        raise ConfigError(f"--connect {ep}: with --secure the endpoint must be tls/HOST:PORT")


def check_ports_free(links: Links) -> None:
    """Refuse to start a router whose port is taken (we would otherwise join whatever owns it)."""
    for ep in links.router_listen:
        if not port_free(ep.host, ep.port):
            raise ConfigError(
                f"port {ep.port} is taken: something already listens on {ep.host}:{ep.port} "
                f"(another OHSN stack?). Stop it, choose another port (--port, "
                f"--offboard-listen), or join that router on purpose with --connect {ep}"
            )


def port_free(host: str, port: int) -> bool:
    """False if something listens there; one line if we could not listen there at all."""
    host = host.strip("[]")
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        # SO_REUSEADDR as Zenoh's listener sets it: a closed run's TIME_WAIT does not count.
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                return False
            reason = exc.strerror or str(exc)
            raise ConfigError(f"cannot listen on {host}:{port}: {reason}") from None
    return True


def wait_router(proc, links: Links, timeout: float) -> None:
    """Until our own router listens (its session is open), or one line on why it did not."""
    ep = links.router_listen[0]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not proc.alive():
            raise OhsnError(f"the router could not listen on {ep}: {_last_line(proc.log_path)}")
        if "listening on" in _log(proc.log_path) and not port_free(ep.host, ep.port):
            return
        time.sleep(0.05)
    raise OhsnError(f"the router did not open {ep} within {timeout:.0f} s (see {proc.log_path})")


def check_no_twin(links: Links, robot_id: str, names: list[str]) -> None:
    """Joining a router on purpose: refuse if services of ours already run there as robot_id."""
    from ohsn_common.bus import Bus, zenoh_config

    ep = links.onboard or links.offboard
    settings = None
    if links.secure is not None:
        certs = security.CertDir(links.secure)
        settings = security.zenoh_settings(certs, "workstation", robot_id, listener=False)
    try:
        bus = Bus("launcher", robot_id, zenoh_config("workstation", [str(ep)], [], settings))
    except ConfigError as exc:
        raise ConfigError(f"cannot reach the router at {ep}: {exc}") from None
    alive: set[str] = set()
    try:
        bus.watch_alive(names, lambda svc, up: alive.add(svc) if up else alive.discard(svc))
        time.sleep(TWIN_PROBE_S)
    finally:
        bus.close()
    if alive:
        raise ConfigError(
            f"{', '.join(sorted(alive))} already running at {ep} as robot {robot_id!r}: "
            "choose another --robot-id (or stop that stack)"
        )


def _log(path: Path) -> str:
    return path.read_text(errors="replace") if path.exists() else ""


def _last_line(path: Path) -> str:
    lines = _log(path).strip().splitlines()
    return lines[-1] if lines else f"no output (see {path})"
