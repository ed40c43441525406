"""The ROS 2 adapter: CDR in (people, poses, odometry, goals), Twist / TwistStamped CDR out;
no ROS install."""

import math

import numpy as np
import pytest

from ohsn_common.ros2.config import Ros2Config
from ohsn_common.ros2.people import FrameRejected
from services.ros2_bridge.core import Ros2Adapter


def ros2_params(folder, **ros2):
    """A --params file with a [ros2] table (default: the robot's topics under "robotA")."""
    from ohsn_common.params import ServiceParams, write

    fields = {"namespace": "robotA", **ros2}
    return write(ServiceParams(ros2=Ros2Config(**fields)), folder / "params.toml")


@pytest.fixture(scope="module")
def ad():
    return Ros2Adapter()


def header(ts, t, frame="odom"):
    T = ts.types
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int((t % 1) * 1e9)),
                                    frame_id=frame)  # fmt: skip


def point(ts, x, y):
    return ts.types["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0)


def people_cdr(ad, t, people, frame="odom"):
    ts = ad.ts
    P = ts.types["people_msgs/msg/Person"]
    msg = ts.types["people_msgs/msg/People"](
        header=header(ts, t, frame),
        people=[P(name=n, position=point(ts, *p), velocity=point(ts, *v), reliability=1.0, tagnames=[], tags=[])
                for n, p, v in people],
    )  # fmt: skip
    return bytes(ts.serialize_cdr(msg, "people_msgs/msg/People"))


def poses_cdr(ad, t, xy):
    ts = ad.ts
    T = ts.types
    q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    poses = [T["geometry_msgs/msg/Pose"](position=point(ts, x, y), orientation=q) for x, y in xy]
    msg = T["geometry_msgs/msg/PoseArray"](header=header(ts, t), poses=poses)
    return bytes(ts.serialize_cdr(msg, "geometry_msgs/msg/PoseArray"))


def test_people_msg_gives_stable_ids_positions_velocities(ad):
    a = ad.people(people_cdr(ad, 10.5, [("alice", (1, 2), (0.5, 0)), ("bob", (3, 4), (0, -1))]))
    b = ad.people(
        people_cdr(ad, 10.75, [("bob", (3, 3.75), (0, -1)), ("alice", (1.125, 2), (0.5, 0))])
    )
    assert a.t == pytest.approx(10.5) and b.t == pytest.approx(10.75)
    assert dict(zip(["alice", "bob"], a.ids.tolist())) == dict(
        zip(["alice", "bob"], b.ids[::-1].tolist())
    )
    np.testing.assert_allclose(a.pos, [[1, 2], [3, 4]])
    np.testing.assert_allclose(b.vel, [[0, -1], [0.5, 0]])


def test_pose_array_tracker_associates_and_differentiates():
    ad = Ros2Adapter(Ros2Config(people_type="geometry_msgs/msg/PoseArray"))
    a = ad.people(poses_cdr(ad, 1.0, [(0, 0), (5, 5)]))
    b = ad.people(poses_cdr(ad, 1.25, [(5.25, 5), (0, 0.25)]))
    c = ad.people(poses_cdr(ad, 1.5, [(20, 20)]))  # far from everyone: a new id
    assert set(a.ids) == set(b.ids)
    by_id = dict(zip(b.ids.tolist(), b.vel.tolist()))
    np.testing.assert_allclose(by_id[int(a.ids[0])], [0, 1])
    np.testing.assert_allclose(by_id[int(a.ids[1])], [1, 0])
    assert int(c.ids[0]) not in set(a.ids.tolist())


def test_odometry_and_twist(ad):
    ts = ad.ts
    T = ts.types
    yaw = 0.7
    q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
    pose = T["geometry_msgs/msg/PoseWithCovariance"](
        pose=T["geometry_msgs/msg/Pose"](position=point(ts, 1, 2), orientation=q),
        covariance=np.zeros(36),
    )
    vec = T["geometry_msgs/msg/Vector3"]
    twist = T["geometry_msgs/msg/TwistWithCovariance"](
        twist=T["geometry_msgs/msg/Twist"](linear=vec(x=0.4, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=-0.3)),
        covariance=np.zeros(36))  # fmt: skip
    odom = T["nav_msgs/msg/Odometry"](
        header=header(ts, 3.0), child_frame_id="base_link", pose=pose, twist=twist
    )
    robot, t = ad.odometry(bytes(ts.serialize_cdr(odom, "nav_msgs/msg/Odometry")))
    assert (robot.x, robot.y, robot.v, robot.omega, t) == pytest.approx((1, 2, 0.4, -0.3, 3.0))
    assert robot.theta == pytest.approx(yaw)
    back = ts.deserialize_cdr(ad.command(0.5, 0.2, 0), "geometry_msgs/msg/Twist")
    assert (back.linear.x, back.angular.z) == pytest.approx((0.5, 0.2))
    odom.header.frame_id = "base_link"  # odometry not in the odometry frame: refused
    with pytest.raises(FrameRejected):
        ad.odometry(bytes(ts.serialize_cdr(odom, "nav_msgs/msg/Odometry")))


def test_twist_stamped_carries_the_stamp_and_frame():
    ad = Ros2Adapter(Ros2Config(cmd_type="TwistStamped", cmd_frame="base_footprint"))
    t_ns = 1_700_000_000_123_456_789
    back = ad.ts.deserialize_cdr(ad.command(0.4, -0.1, t_ns), "geometry_msgs/msg/TwistStamped")
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == (1_700_000_000, 123_456_789)
    assert back.header.frame_id == "base_footprint"
    assert (back.twist.linear.x, back.twist.angular.z) == pytest.approx((0.4, -0.1))


def goal_cdr(ad, x, y, frame="odom"):
    T = ad.ts.types
    q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    pose = T["geometry_msgs/msg/Pose"](position=point(ad.ts, x, y), orientation=q)
    msg = T["geometry_msgs/msg/PoseStamped"](header=header(ad.ts, 1.0, frame), pose=pose)
    return bytes(ad.ts.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))


