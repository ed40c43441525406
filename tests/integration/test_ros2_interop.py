"""The ROS 2 robot side played by code we did not write: zenoh-ros2-sdk (ROBOTIS, PyPI; its
own rmw_zenoh keys, attachments, graph tokens and RIHS01 hashes) for the rmw_zenoh transport,
rosbags CDR on plain keys (what zenoh-bridge-ros2dds puts) for the bridge transport. The
robot publishes Odometry, a tracker message and a goal; it must get our command back and
decode it; hostile samples (no attachment, wrong type hash, malformed CDR, wrong frame) are
rejected and counted and the bridge keeps serving. zenoh-ros2-sdk is in the dev extra: the
rmw_zenoh cases skip without it."""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.ros2 import types, wire
from ohsn_common.ros2.config import Ros2Config
from ohsn_common.ros2.trackers import ADAPTERS
from tests.integration.ros2_peer_msgs import STANDARD, write_tree
from tests.integration.stack import Stack, wait_alive
from tests.test_ros2 import ros2_params

NS = "robotA"


def sdk():
    return pytest.importorskip("zenoh_ros2_sdk", reason="zenoh-ros2-sdk (dev extra) not installed")


def header(T, t, frame="odom"):
    stamp = T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=round((t % 1) * 1e9))
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)


def pose(T, x, y):
    q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    p = T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0)
    return T["geometry_msgs/msg/Pose"](position=p, orientation=q)


def twist(T, vx, vy=0.0):
    vec = T["geometry_msgs/msg/Vector3"]
    return T["geometry_msgs/msg/Twist"](linear=vec(x=float(vx), y=float(vy), z=0.0),
                                        angular=vec(x=0.0, y=0.0, z=0.0))  # fmt: skip


def odom_msg(T, t):
    cov = np.zeros(36)
    return T[types.ODOM](
        header=header(T, t), child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose(T, 0, 0), covariance=cov),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist(T, 0.2), covariance=cov),
    )  # fmt: skip


def tracker_msg(T, people_type, t, frame="odom"):
    """One person at (2, 1) walking at (0, -0.5) m/s, as each tracker writes it."""
    if people_type == "hunav_msgs/msg/Agents":
        a = T["hunav_msgs/msg/Agent"](id=5, type=1, skin=0, behavior=1, name="p", behavior_state=0,
            group_id=-1, position=pose(T, 2, 1), yaw=0.0, velocity=twist(T, 0, -0.5),
            desired_velocity=1.0, radius=0.3, linear_vel=0.5, angular_vel=0.0, goals=[],
            cyclic_goals=False, goal_radius=0.5, closest_obs=[])  # fmt: skip
        return T[people_type](header=header(T, t, frame), agents=[a])
    if people_type == "leg_tracker/msg/PersonArray":
        p = T["leg_tracker/msg/Person"](pose=pose(T, 2, 1), id=5)
        return T[people_type](header=header(T, t, frame), people=[p])
    raise AssertionError(people_type)


def goal_msg(T, x, y):
    return T[types.GOAL](header=header(T, 1.0), pose=pose(T, x, y))


def fields(msg) -> dict:
    return {f.name: getattr(msg, f.name) for f in dataclasses.fields(msg)}


class SdkRobot:
    """rmw_zenoh's side by zenoh-ros2-sdk: its publishers, its subscriber, its keys."""

    def __init__(self, port: int, cfg: Ros2Config, msgs_dir) -> None:
        z = sdk()
        from zenoh_ros2_sdk import message_registry, session

        session.ZenohSession._instance = None  # its singletons: fresh per test
        message_registry._registry = None
        extra = dict(ADAPTERS[cfg.people_type].MSGS)
        write_tree(msgs_dir, extra)  # offline: no definitions downloaded
        z.get_registry(str(msgs_dir))
        self.z, self.port, self.cfg = z, port, cfg
        self.sess = session.ZenohSession.get_instance("127.0.0.1", port)
        self.got: list = []
        self.pubs: dict = {}
        self.sub = None

    def graph(self, want: tuple[str, ...]) -> dict:
        """`ros2 topic list --show-types` as the SDK sees it, asked again until it lists the
        topics `want` (a liveliness query from a session just opened may come back empty, or
        with the subscribers' tokens and not yet the publishers')."""
        deadline = time.monotonic() + 10
        while True:
            g = dict(self.z.get_topic_names_and_types(0, "127.0.0.1", self.port, timeout=1.0))
            if all(w in g for w in want) or time.monotonic() > deadline:
                return g

    def open(self) -> None:
        z, c, kw = self.z, self.cfg, {"domain_id": 0, "router_port": self.port}
        self.pubs = {
            "odom": z.ROS2Publisher(f"/{NS}/odom", types.ODOM, node_name="robot", **kw),
            "people": z.ROS2Publisher(f"/{NS}/people", c.people_type, node_name="tracker", **kw),
            "goal": z.ROS2Publisher(f"/{NS}/goal_pose", types.GOAL, node_name="rviz", **kw),
        }
        self.sub = z.ROS2Subscriber(f"/{NS}/cmd_vel", types.CMD[c.cmd_type], self.got.append,
                                    node_name="diff_drive_controller", **kw)  # fmt: skip
        self.T = self.sess.store.types

    def put(self, role: str, msg) -> None:
        self.pubs[role].publish(**fields(msg))

    def close(self) -> None:
        for p in self.pubs.values():
            p.close()
        if self.sub is not None:
            self.sub.close()
        self.sess.close()


