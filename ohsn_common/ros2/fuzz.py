"""`ohsn fuzz --ros2`: hostile ROS 2 samples at the bridge of a stack that drives a ROS robot.

The stack is `ohsn up` of the local profile with the ROS 2 bridge in the simulator's place, on
rmw_zenoh (Jazzy's keys and attachments) with a TwistStamped out. A stand-in robot publishes
what a ROS robot would, in real time at 4 Hz, with rmw_zenoh's attachment: odometry (standing
at the origin), two people (`people_msgs/People`), a goal 5 m ahead on `/goal_pose` and a Nav2
path to it on `/plan`; the MPC answers with commands and the bridge writes them as
TwistStamped on `cmd_vel`. Meanwhile every input topic is flooded with samples that each break
one rule of the wire (`CATEGORIES`): the bridge must count each one as refused, by its reason,
never crash, and keep the commands coming (`ohsn fuzz`'s checks: a moving command at >= 95 %
of 4 Hz, RSS within +30 MB).

The stand-in robot uses our own CDR and attachment code (rosbags, `ros2/wire.py`): this
measures the bridge under load, the interop tests (tests/integration/test_ros2_*) check the
wire against code we did not write.
"""

from __future__ import annotations

import os
import threading
import time
from collections import Counter
from typing import Any

import numpy as np

from ohsn_common import paths
from ohsn_common import topics as tp
from ohsn_common.bus import Bus, Inbox, zenoh_config
from ohsn_common.errors import OhsnError
from ohsn_common.fuzz import Monitor, OwnStack, drain_stack, open_bus, say
from ohsn_common.ros2 import types, wire
from ohsn_common.ros2.config import Ros2Config

NS = "robotA"
CFG = Ros2Config(transport="rmw_zenoh", distro="jazzy", namespace=NS, cmd_type="TwistStamped")
CATEGORIES = ("no_attachment", "bad_attachment", "wrong_hash", "garbage", "truncated",
              "wrong_frame")  # fmt: skip
REASON = {"no_attachment": "bad_attachment", "bad_attachment": "bad_attachment",
          "wrong_hash": "wrong_type", "garbage": "bad_cdr", "truncated": "bad_cdr",
          "wrong_frame": "wrong_frame"}  # fmt: skip
GOAL = (5.0, 0.0)
NOMINAL_HZ = 4.0
PROFILE = """# written by `ohsn fuzz --ros2`: the local profile, the ROS 2 bridge as the source
zenoh = "local"
clock = "realtime"

[ros2]
transport = "rmw_zenoh"
distro = "jazzy"
namespace = "{ns}"
cmd_type = "TwistStamped"

[[service]]
name = "router"

[[service]]
name = "recorder"

[[service]]
name = "coop_inference"

[[service]]
name = "horizon_policy"

[[service]]
name = "mpc"
cpus = [0]

[[service]]
name = "ros2_bridge"
cpus = [0]
main = true
"""


class RosMessages:
    """CDR of what the robot sends, at time t (s), in a frame: our typestore's types."""

    def __init__(self) -> None:
        self.ts = types.typestore(CFG.distro)
        self.T = self.ts.types

    def _header(self, t: float, frame: str):
        T = self.T
        stamp = T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int((t % 1) * 1e9))
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def _pose(self, x: float, y: float):
        T = self.T
        q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
        return T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0), orientation=q
        )

    def odom(self, t: float, frame: str = "odom") -> bytes:
        T = self.T
        vec = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        msg = T[types.ODOM](
            header=self._header(t, frame), child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=self._pose(0, 0), covariance=np.zeros(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=vec, angular=vec), covariance=np.zeros(36)),
        )  # fmt: skip
        return bytes(self.ts.serialize_cdr(msg, types.ODOM))

    def people(self, t: float, frame: str = "odom") -> bytes:
        T = self.T
        P, pt = T["people_msgs/msg/Person"], T["geometry_msgs/msg/Point"]
        out = [P(name=f"p{i}", position=pt(x=x, y=y, z=0.0), velocity=pt(x=0.0, y=-0.5, z=0.0),
                 reliability=1.0, tagnames=[], tags=[])
               for i, (x, y) in enumerate(((3.0, 3.0), (4.0, -3.0)))]  # fmt: skip
        msg = T["people_msgs/msg/People"](header=self._header(t, frame), people=out)
        return bytes(self.ts.serialize_cdr(msg, "people_msgs/msg/People"))

    def goal(self, t: float, frame: str = "odom") -> bytes:
        msg = self.T[types.GOAL](header=self._header(t, frame), pose=self._pose(*GOAL))
        return bytes(self.ts.serialize_cdr(msg, types.GOAL))

    def path(self, t: float, frame: str = "odom") -> bytes:
        T = self.T
        head = self._header(t, frame)
        poses = [T["geometry_msgs/msg/PoseStamped"](header=head, pose=self._pose(x, 0.0))
                 for x in np.linspace(0.0, GOAL[0], 101)]  # fmt: skip
        return bytes(self.ts.serialize_cdr(T[types.PATH](header=head, poses=poses), types.PATH))


