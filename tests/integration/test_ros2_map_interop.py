"""/map from a ROS robot to our Map on map/walls, through the real router and ros2_bridge.

rmw_zenoh, live: zenoh-ros2-sdk (code we did not write: its keys, attachment and hash) publishes
the OccupancyGrid with map_server's QoS (transient local) while the bridge runs.
rmw_zenoh, latched: the map was published once *before* the bridge started, by a zenoh-ext
AdvancedPublisher with a cache, which is what rmw_zenoh_cpp makes of a transient-local
publisher (rmw_publisher_data.cpp; zenoh-ext is Zenoh's code, not ours): the bridge must fetch
it from that cache. zenoh-ros2-sdk's publisher has no cache (its transient local only marks
the QoS token), so it cannot play this part.
bridge, live / latched: rosbags CDR on the plain key; latched, a queryable where
zenoh-bridge-ros2dds keeps a transient-local writer's samples (`@ros2_pub_cache/<bridge>/<key>`,
answering with the data's key): our stand-in for its PublicationCache, not independent.
Then hostile maps (another frame, malformed CDR) are refused and counted, the same map sent
again is not converted again, and the bridge keeps serving.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.ros2 import types, wire
from tests.integration.ros2_peer_msgs import write_tree
from tests.integration.stack import Stack, wait_alive
from tests.test_ros2 import ros2_params
from tests.test_ros2_map import cdr, grid_msg, room_with_wall

NS = "robotA"


def fields(msg) -> dict:
    return {f.name: getattr(msg, f.name) for f in dataclasses.fields(msg)}


class SdkMap:
    """zenoh-ros2-sdk's publisher of /robotA/map, with map_server's QoS (transient local)."""

    def __init__(self, port: int, msgs_dir) -> None:
        z = pytest.importorskip("zenoh_ros2_sdk", reason="zenoh-ros2-sdk (dev extra) not installed")
        from zenoh_ros2_sdk import message_registry, session
        from zenoh_ros2_sdk.qos import QosDurability, QosProfile

        session.ZenohSession._instance = None  # its singletons: fresh per test
        message_registry._registry = None
        write_tree(msgs_dir, {})  # offline: no definitions downloaded
        z.get_registry(str(msgs_dir))
        self.sess = session.ZenohSession.get_instance("127.0.0.1", port)
        qos = QosProfile(durability=QosDurability.TRANSIENT_LOCAL, history_depth=1)
        self.pub = z.ROS2Publisher(f"/{NS}/map", types.MAP, node_name="map_server", domain_id=0,
                                   router_port=port, qos=qos)  # fmt: skip
        self.T = self.sess.store.types

    def put(self, values, frame="odom") -> None:
        self.pub.publish(**fields(grid_msg(values, frame=frame, T=self.T)))

    def our_map_qos(self, port: int):
        """Our subscription of /robotA/map as `ros2 topic info -v` would show it: the SDK's
        own parse of our liveliness token and its own decoding of the QoS field."""
        from zenoh_ros2_sdk import get_topic_info
        from zenoh_ros2_sdk.qos import QosProfile

        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:  # a liveliness query may miss tokens at first
            info = get_topic_info(f"/{NS}/map", 0, "127.0.0.1", port, timeout=1.0, verbose=True)
            ours = [e for e in (info.subscribers if info else []) if e.node_name == "ohsn_bridge"]
            if ours:
                return QosProfile.decode(ours[0].qos)
        raise AssertionError("the SDK does not see our map subscription")

    def close(self) -> None:
        self.pub.close()
        self.sess.close()


def zenoh_session(port: int):
    """A plain Zenoh session on the stack's router, timestamping on (an AdvancedPublisher
    needs it; rmw_zenoh's session config has it)."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{port}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("timestamping/enabled", "true")
    return zenoh.open(conf)


def latched_rmw(sess, raw: bytes):
    """rmw_zenoh_cpp's transient-local publisher: an AdvancedPublisher with a cache of depth 1
    and publisher detection, on the typed key, with the 33-byte attachment."""
    import zenoh.ext as zext

    key = wire.data_key(0, f"{NS}/map", types.MAP, types.type_hash(types.MAP))
    pub = zext.declare_advanced_publisher(sess, key, cache=zext.CacheConfig(max_samples=1),
                                          publisher_detection=True)  # fmt: skip
    pub.put(raw, attachment=wire.Writer().next())
    return pub