class BridgeRobot:
    """zenoh-bridge-ros2dds's side: the ROS name as key, rosbags CDR, no attachment."""

    def __init__(self, stack: Stack, cfg: Ros2Config) -> None:
        self.cfg = cfg
        self.bus, self.inbox = stack.bus("ros2dds")
        self.ts = types.typestore(cfg.distro)
        self.T = self.ts.types
        self.got: list = []

    def open(self) -> None:
        name = types.CMD[self.cfg.cmd_type]
        self.bus.subscribe([f"{NS}/cmd_vel"], self.inbox)
        self.stop = threading.Event()

        def collect():
            while not self.stop.is_set():
                self.inbox.wait(0.05)
                self.got += [self.ts.deserialize_cdr(r.payload, name) for r in self.inbox.pop_all()]

        self.thread = threading.Thread(target=collect, daemon=True)
        self.thread.start()

    def put(self, role: str, msg) -> None:
        topic = {"odom": "odom", "people": "people", "goal": "goal_pose"}[role]
        self.bus.put_raw(f"{NS}/{topic}", bytes(self.ts.serialize_cdr(msg, msg.__msgtype__)))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2)


CASES = [
    ("rmw_zenoh", "TwistStamped", "hunav_msgs/msg/Agents"),
    ("rmw_zenoh", "Twist", "leg_tracker/msg/PersonArray"),
    ("bridge", "TwistStamped", "leg_tracker/msg/PersonArray"),
]


@pytest.mark.parametrize(("transport", "cmd_type", "people_type"), CASES)
def test_robot_side_by_independent_code(tmp_path, transport, cmd_type, people_type):
    if transport == "rmw_zenoh":
        sdk()
    cfg = Ros2Config(transport=transport, cmd_type=cmd_type, people_type=people_type, namespace=NS)
    stack = Stack(tmp_path)
    robot = None
    try:
        stack.start("router")
        probe, inbox = stack.bus()
        probe.subscribe([stack.key(tp.TRACKS), stack.key(tp.GOAL),
                         tp.health_key(stack.robot_id, "ros2_bridge")], inbox)  # fmt: skip
        params = ros2_params(tmp_path, transport=transport, cmd_type=cmd_type,
                             people_type=people_type)  # fmt: skip
        stack.start("ros2_bridge", "--params", str(params))
        assert wait_alive(probe, ["ros2_bridge"], 60) == {"ros2_bridge"}
        if transport == "rmw_zenoh":
            robot = SdkRobot(stack.port, cfg, tmp_path / "msgs")
            graph = robot.graph((f"/{NS}/cmd_vel", f"/{NS}/odom"))  # before its own endpoints
            assert graph.get(f"/{NS}/cmd_vel") == [types.CMD[cmd_type]], graph
            assert graph.get(f"/{NS}/odom") == [types.ODOM], graph
        else:
            robot = BridgeRobot(stack, cfg)
        robot.open()
        tracks, goal = drive(robot, inbox, stack, people_type)
        np.testing.assert_allclose(tracks["pos"], [[2, 1]])
        np.testing.assert_allclose(
            tracks["vel"], [[0, -0.5]] if "hunav" in people_type else [[0, 0]]
        )
        assert (goal["x"], goal["y"]) == (4.0, -1.5) and goal["ttl_s"] > 100  # the profile's TTL
        check_command(robot, probe, inbox, stack, people_type, cmd_type)
        counters = hostile(robot, probe, inbox, stack, cfg)
        assert counters["wrong_frame"] >= 1 and counters["bad_cdr"] >= 1, counters
        if transport == "rmw_zenoh":
            assert counters["bad_attachment"] >= 1 and counters["wrong_type"] >= 1, counters
        assert stack.procs["ros2_bridge"].poll() is None
    finally:
        if robot is not None:
            robot.close()
        stack.close()