def test_goal_pose_in_the_odometry_frame_only(ad):
    assert ad.goal(goal_cdr(ad, 4.5, -2.0)) == pytest.approx((4.5, -2.0, 1.0))
    with pytest.raises(FrameRejected):
        ad.goal(goal_cdr(ad, 4.5, -2.0, frame="map"))
    with pytest.raises(ValueError):
        ad.goal(goal_cdr(ad, math.inf, 0.0))


def test_garbage_cdr_raises_for_the_service_to_count(ad):
    with pytest.raises(Exception):  # noqa: B017 - the service catches and counts any decode failure
        ad.people(b"\x00\x01garbage")


# -- the last hop to the base (issue 11) ---------------------------------------------------------


def cmd(seq, t, v, w):
    """A VelocityCmd as a decoded Message, built directly: the bridge must clamp even values the
    schema would already refuse (defence in depth)."""
    from ohsn_common import messages as m

    h = m.Header("ohsn.VelocityCmd/1", 0, 0, "world", "mpc")
    return m.Message(h, {"t": t, "tracks_seq": seq, "v": v, "omega": w, "mode": "nominal"})


def test_gate_clamps_every_twist_to_the_robots_limits():
    from ohsn_common.sim.config import RobotConfig
    from services.ros2_bridge.core import CmdGate

    rc = RobotConfig()
    gate = CmdGate(rc)
    rng = np.random.default_rng(0)
    for k in range(2000):
        gate.tracks_sent(k, 0.25 * k, now=float(k))
        v, w = rng.uniform(-30, 30, 2)
        out = gate.command(cmd(k, 0.25 * k, float(v), float(w)), now=k + 0.01)
        assert out is not None
        assert rc.v_min <= out[0] <= rc.v_max and abs(out[1]) <= rc.omega_max
        assert out[2] == (not (rc.v_min <= v <= rc.v_max and abs(w) <= rc.omega_max))
    assert gate.command(cmd(1999, 0.25 * 1999, 10.0, 20.0), now=1999.02)[:2] == (
        rc.v_max,
        rc.omega_max,
    )


def test_gate_forwards_only_fresh_answers_to_its_own_tracks():
    from services.ros2_bridge.core import CMD_VEL_TIMEOUT_S, CmdGate

    gate = CmdGate()
    gate.tracks_sent(5, 1.25, now=100.0)
    assert gate.command(cmd(5, 1.25, 0.3, 0.0), now=100.05) is not None
    assert gate.command(cmd(6, 1.5, 0.3, 0.0), now=100.05) is None  # a Tracks we never sent
    assert gate.command(cmd(5, 9.0, 0.3, 0.0), now=100.05) is None  # same seq, other time
    assert gate.command(cmd(5, 1.25, 0.3, 0.0), now=100.0 + CMD_VEL_TIMEOUT_S + 0.01) is None
    for k in range(10_000):  # a flood of well-formed answers to nothing: nothing grows
        assert gate.command(cmd(10**9 + k, 1.25, 0.3, 0.0), now=100.1) is None
    assert len(gate.sent) == 1


def test_gate_sends_zero_within_half_a_second_of_the_last_fresh_command():
    from services.ros2_bridge.core import CMD_VEL_TIMEOUT_S, ZERO_PERIOD_S, CmdGate

    gate = CmdGate()
    assert gate.zero_due(0.0)  # nothing ever came: the base is held at zero
    gate.tracks_sent(1, 0.25, now=10.0)
    assert gate.command(cmd(1, 0.25, 0.8, 0.5), now=10.0) is not None
    t = 10.0
    while not gate.zero_due(t):
        assert t - 10.0 < CMD_VEL_TIMEOUT_S + 1e-9
        t += 0.001
    assert CMD_VEL_TIMEOUT_S <= t - 10.0 <= 0.5
    assert not gate.zero_due(t + 0.01) and gate.zero_due(t + ZERO_PERIOD_S)  # repeated
    assert gate.next_due(t + ZERO_PERIOD_S) == pytest.approx(ZERO_PERIOD_S)


def test_adapter_drops_implausible_people_and_keeps_ids_bounded(ad):
    from ohsn_common import association as tracking

    obs = ad.people(people_cdr(ad, 2.0, [("a", (1, 1), (0, 0)), ("b", (math.nan, 0), (0, 0)),
                                          ("c", (1e20, 0), (0, 0)), ("d", (0, 0), (50, 0))]))  # fmt: skip
    assert len(obs) == 1 and obs.pos.tolist() == [[1.0, 1.0]]
    ids = ad.people_in.ids
    first = ids.of("person0")
    for k in range(1, tracking.IDS_CAP + 100):
        ids.of(f"person{k}")
    assert len(ids) == tracking.IDS_CAP
    assert ids.of("person0") != first  # forgotten: a new id, not another person's
