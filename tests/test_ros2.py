"""The ROS 2 adapter: CDR in (people, poses, odometry), Twist CDR out; no ROS install."""

import math

import numpy as np
import pytest

from services.perception.ros2 import Ros2Adapter


@pytest.fixture(scope="module")
def ad():
    return Ros2Adapter()


def header(ts, t):
    T = ts.types
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int((t % 1) * 1e9)),
                                    frame_id="map")  # fmt: skip


def point(ts, x, y):
    return ts.types["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0)


def people_cdr(ad, t, people):
    ts = ad.ts
    P = ts.types["people_msgs/msg/Person"]
    msg = ts.types["people_msgs/msg/People"](
        header=header(ts, t),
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


def test_pose_array_tracker_associates_and_differentiates(ad):
    a = ad.poses(poses_cdr(ad, 1.0, [(0, 0), (5, 5)]))
    b = ad.poses(poses_cdr(ad, 1.25, [(5.25, 5), (0, 0.25)]))
    c = ad.poses(poses_cdr(ad, 1.5, [(20, 20)]))  # far from everyone: a new id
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
    back = ts.deserialize_cdr(ad.twist(0.5, 0.2), "geometry_msgs/msg/Twist")
    assert (back.linear.x, back.angular.z) == pytest.approx((0.5, 0.2))


def test_garbage_cdr_raises_for_the_service_to_count(ad):
    with pytest.raises(Exception):  # noqa: B017 - the service catches and counts any decode failure
        ad.people(b"\x00\x01garbage")