def drive(robot, inbox, stack, people_type):
    """Odometry, people and a goal until Tracks and the goal come out on our side."""
    got: dict = {}
    deadline, t = time.monotonic() + 20, 10.0
    while time.monotonic() < deadline and len(got) < 2:
        t += 0.25
        robot.put("odom", odom_msg(robot.T, t))
        robot.put("people", tracker_msg(robot.T, people_type, t))
        robot.put("goal", goal_msg(robot.T, 4.0, -1.5))
        inbox.wait(0.25)
        for r in inbox.pop_all():
            if r.key == stack.key(tp.TRACKS):
                got["tracks"] = m.decode(r.payload, m.TRACKS)
            elif r.key == stack.key(tp.GOAL):
                got["goal"] = m.decode(r.payload, m.GOAL)
    assert len(got) == 2, (got, stack.log("ros2_bridge")[-2000:])
    return got["tracks"], got["goal"]


def check_command(robot, probe, inbox, stack, people_type, cmd_type) -> None:
    """Our command answers the robot's Tracks; the robot decodes it with its own types. Each
    new Tracks is answered at once (the bridge forwards answers within 0.45 s only)."""
    deadline, t, moving = time.monotonic() + 15, 100.0, []
    while time.monotonic() < deadline and not moving:
        t += 0.25
        robot.put("odom", odom_msg(robot.T, t))
        robot.put("people", tracker_msg(robot.T, people_type, t))
        inbox.wait(0.25)
        for r in inbox.pop_all():
            if r.key == stack.key(tp.TRACKS):
                tracks = m.decode(r.payload, m.TRACKS)
                cmd = {"t": tracks["t"], "tracks_seq": tracks.header.seq, "v": 0.3,
                       "omega": -0.1, "mode": "nominal"}  # fmt: skip
                probe.publish(tp.CMD_VEL, m.VELOCITY_CMD, cmd)
        moving = [g for g in robot.got if (g.twist if cmd_type == "TwistStamped" else g).linear.x]
    assert moving, f"no non-zero {cmd_type} reached the robot ({len(robot.got)} zeros)"
    tw = moving[0].twist if cmd_type == "TwistStamped" else moving[0]
    assert (tw.linear.x, tw.angular.z) == pytest.approx((0.3, -0.1))
    if cmd_type == "TwistStamped":
        h = moving[0].header
        assert h.frame_id == "base_link"
        assert abs(h.stamp.sec + 1e-9 * h.stamp.nanosec - time.time()) < 5.0  # wall clock


def hostile(robot, probe, inbox, stack, cfg) -> dict:
    """Samples the bridge must refuse; their counters, from its heartbeat."""
    T = robot.T
    robot.put("people", tracker_msg(T, cfg.people_type, 50.0, frame="laser"))  # wrong frame
    bad = b"\x00\x01\x00\x00garbage"
    if cfg.transport == "rmw_zenoh":
        people_key = wire.data_key(
            0, f"{NS}/people", cfg.people_type, types.type_hash(cfg.people_type)
        )
        odom_key = wire.data_key(0, f"{NS}/odom", types.ODOM, types.type_hash(types.ODOM))
        raw_odom = bytes(
            types.typestore().serialize_cdr(odom_msg(types.typestore().types, 51.0), types.ODOM)
        )
        w = wire.Writer()
        probe.put_raw(odom_key, raw_odom)  # no attachment
        probe.put_raw(odom_key[:-8] + "00000000", raw_odom, w.next())  # another hash
        probe.put_raw(people_key, bad, w.next())  # malformed CDR
    else:
        probe.put_raw(f"{NS}/people", bad)
    deadline = time.monotonic() + 10
    counters: dict = {}
    want = {"wrong_frame", "bad_cdr"} | (
        {"bad_attachment", "wrong_type"} if cfg.transport == "rmw_zenoh" else set()
    )
    while time.monotonic() < deadline and not want <= {k for k, v in counters.items() if v}:
        inbox.wait(0.2)
        for r in inbox.pop_all():
            if r.key == tp.health_key(stack.robot_id, "ros2_bridge"):
                counters = dict(m.decode(r.payload, m.HEARTBEAT)["counters"])
    return counters


def test_the_peer_computes_our_hashes_from_its_own_code(tmp_path):
    """zenoh-ros2-sdk's RIHS01 (its own parser and hashing) agrees with rosbags' on every type
    we use, from definitions written out here."""
    sdk()
    from zenoh_ros2_sdk import message_registry
    from zenoh_ros2_sdk.utils import get_type_hash, load_dependencies_recursive

    extra = {k: v for mod in ADAPTERS.values() for k, v in mod.MSGS.items()}
    write_tree(tmp_path, extra)
    message_registry._registry = None
    reg = message_registry.get_registry(str(tmp_path))
    for name in [*STANDARD, *extra]:
        pkg, _, typ = name.split("/")
        text = (tmp_path / pkg / "msg" / f"{typ}.msg").read_text()
        deps = load_dependencies_recursive(name, text, reg)
        assert get_type_hash(name, msg_definition=text, dependencies=deps) == types.type_hash(
            name
        ), name
    message_registry._registry = None