def latched_bridge(sess, raw: bytes):
    """zenoh-bridge-ros2dds' PublicationCache of a transient-local writer, as its queryable."""
    key = f"{NS}/map"
    return sess.declare_queryable(f"{wire.BRIDGE_CACHE}/bridgeid/{key}",
                                  lambda q: q.reply(key, raw))  # fmt: skip


def wait_map(inbox, stack, timeout=20.0, put=None):
    """The first Map on map/walls (calling `put` every half second until then)."""
    deadline, next_put = time.monotonic() + timeout, 0.0
    while time.monotonic() < deadline:
        if put is not None and time.monotonic() >= next_put:
            put()
            next_put = time.monotonic() + 0.5
        inbox.wait(0.1)
        for r in inbox.pop_all():
            if r.key == stack.key(tp.MAP):
                return m.decode(r.payload, m.MAP)
    raise AssertionError("no Map came: " + stack.log("ros2_bridge")[-2000:])


def counters_until(inbox, stack, want: dict, timeout=10.0) -> dict:
    deadline, counters = time.monotonic() + timeout, {}
    while time.monotonic() < deadline:
        inbox.wait(0.2)
        for r in inbox.pop_all():
            if r.key == tp.health_key(stack.robot_id, "ros2_bridge"):
                counters = dict(m.decode(r.payload, m.HEARTBEAT)["counters"])
        if all(counters.get(k, 0) >= v for k, v in want.items()):
            break
    return counters


def check_walls(msg) -> None:
    """Our Map holds the grid's wall where it is (see tests/test_ros2_map.py)."""
    segs = np.asarray(msg["segments"])
    assert msg["complete"] and len(msg["map_id"]) == 16
    faces = [s for s in segs if abs(s[0] - s[2]) < 1e-6 and min(abs(s[0] - 1.0), abs(s[0] - 1.1))
             < 1e-6 and max(s[1], s[3]) == pytest.approx(0.5)]  # fmt: skip
    assert len(faces) == 2, segs
    xs = segs[:, [0, 2]]
    assert xs.min() == pytest.approx(-1.0) and xs.max() == pytest.approx(3.0)  # the outline


@pytest.mark.parametrize("transport", ["rmw_zenoh", "bridge"])
@pytest.mark.parametrize("when", ["live", "latched"])
def test_map_from_the_robot(tmp_path, transport, when):
    stack = Stack(tmp_path)
    robot = sess = latch = None
    try:
        stack.start("router")
        probe, inbox = stack.bus()
        probe.subscribe([stack.key(tp.MAP), tp.health_key(stack.robot_id, "ros2_bridge")], inbox)
        raw = cdr(grid_msg(room_with_wall()))
        if when == "latched":  # published once, before the bridge exists
            sess = zenoh_session(stack.port)
            latch = (latched_rmw if transport == "rmw_zenoh" else latched_bridge)(sess, raw)
            time.sleep(0.5)
        params = ros2_params(tmp_path, transport=transport)
        stack.start("ros2_bridge", "--params", str(params))
        assert wait_alive(probe, ["ros2_bridge"], 60) == {"ros2_bridge"}
        put = None
        if when == "live" and transport == "rmw_zenoh":
            robot = SdkMap(stack.port, tmp_path / "msgs")
            put = lambda: robot.put(room_with_wall())  # noqa: E731
        elif when == "live":
            plain, _ = stack.bus("ros2dds")
            put = lambda: plain.put_raw(f"{NS}/map", raw)  # noqa: E731
        msg = wait_map(inbox, stack, put=put)
        check_walls(msg)
        t0 = time.monotonic()
        again = wait_map(inbox, stack, timeout=3.0)  # re-sent for late joiners, same window
        assert 0.5 < time.monotonic() - t0 < 2.5 and again["map_id"] == msg["map_id"]
        if robot is not None:
            from zenoh_ros2_sdk.qos import QosDurability

            assert robot.our_map_qos(stack.port).durability == QosDurability.TRANSIENT_LOCAL
            # hostile maps from the peer: another frame, then malformed CDR (one at a time: of
            # the maps that come within a second of a conversion only the newest is converted)
            robot.put(room_with_wall(), frame="laser")
            c = counters_until(inbox, stack, {"wrong_frame": 1})
            key = wire.data_key(0, f"{NS}/map", types.MAP, types.type_hash(types.MAP))
            probe.put_raw(key, raw[:60], wire.Writer().next())
            c = counters_until(inbox, stack, {"wrong_frame": 1, "bad_cdr": 1, "maps": 1})
            assert c.get("wrong_frame", 0) >= 1 and c.get("bad_cdr", 0) >= 1, c
            assert c["maps"] == 1, c  # put every half second, converted once
        else:
            c = counters_until(inbox, stack, {"maps": 1})
            assert c.get("maps") == 1, c
        assert stack.procs["ros2_bridge"].poll() is None
    finally:
        if robot is not None:
            robot.close()
        if latch is not None:
            latch.undeclare()
        if sess is not None:
            sess.close()
        stack.close()


