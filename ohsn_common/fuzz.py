"""`ohsn fuzz`: hostile traffic of every kind against a running stack, and what it did.

The payloads come from `ohsn_common.hostile` (every key a service subscribes to,
every category, each breaking one rule). `run` starts the local profile in realtime
(or attaches to a robot id on an endpoint), lets it settle, floods every key at
a paced rate, and reports per key what was sent, per service what its heartbeats
counted, restarts (liveliness), resident memory at start and end, and the rate of
genuine commands (answers of the MPC to the simulator's own Tracks) against the
nominal 1 / dt.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ohsn_common import messages as m
from ohsn_common import paths
from ohsn_common import topics as tp
from ohsn_common.busy import BusyLoad
from ohsn_common.errors import OhsnError
from ohsn_common.hostile import CATEGORIES, VALID, Hostile

WARMUP = 1000  # messages per key sent before the baseline (see `run`)
# Whose heartbeats each service watches (services/mpc/core.py PEERS, horizon_policy COOP_PEER).
HEALTH_WATCHERS = {"coop_inference": ("horizon_policy", "mpc"), "horizon_policy": ("mpc",)}
SERVICES = ("router", "sim_source", "coop_inference", "horizon_policy", "mpc", "recorder")
NOMINAL_HZ = 4.0  # 1 / dt of the simulator
DRAIN_S = 60.0  # s the services get to work off their inboxes after the flood


def fuzz_topics() -> list[tuple[str, tp.Topic]]:
    """(topic name, Topic) of every key some service subscribes to."""
    out = [(t.topic, t) for t in tp.TOPICS if t is not tp.HEALTH]
    return out + [(f"health/{svc}", tp.HEALTH) for svc in HEALTH_WATCHERS]


def subscribers(name: str, topic: tp.Topic) -> tuple[str, ...]:
    if topic is tp.HEALTH:
        return (*HEALTH_WATCHERS.get(name.split("/", 1)[1], ()), "recorder")
    return topic.subscribers


@dataclass
class Monitor:
    """What the fuzzer sees of the stack: heartbeats, liveliness, genuine commands."""

    robot_id: str
    beats: dict[str, dict[str, int]] = field(default_factory=dict)
    downs: Counter = field(default_factory=Counter)
    ups: Counter = field(default_factory=Counter)
    alive: set[str] = field(default_factory=set)
    tracks: dict[int, float] = field(default_factory=dict)  # genuine Tracks seq -> t
    cmds: dict[int, tuple[float, float]] = field(default_factory=dict)  # seq -> (t, arrival)

    def on_alive(self, svc: str, up: bool) -> None:
        if up:
            self.ups[svc] += 1
            self.alive.add(svc)
        else:
            self.downs[svc] += 1
            self.alive.discard(svc)

    def ingest(self, items) -> None:
        tracks_key = tp.key(self.robot_id, tp.TRACKS)
        cmd_key = tp.key(self.robot_id, tp.CMD_VEL)
        for r in items:
            try:
                if r.key == tracks_key:
                    msg = m.decode(r.payload, m.TRACKS)
                    if msg.header.source in ("sim_source", "ros2_bridge"):
                        self.tracks[msg.header.seq] = msg["t"]
                elif r.key == cmd_key:  # may arrive before its Tracks: keys do not keep order
                    msg = m.decode(r.payload, m.VELOCITY_CMD)
                    if msg.header.source == "mpc":
                        self.cmds.setdefault(msg["tracks_seq"], (msg["t"], r.t_recv))
                else:
                    msg = m.decode(r.payload, m.HEARTBEAT)
                    if r.key == tp.health_key(self.robot_id, msg["service"]):
                        self.beats[msg["service"]] = dict(msg["counters"])
            except m.DecodeError:
                continue  # our own flood

    @property
    def genuine_cmds(self) -> list[float]:
        """Arrival times of the first answer to each genuine Tracks (same seq and t)."""
        return [t_recv for seq, (t, t_recv) in self.cmds.items() if self.tracks.get(seq) == t]

    def rate(self, t0: float, t1: float) -> float:
        """Genuine commands per second: distinct genuine Tracks answered (a repeated stop for
        the same stale Tracks counts once)."""
        n = sum(1 for t in self.genuine_cmds if t0 <= t < t1)
        return n / max(t1 - t0, 1e-9)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def say(text: str) -> None:
    print(f"[ohsn fuzz] {text}", file=sys.stderr, flush=True)


class OwnStack:
    """`ohsn up local --clock realtime --forever` (or another profile) in a run folder of its own."""

    def __init__(self, robot_id: str, run_dir: Path, profile: str = "local") -> None:
        self.port = _free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.run_dir = run_dir
        run_dir.mkdir(parents=True, exist_ok=True)
        self.log = run_dir / "launcher.log"
        cmd = [sys.executable, "-m", "ohsn_common.cli", "up", profile, "--clock", "realtime",
               "--forever", "--robot-id", robot_id, "--port", str(self.port)]  # fmt: skip
        # The stack's own runs/ and recordings/ go inside this run's folder, whatever OHSN_HOME.
        env = dict(os.environ, OMP_NUM_THREADS="1", **{paths.HOME_ENV: str(run_dir.resolve())})
        with open(self.log, "wb") as fh:
            self.proc = subprocess.Popen(
                cmd, cwd=run_dir, stdout=fh, stderr=subprocess.STDOUT, env=env
            )

    def restarts(self) -> int:
        text = self.log.read_text(errors="replace") if self.log.exists() else ""
        return sum(1 for line in text.splitlines() if "] restarted " in line)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


# Dropped unread, by reason (schemas.COUNTERS): the drops a report lists per service.
DROP_REASONS = ("inbox_dropped_full", "inbox_dropped_budget", "inbox_dropped_control",
                "not_recorded")  # fmt: skip
# What the flood moves; the rest (commands, received, ...) goes on at the stack's own pace.
SETTLING = ("rejected", "out_of_window", "inbox_dropped", "unpaired_tracks", *DROP_REASONS)
DELTA_COUNTERS = ("rejected", "out_of_window", "inbox_dropped", "unpaired_tracks", "step_errors",
                  "nonfinite_outputs", "publish_errors", "recorded", "commands", "stops",
                  "tracks_skipped", "published", "received", "map_rejected", "maps",
                  *DROP_REASONS)  # fmt: skip


def run(opts: dict[str, Any]) -> dict[str, Any]:
    """Flood a stack; the report (see the module docstring)."""
    count, rate = opts["count"], opts["rate"]
    with BusyLoad(opts.get("load") or 0) as load:  # before the stack: no orphan if it fails
        if load.n:
            say(f"{load.n} busy processes beside the stack (--load)")
        return _with_stack(opts, count, rate)


def _with_stack(opts: dict[str, Any], count: int, rate: float) -> dict[str, Any]:
    from ohsn_common.bus import Bus, Inbox, zenoh_config

    own = None
    rid = opts.get("robot_id") or f"fuzz{os.getpid()}"
    if opts.get("connect"):
        endpoint = opts["connect"]
    else:
        run_dir = paths.runs("fuzz", f"{time.strftime('%Y%m%d-%H%M%S')}-{rid}")
        own = OwnStack(rid, run_dir)
        endpoint = own.endpoint
        say(f"started `ohsn up local --clock realtime` as robot {rid} on {endpoint} ({run_dir})")
    try:
        return _run(opts, rid, endpoint, own, count, rate, Bus, Inbox, zenoh_config)
    finally:
        if own is not None:
            own.stop()
            say("stack stopped")


def open_bus(name, rid, endpoint, Bus, zenoh_config, deadline):
    while True:
        try:
            return Bus(name, rid, zenoh_config("local", [endpoint]))
        except OhsnError:
            if time.monotonic() > deadline:
                raise OhsnError(f"no Zenoh router at {endpoint}") from None
            time.sleep(0.5)


def _run(opts, rid, endpoint, own, count, rate, Bus, Inbox, zenoh_config) -> dict[str, Any]:
    deadline = time.monotonic() + opts.get("startup_s", 180.0)
    probe = open_bus("fuzz_monitor", rid, endpoint, Bus, zenoh_config, deadline)
    sender = open_bus("fuzz", rid, endpoint, Bus, zenoh_config, deadline)
    sender.block = True  # every hostile message must arrive: this tests the services, not Zenoh
    mon = Monitor(rid)
    inbox = Inbox(depth=100_000, max_bytes=256 << 20)
    probe.subscribe([tp.key(rid, tp.TRACKS), tp.key(rid, tp.CMD_VEL), tp.key(rid, "health/*")],
                    inbox)  # fmt: skip
    probe.watch_alive(SERVICES, mon.on_alive)
    try:
        expected = set(opts.get("services") or SERVICES)
        while time.monotonic() < deadline and not (
            expected <= mon.alive and mon.genuine_cmds and expected - {"router"} <= set(mon.beats)
        ):
            inbox.wait(0.2)
            mon.ingest(inbox.pop_all())
            if own is not None and own.proc.poll() is not None:
                raise OhsnError(f"the stack exited (see {own.log})")
        if not expected <= mon.alive or not mon.genuine_cmds:
            raise OhsnError(f"the stack did not come up (alive: {sorted(mon.alive)}; commands: "
                            f"{len(mon.genuine_cmds)})")  # fmt: skip
        first_beats = {k: dict(v) for k, v in mon.beats.items()}
        makers = {name: Hostile(t.schema, opts.get("seed", 0) + j)
                  for j, (name, t) in enumerate(fuzz_topics())}  # fmt: skip
        # A short burst first: the first large message on a host maps Zenoh's 16 MiB shared-
        # memory pool and wakes its transport threads, once. RSS growth is measured after it.
        warmup = opts.get("warmup", min(WARMUP, count))
        _flood(sender, rid, makers, range(warmup), rate, mon, inbox)
        settle = opts.get("settle_s", 10.0)
        say(f"stack up; warm-up burst sent; settling {settle:.0f} s")
        t_settle = time.monotonic()
        while time.monotonic() < t_settle + settle:
            inbox.wait(0.2)
            mon.ingest(inbox.pop_all())
        before_hz = mon.rate(t_settle + 2.0, time.monotonic())  # after the burst's tail
        start_beats = {k: dict(v) for k, v in mon.beats.items()}
        downs0, restarts0 = Counter(mon.downs), own.restarts() if own else 0
        t0 = time.monotonic()
        sent = _flood(sender, rid, makers, range(warmup, warmup + count), rate, mon, inbox)
        t1 = time.monotonic()
        drain = drain_stack(mon, inbox, opts.get("drain_s", DRAIN_S))
        if not drain["drained"]:
            say(f"not drained after {drain['waited_s']:.0f} s: backlog {drain['backlog_kb']} KiB")
        window = (downs0, restarts0, t0, t1, before_hz)
        return _report(opts, rid, sent, mon, first_beats, start_beats, window, own) | {
            "drain": drain,
            "load": opts.get("load") or 0,
        }
    finally:
        sender.close()
        probe.close()


def drain_stack(mon: Monitor, inbox, limit_s: float) -> dict[str, Any]:
    """Until every service's inbox is empty (heartbeat `inbox_kb` 0) and its counts of refused
    and dropped messages stayed the same for 1.5 s (three heartbeats): the slowest (the
    recorder) may still be working through its queue when the flood ends. Past `limit_s`, the
    backlog (KiB per service still queued) is reported instead."""
    t0 = time.monotonic()
    last, since = None, t0
    while True:
        inbox.wait(0.2)
        mon.ingest(inbox.pop_all())
        now = time.monotonic()
        backlog = {s: b.get("inbox_kb", 0) for s, b in mon.beats.items() if b.get("inbox_kb")}
        now_counts = {s: {k: v for k, v in b.items() if k in SETTLING}
                      for s, b in mon.beats.items()}  # fmt: skip
        if now_counts != last or backlog:
            last, since = now_counts, now
        elif now - since >= 1.5:
            return {"drained": True, "waited_s": round(now - t0, 1), "backlog_kb": {}}
        if now - t0 >= limit_s:
            return {"drained": False, "waited_s": round(now - t0, 1), "backlog_kb": backlog}


def _flood(sender, rid, makers, indices: range, rate, mon, inbox) -> dict[str, Counter]:
    keys = {name: tp.key(rid, name) for name in makers}
    sent: dict[str, Counter] = {name: Counter() for name in makers}
    total = len(indices) * len(makers)
    t0 = time.monotonic()
    next_note = t0 + 5.0
    for n, i in enumerate(indices):
        cat = CATEGORIES[i % len(CATEGORIES)]
        for name, maker in makers.items():
            sender.put_raw(keys[name], maker.payload(cat, i))
            sent[name][cat] += 1
        done = (n + 1) * len(makers)
        ahead = t0 + done / rate - time.monotonic()
        if ahead > 0:
            time.sleep(ahead)
        if n % 64 == 0:
            mon.ingest(inbox.pop_all())
        now = time.monotonic()
        if now >= next_note:
            next_note = now + 5.0
            rss = " ".join(f"{k[:4]}:{v.get('rss_kb', 0) // 1024}/{v.get('inbox_kb', 0) // 1024}"
                           for k, v in mon.beats.items())  # fmt: skip
            say(f"{done}/{total} sent ({done / (now - t0):.0f} msg/s); genuine cmd_vel "
                 f"{mon.rate(now - 5.0, now):.2f} Hz; down events {sum(mon.downs.values())}; "
                 f"RSS/inbox MB {rss}")  # fmt: skip
    return sent


def _report(opts, rid, sent, mon, first, start, window, own) -> dict[str, Any]:
    downs0, restarts0, t0, t1, before_hz = window
    names = dict(fuzz_topics())
    per_service: dict[str, Any] = {}
    for svc in SERVICES:
        keys = [n for n, t in names.items() if svc in subscribers(n, t)]
        hostile = sum(sum(sent[n].values()) for n in keys)
        invalid = sum(v for n in keys for c, v in sent[n].items() if c not in VALID)
        a, b = start.get(svc, {}), mon.beats.get(svc, {})
        delta = {c: b.get(c, 0) - a.get(c, 0) for c in DELTA_COUNTERS if c in a or c in b}
        # Every message must be accounted for: refused, or (a Map) judged: a well-formed one is
        # taken as the map (`maps`; without an ACL any peer may send one), the rest refused.
        refused = sum(delta.get(c, 0) for c in ("rejected", "out_of_window", "inbox_dropped",
                                                "unpaired_tracks", "map_rejected", "maps"))  # fmt: skip
        dropped = {c: delta[c] for c in DROP_REASONS if delta.get(c)}
        if svc == "recorder":  # it keeps what is well-formed; it must count what is not:
            # as rejected (undecodable) or as dropped unread (by reason: full, budget)
            refused = delta.get("rejected", 0) + delta.get("inbox_dropped_full", 0) + delta.get(
                "inbox_dropped_budget", 0)  # fmt: skip
            hostile_check = invalid
        else:
            hostile_check = hostile
        per_service[svc] = {
            "keys": keys, "hostile_in": hostile, "invalid_in": invalid, "counted": refused,
            "must_count": hostile_check,
            "counters": delta, "dropped": dropped,
            "rss_mb_up": round(first.get(svc, {}).get("rss_kb", 0) / 1024, 1),
            "rss_mb_start": round(a.get("rss_kb", 0) / 1024, 1),
            "rss_mb_end": round(b.get("rss_kb", 0) / 1024, 1),
            "rss_mb_growth": round((b.get("rss_kb", 0) - a.get("rss_kb", 0)) / 1024, 1),
            "down_events": mon.downs[svc] - downs0[svc],
            "uptime_s_end": b.get("uptime_s"),
        }  # fmt: skip
    # Tables hold at most one window of refused-but-not-yet-counted messages (odometry and
    # tracks waiting to pair): 2 x 64 of them may be uncounted at the end.
    slack = 128
    cmd_rate = mon.rate(t0, t1)
    restarts = (own.restarts() - restarts0) if own else None
    crashes = sum(s["down_events"] for s in per_service.values())
    checks = {
        "no_crashes": crashes == 0,
        "no_restarts": (restarts or 0) == 0,
        "every_rejection_counted": all(
            s["counted"] >= s["must_count"] - slack for s in per_service.values() if s["counters"]),
        "cmd_rate_95pct": cmd_rate >= 0.95 * NOMINAL_HZ,
        "rss_within_30mb": all(s["rss_mb_growth"] <= 30 for s in per_service.values()
                               if s["rss_mb_start"]),
    }  # fmt: skip
    return {
        "robot_id": rid, "count_per_key": opts["count"], "rate_target": opts["rate"],
        "flood_s": round(t1 - t0, 2),
        "sent_total": sum(sum(c.values()) for c in sent.values()),
        "rate_achieved": round(sum(sum(c.values()) for c in sent.values()) / max(t1 - t0, 1e-9)),
        "sent": {k: dict(v) for k, v in sent.items()},
        "services": per_service,
        "crashes": crashes, "restarts": restarts,
        "cmd_vel_hz": round(cmd_rate, 3), "cmd_vel_nominal_hz": NOMINAL_HZ,
        "cmd_vel_hz_before": round(before_hz, 3),
        "cmd_vel_ratio": round(cmd_rate / NOMINAL_HZ, 3),
        "checks": checks, "ok": all(checks.values()),
        "run_dir": str(own.run_dir) if own else None,
    }  # fmt: skip


def _reasons(dropped: dict[str, int]) -> str:
    return ", ".join(f"{k.removeprefix('inbox_dropped_')} {v}" for k, v in dropped.items()) or "0"


def format_report(r: dict[str, Any]) -> str:
    lines = [f"ohsn fuzz: {r['count_per_key']} hostile messages on each of {len(r['sent'])} keys "
             f"({r['sent_total']} in {r['flood_s']:.1f} s, {r['rate_achieved']} msg/s)", "",
             "| key | sent |", "|---|---|"]  # fmt: skip
    for k, v in r["sent"].items():
        lines.append(f"| `{k}` | {sum(v.values())} |")
    lines += [
        "",
        "| service | hostile in | counted | rejected | out of window | dropped (by reason) "
        "| step errors | RSS start → end (MB) | down |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for svc, s in r["services"].items():
        c = s["counters"]
        lines.append(f"| {svc} | {s['hostile_in']} | {s['counted']} | {c.get('rejected', 0)} | "
                     f"{c.get('out_of_window', 0)} | {_reasons(s.get('dropped', {}))} | "
                     f"{c.get('step_errors', 0)} | {s['rss_mb_up']} / {s['rss_mb_start']} → {s['rss_mb_end']} "
                     f"({s['rss_mb_growth']:+.1f}) | {s['down_events']} |")  # fmt: skip
    lines += ["", f"genuine cmd_vel: {r['cmd_vel_hz']:.2f} Hz of {r['cmd_vel_nominal_hz']:.0f} Hz "
              f"nominal ({100 * r['cmd_vel_ratio']:.1f} %; {r['cmd_vel_hz_before']:.2f} Hz before "
              f"the flood); crashes {r['crashes']}, restarts "
              f"{r['restarts'] if r['restarts'] is not None else 'n/a (attached)'}"]  # fmt: skip
    d = r.get("drain", {})
    lines.append(f"busy processes beside the stack: {r.get('load', 0)}; drained after the flood: "
                 f"{'yes' if d.get('drained') else 'NO, backlog KiB ' + str(d.get('backlog_kb'))} "
                 f"({d.get('waited_s', 0):.1f} s)")  # fmt: skip
    lines.append(
        "checks: " + ", ".join(f"{k} {'ok' if v else 'FAILED'}" for k, v in r["checks"].items())
    )
    return "\n".join(lines)