def ros_inputs() -> dict[str, tuple[str, str]]:
    """role -> (fully qualified topic, ROS type) of each input the bridge reads (the map has
    its own, rate-limited intake and is left out)."""
    return {"odom": (CFG.fq(CFG.odom_topic), types.ODOM),
            "people": (CFG.fq(CFG.people_topic), CFG.people_type),
            "goal": (CFG.fq(CFG.goal_topic), types.GOAL),
            "path": (CFG.fq(CFG.path_topic), types.PATH)}  # fmt: skip


def key_of(fq: str, ros_type: str, hash_: str | None = None) -> str:
    return wire.data_key(
        CFG.domain_id, fq, ros_type, hash_ or types.type_hash(ros_type, CFG.distro)
    )


class HostileRos:
    """The sample of category `cat` for input `role`: (key, payload, attachment)."""

    def __init__(self, msgs: RosMessages, seed: int) -> None:
        self.msgs = msgs
        self.rng = np.random.default_rng(seed)
        self.writer = wire.Writer()
        self.valid = {role: getattr(msgs, role)(1.0) for role in ros_inputs()}
        self.framed = {role: getattr(msgs, role)(1.0, "laser") for role in ros_inputs()}

    def sample(self, role: str, cat: str) -> tuple[str, bytes, bytes | None]:
        fq, ros_type = ros_inputs()[role]
        key, att = key_of(fq, ros_type), self.writer.next()
        good = self.valid[role]
        if cat == "no_attachment":
            return key, good, None
        if cat == "bad_attachment":
            return key, good, att[:5]
        if cat == "wrong_hash":
            return key_of(fq, ros_type, "RIHS01_" + "0" * 64), good, att
        if cat == "garbage":
            return key, self.rng.bytes(int(self.rng.integers(1, 512))), att
        if cat == "truncated":
            return key, good[: int(self.rng.integers(4, max(5, len(good) // 2)))], att
        return key, self.framed[role], att  # wrong_frame


class StandInRobot:
    """A ROS robot on rmw_zenoh, in a thread: odometry and people at 4 Hz, the goal and the
    path once a second; counts the TwistStamped it gets, moving or zero."""

    def __init__(self, bus) -> None:
        self.bus = bus
        self.msgs = RosMessages()
        self.writers = {role: wire.Writer() for role in ros_inputs()}
        self.stop = threading.Event()
        self.moving: list[float] = []  # arrival times of TwistStamped with v != 0
        self.zeros = 0
        self.thread = threading.Thread(target=self._run, daemon=True)

    def on_cmds(self, items) -> None:
        for r in items:
            try:
                msg = self.msgs.ts.deserialize_cdr(r.payload, types.CMD["TwistStamped"])
            except Exception:  # only the bridge writes here; skip anything odd
                continue
            if abs(float(msg.twist.linear.x)) > 1e-6:
                self.moving.append(r.t_recv)
            else:
                self.zeros += 1

    def rate(self, t0: float, t1: float) -> float:
        return sum(1 for t in self.moving if t0 <= t < t1) / max(t1 - t0, 1e-9)

    def _put(self, role: str, payload: bytes) -> None:
        fq, ros_type = ros_inputs()[role]
        self.bus.put_raw(key_of(fq, ros_type), payload, self.writers[role].next())

    def _run(self) -> None:
        t_next, k = time.monotonic(), 0
        while not self.stop.is_set():
            t = 1000.0 + 0.25 * k  # ROS stamps: any clock, as long as odometry and people agree
            if k % 4 == 0:
                self._put("goal", self.msgs.goal(t))
                self._put("path", self.msgs.path(t))
            self._put("odom", self.msgs.odom(t))
            self._put("people", self.msgs.people(t))
            k += 1
            t_next += 1.0 / NOMINAL_HZ
            self.stop.wait(max(0.0, t_next - time.monotonic()))


def run(opts: dict[str, Any]) -> dict[str, Any]:
    """Start the stack, drive it with the stand-in robot, flood, report (see the docstring)."""
    rid = f"fuzzros{os.getpid()}"
    run_dir = paths.runs("fuzz", f"{time.strftime('%Y%m%d-%H%M%S')}-{rid}")
    run_dir.mkdir(parents=True, exist_ok=True)
    profile = run_dir / "ros2_profile.toml"
    profile.write_text(PROFILE.format(ns=NS))
    own = OwnStack(rid, run_dir, profile=str(profile.resolve()))
    say(f"started `ohsn up {profile}` (the ROS 2 bridge on rmw_zenoh) as robot {rid}")
    deadline = time.monotonic() + 180.0
    try:
        probe = open_bus("fuzz_monitor", rid, own.endpoint, Bus, zenoh_config, deadline)
        ros = open_bus("ros_robot", rid, own.endpoint, Bus, zenoh_config, deadline)
        ros.block = True  # every hostile sample must arrive: this tests the bridge, not Zenoh
        try:
            return _flood_and_report(opts, rid, own, probe, ros, deadline)
        finally:
            ros.close()
            probe.close()
    finally:
        own.stop()
        say("stack stopped")


def _flood_and_report(opts, rid, own, probe, ros, deadline) -> dict[str, Any]:
    mon = Monitor(rid)
    inbox = Inbox(depth=100_000, max_bytes=64 << 20)
    probe.subscribe([tp.key(rid, "health/*")], inbox)
    probe.watch_alive(("ros2_bridge", "mpc"), mon.on_alive)
    robot = StandInRobot(ros)
    cmds = Inbox(depth=10_000, max_bytes=16 << 20)
    probe.subscribe([key_of(CFG.fq(CFG.cmd_vel_topic), types.CMD["TwistStamped"])], cmds)

    def pump(wait_s: float = 0.0) -> None:
        if wait_s:
            inbox.wait(wait_s)
        mon.ingest(inbox.pop_all())
        robot.on_cmds(cmds.pop_all())

    robot.thread.start()
    try:
        while time.monotonic() < deadline and not (robot.moving and "ros2_bridge" in mon.beats):
            pump(0.2)
            if own.proc.poll() is not None:
                raise OhsnError(f"the stack exited (see {own.log})")
        if not robot.moving:
            raise OhsnError(f"the ROS robot got no moving command (see {own.run_dir})")
        settle = opts.get("settle_s", 10.0)
        t_settle = time.monotonic()
        while time.monotonic() < t_settle + settle:
            pump(0.2)
        before_hz = robot.rate(t_settle + 2.0, time.monotonic())
        start = dict(mon.beats.get("ros2_bridge", {}))
        restarts0 = own.restarts()
        say(f"a ROS robot driven at {before_hz:.2f} Hz; flooding {opts['count']} hostile samples")
        t0 = time.monotonic()
        sent = _flood(ros, HostileRos(robot.msgs, opts.get("seed", 0)), opts, mon, pump, robot)
        t1 = time.monotonic()
        pump()
        drain = drain_stack(mon, inbox, opts.get("drain_s", 60.0))
    finally:
        robot.stop.set()
        robot.thread.join(5)
    end = mon.beats.get("ros2_bridge", {})
    delta = {k: end.get(k, 0) - start.get(k, 0) for k in set(start) | set(end)
             if isinstance(end.get(k, 0), int) and k not in ("rss_kb", "inbox_kb", "uptime_s")}  # fmt: skip
    return _report(
        opts, sent, delta, start, end, mon, robot, own, restarts0, (t0, t1), before_hz
    ) | {"drain": drain}


def _flood(ros, hostile: HostileRos, opts, mon, pump, robot) -> dict[str, Counter]:
    roles = list(ros_inputs())
    sent: dict[str, Counter] = {r: Counter() for r in roles}
    count, rate = opts["count"], opts["rate"]
    t0 = time.monotonic()
    next_note = t0 + 5.0
    for i in range(count):
        role, cat = roles[i % len(roles)], CATEGORIES[(i // len(roles)) % len(CATEGORIES)]
        ros.put_raw(*hostile.sample(role, cat))
        sent[role][cat] += 1
        ahead = t0 + (i + 1) / rate - time.monotonic()
        if ahead > 0:
            time.sleep(ahead)
        if i % 256 == 0:
            pump()
        now = time.monotonic()
        if now >= next_note:
            next_note = now + 5.0
            b = mon.beats.get("ros2_bridge", {})
            say(f"{i + 1}/{count} sent ({(i + 1) / (now - t0):.0f}/s); moving TwistStamped "
                f"{robot.rate(now - 5.0, now):.2f} Hz; bridge rejected {b.get('rejected', 0)}, "
                f"RSS {b.get('rss_kb', 0) // 1024} MB")  # fmt: skip
    return sent


def _report(opts, sent, delta, start, end, mon, robot, own, restarts0, window, before_hz):
    t0, t1 = window
    total = sum(sum(c.values()) for c in sent.values())
    by_reason: Counter[str] = Counter()
    for c in sent.values():
        for cat, n in c.items():
            by_reason[REASON[cat]] += n
    counted = {r: delta.get(r, 0) for r in by_reason}
    growth = (end.get("rss_kb", 0) - start.get("rss_kb", 0)) / 1024
    rate = robot.rate(t0, t1)
    crashes = sum(mon.downs.values())
    restarts = own.restarts() - restarts0
    checks = {
        "no_crashes": crashes == 0,
        "no_restarts": restarts == 0,
        "every_rejection_counted": delta.get("rejected", 0) >= total
        and all(counted[r] >= n for r, n in by_reason.items()),
        "cmd_rate_95pct": rate >= 0.95 * NOMINAL_HZ,
        "rss_within_30mb": growth <= 30,
    }
    return {
        "transport": "rmw_zenoh", "distro": CFG.distro, "count": total, "rate_target": opts["rate"],
        "flood_s": round(t1 - t0, 2), "rate_achieved": round(total / max(t1 - t0, 1e-9)),
        "sent": {k: dict(v) for k, v in sent.items()},
        "must_count_by_reason": dict(by_reason), "counted_by_reason": counted,
        "bridge_counters": delta,
        "bridge_rss_mb_start": round(start.get("rss_kb", 0) / 1024, 1),
        "bridge_rss_mb_end": round(end.get("rss_kb", 0) / 1024, 1),
        "bridge_rss_mb_growth": round(growth, 1),
        "crashes": crashes, "restarts": restarts,
        "cmd_vel_hz": round(rate, 3), "cmd_vel_hz_before": round(before_hz, 3),
        "cmd_vel_nominal_hz": NOMINAL_HZ, "cmd_vel_ratio": round(rate / NOMINAL_HZ, 3),
        "zero_twists": robot.zeros, "checks": checks, "ok": all(checks.values()),
        "run_dir": str(own.run_dir),
    }  # fmt: skip


def format_report(r: dict[str, Any]) -> str:
    lines = [
        f"ohsn fuzz --ros2: {r['count']} hostile ROS 2 samples in {r['flood_s']:.0f} s "
        f"({r['rate_achieved']}/s) at the bridge ({r['transport']}, {r['distro']})",
        "  refused, by reason (must / counted): " + ", ".join(
            f"{k} {n} / {r['counted_by_reason'].get(k, 0)}" for k, n in r["must_count_by_reason"].items()),
        f"  moving TwistStamped {r['cmd_vel_hz']:.2f} Hz during the flood "
        f"({r['cmd_vel_hz_before']:.2f} before, nominal {r['cmd_vel_nominal_hz']:g}); "
        f"crashes {r['crashes']}, restarts {r['restarts']}",
        f"  bridge RSS {r['bridge_rss_mb_start']} -> {r['bridge_rss_mb_end']} MB "
        f"({r['bridge_rss_mb_growth']:+.1f})",
        "  checks: " + ", ".join(f"{k} {'ok' if v else 'FAILED'}" for k, v in r["checks"].items()),
    ]  # fmt: skip
    return "\n".join(lines)