def odom_cdr(ts, t: float) -> bytes:
    T = ts.types
    q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    pose = T["geometry_msgs/msg/PoseWithCovariance"](
        pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                                         orientation=q), covariance=np.zeros(36))  # fmt: skip
    vec = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    twist = T["geometry_msgs/msg/TwistWithCovariance"](
        twist=T["geometry_msgs/msg/Twist"](linear=vec, angular=vec), covariance=np.zeros(36)
    )
    stamp = T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int((t % 1) * 1e9))
    odom = T[types.ODOM](header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="odom"),
                         child_frame_id="base_link", pose=pose, twist=twist)  # fmt: skip
    return bytes(ts.serialize_cdr(odom, types.ODOM))


def test_a_nav2_path_reaches_the_mpc_as_a_route(tmp_path):
    """Nav2's /plan (rosbags CDR on the bridge transport's plain key) comes out as a Route
    re-sent with every Tracks; a path in a frame we cannot place is refused and counted."""
    from ohsn_common.ros2.path import thinned
    from services.ros2_bridge.core import Ros2Adapter
    from tests.test_ros2 import people_cdr
    from tests.test_ros2_map import path_cdr

    stack = Stack(tmp_path)
    try:
        stack.start("router")
        probe, inbox = stack.bus()
        probe.subscribe([stack.key(tp.ROUTE), tp.health_key(stack.robot_id, "ros2_bridge")], inbox)
        stack.start("ros2_bridge", "--params", str(ros2_params(tmp_path)))
        assert wait_alive(probe, ["ros2_bridge"], 60) == {"ros2_bridge"}
        ros, _ = stack.bus("ros2dds")
        ad = Ros2Adapter()
        dense = np.c_[np.linspace(0.0, 3.0, 61), np.linspace(0.0, 1.5, 61)]
        routes = []
        deadline = time.monotonic() + 20
        k = 0
        while time.monotonic() < deadline and len(routes) < 3:
            if k % 8 == 0:
                ros.put_raw(f"{NS}/plan", path_cdr(dense))
            t = 100.0 + 0.25 * k
            ros.put_raw(f"{NS}/odom", odom_cdr(ad.ts, t))
            ros.put_raw(f"{NS}/people", people_cdr(ad, t, [("a", (2.0, 2.0), (0.0, 0.0))]))
            k += 1
            inbox.wait(0.25)
            routes += [
                m.decode(r.payload, m.ROUTE)
                for r in inbox.pop_all()
                if r.key == stack.key(tp.ROUTE)
            ]
        assert len(routes) >= 3, stack.log("ros2_bridge")[-2000:]
        np.testing.assert_allclose(routes[-1]["points"], thinned(dense))
        assert 0 < routes[-1]["ttl_s"] <= 600.0
        ros.put_raw(f"{NS}/plan", path_cdr(dense, frame="laser"))
        c = counters_until(inbox, stack, {"wrong_frame": 1})
        assert c.get("wrong_frame", 0) >= 1 and c.get("routes", 0) >= 1, c
        assert stack.procs["ros2_bridge"].poll() is None
    finally:
        stack.close()
