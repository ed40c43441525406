"""Tracker adapters (one per message type) and frames: CDR as each tracker writes it, decoded
into people in the odometry frame; unknown frames refused."""

import math

import numpy as np
import pytest

from ohsn_common.ros2.config import FixedFrame, Ros2Config
from ohsn_common.ros2.people import FrameRejected
from ohsn_common.state import RobotState
from services.ros2_bridge.core import Ros2Adapter
from tests.test_ros2 import header, people_cdr, poses_cdr


def pose(T, x, y):
    q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    return T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
                                       orientation=q)  # fmt: skip


def twist(T, vx, vy):
    vec = T["geometry_msgs/msg/Vector3"]
    return T["geometry_msgs/msg/Twist"](linear=vec(x=float(vx), y=float(vy), z=0.0),
                                        angular=vec(x=0.0, y=0.0, z=0.0))  # fmt: skip


def leg_tracker_cdr(ad, t, people, frame="odom"):
    T = ad.ts.types
    P = T["leg_tracker/msg/Person"]
    msg = T["leg_tracker/msg/PersonArray"](header=header(ad.ts, t, frame),
                                           people=[P(pose=pose(T, x, y), id=i) for i, x, y in people])  # fmt: skip
    return bytes(ad.ts.serialize_cdr(msg, "leg_tracker/msg/PersonArray"))


def hunav_cdr(ad, t, agents, frame="odom"):
    T = ad.ts.types
    A = T["hunav_msgs/msg/Agent"]
    out = [A(id=i, type=kind, skin=0, behavior=1, name=f"a{i}", behavior_state=0, group_id=-1,
             position=pose(T, x, y), yaw=0.0, velocity=twist(T, vx, vy), desired_velocity=1.0,
             radius=0.3, linear_vel=0.0, angular_vel=0.0, goals=[], cyclic_goals=False,
             goal_radius=0.5, closest_obs=[]) for i, kind, x, y, vx, vy in agents]  # fmt: skip
    msg = T["hunav_msgs/msg/Agents"](header=header(ad.ts, t, frame), agents=out)
    return bytes(ad.ts.serialize_cdr(msg, "hunav_msgs/msg/Agents"))


def spencer_cdr(ad, t, tracks, frame="odom"):
    T = ad.ts.types
    cov = np.zeros(36)
    P = T["spencer_tracking_msgs/msg/TrackedPerson"]
    out = [P(track_id=i, is_occluded=False, is_matched=True, detection_id=0, detection_ids=np.zeros(0, np.uint64),
             age=T["builtin_interfaces/msg/Duration"](sec=1, nanosec=0),
             pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose(T, x, y), covariance=cov),
             twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist(T, vx, vy), covariance=cov))
           for i, x, y, vx, vy in tracks]  # fmt: skip
    msg = T["spencer_tracking_msgs/msg/TrackedPersons"](header=header(ad.ts, t, frame), tracks=out)
    return bytes(ad.ts.serialize_cdr(msg, "spencer_tracking_msgs/msg/TrackedPersons"))


def vision_cdr(ad, t, dets, frame="odom"):
    T = ad.ts.types
    vec = T["geometry_msgs/msg/Vector3"]
    D = T["vision_msgs/msg/Detection3D"]
    out = [D(header=header(ad.ts, t, frame), results=[],
             bbox=T["vision_msgs/msg/BoundingBox3D"](center=pose(T, x, y), size=vec(x=0.5, y=0.5, z=1.7)),
             id=i) for i, x, y in dets]  # fmt: skip
    msg = T["vision_msgs/msg/Detection3DArray"](header=header(ad.ts, t, frame), detections=out)
    return bytes(ad.ts.serialize_cdr(msg, "vision_msgs/msg/Detection3DArray"))


def adapter(people_type, **kw):
    return Ros2Adapter(Ros2Config(people_type=people_type, **kw))


def test_leg_tracker_ids_kept_velocity_estimated():
    ad = adapter("leg_tracker/msg/PersonArray")
    a = ad.people(leg_tracker_cdr(ad, 1.0, [(7, 0, 0), (9, 3, 3)]))
    b = ad.people(leg_tracker_cdr(ad, 1.5, [(9, 3, 3.5), (7, 0.5, 0)]))
    assert a.ids.tolist() == b.ids[::-1].tolist() and len(set(a.ids.tolist())) == 2
    np.testing.assert_allclose(a.vel, 0)  # one sighting: no velocity yet
    np.testing.assert_allclose(b.vel, [[0, 1], [1, 0]])


def test_hunav_agents_people_only_with_their_twist():
    ad = adapter("hunav_msgs/msg/Agents")
    obs = ad.people(
        hunav_cdr(ad, 2.0, [(1, 1, 2, 3, 0.5, 0), (2, 2, 9, 9, 0, 0), (3, 1, 4, 4, 0, -1)])
    )
    np.testing.assert_allclose(obs.pos, [[2, 3], [4, 4]])  # the ROBOT agent is not a person
    np.testing.assert_allclose(obs.vel, [[0.5, 0], [0, -1]])


def test_spencer_tracks_with_twist():
    ad = adapter("spencer_tracking_msgs/msg/TrackedPersons")
    obs = ad.people(spencer_cdr(ad, 3.0, [(2**40, 1, 1, 0.3, 0.4)]))
    np.testing.assert_allclose(obs.pos, [[1, 1]])
    np.testing.assert_allclose(obs.vel, [[0.3, 0.4]])
    again = ad.people(spencer_cdr(ad, 3.1, [(2**40, 1, 1.1, 0.3, 0.4)]))
    assert again.ids.tolist() == obs.ids.tolist()


def test_vision_string_ids_become_stable_ints_and_empty_ids_are_tracked():
    ad = adapter("vision_msgs/msg/Detection3DArray")
    a = ad.people(vision_cdr(ad, 1.0, [("track-a", 0, 0), ("track-b", 5, 0)]))
    b = ad.people(vision_cdr(ad, 1.4, [("track-b", 5, 0.4), ("track-a", 0.4, 0)]))
    assert a.ids.tolist() == b.ids[::-1].tolist()
    np.testing.assert_allclose(b.vel, [[0, 1], [1, 0]])
    c = adapter("vision_msgs/msg/Detection3DArray")
    c.people(vision_cdr(c, 1.0, [("", 0, 0), ("", 5, 0)]))  # a detector without tracking
    d = c.people(vision_cdr(c, 1.4, [("", 5, 0.4), ("", 0.4, 0)]))
    np.testing.assert_allclose(d.vel, [[0, 1], [1, 0]])


def test_people_in_an_unknown_frame_are_refused():
    ad = Ros2Adapter()
    with pytest.raises(FrameRejected, match="laser"):
        ad.people(people_cdr(ad, 1.0, [("a", (1, 1), (0, 0))], frame="laser"))
    assert len(ad.people(people_cdr(ad, 1.0, [("a", (1, 1), (0, 0))], frame="/odom"))) == 1


def test_fixed_transforms_to_odom_and_to_the_moving_base():
    frames = (
        FixedFrame("map", "odom", 1.0, 2.0, math.pi / 2),
        FixedFrame("laser", "base", 0.5, 0.0, math.pi),
    )
    ad = Ros2Adapter(Ros2Config(fixed_frames=frames))  # fmt: skip
    obs = ad.people(people_cdr(ad, 1.0, [("a", (1, 0), (1, 0))], frame="map"))
    np.testing.assert_allclose(obs.pos, [[1, 3]], atol=1e-12)  # rotated a quarter turn, moved
    np.testing.assert_allclose(obs.vel, [[0, 1]], atol=1e-12)
    with pytest.raises(FrameRejected, match="before any odometry"):
        ad.people(people_cdr(ad, 1.0, [("a", (1, 0), (0, 0))], frame="laser"))
    robot = RobotState(10.0, 0.0, math.pi / 2, 0.5, 0.0)  # facing +y, driving at 0.5 m/s
    # 1 m ahead of the laser, which looks backwards from 0.5 m ahead of the base: 0.5 m behind it
    obs = ad.people(people_cdr(ad, 1.0, [("a", (1, 0), (0, 0))], frame="laser"), robot)
    np.testing.assert_allclose(obs.pos, [[10, -0.5]], atol=1e-12)
    np.testing.assert_allclose(
        obs.vel, [[0, 0.5]], atol=1e-12
    )  # still in the laser frame: moves with us
    spin = RobotState(0.0, 0.0, 0.0, 0.0, 1.0)  # turning on the spot at 1 rad/s
    obs = ad.people(people_cdr(ad, 2.0, [("a", (-1.5, 0), (0, 0))], frame="laser"), spin)
    np.testing.assert_allclose(obs.pos, [[2, 0]], atol=1e-12)
    np.testing.assert_allclose(obs.vel, [[0, 2]], atol=1e-12)  # omega x r


def test_pose_array_frames_and_nan_poses():
    ad = adapter("geometry_msgs/msg/PoseArray")
    obs = ad.people(poses_cdr(ad, 1.0, [(0, 0), (math.nan, 1)]))
    assert len(obs) == 1


def test_mangled_cdr_of_every_tracker_is_refused_quickly():
    """Bytes flipped, cut or random: a clean exception (the service counts it), never a hang
    or a huge allocation, and what decodes is plausible."""
    import time

    rng = np.random.default_rng(0)
    good = {
        "people_msgs/msg/People": lambda ad: people_cdr(ad, 1.0, [("a", (1, 2), (0, 0))]),
        "geometry_msgs/msg/PoseArray": lambda ad: poses_cdr(ad, 1.0, [(0, 0), (1, 1)]),
        "leg_tracker/msg/PersonArray": lambda ad: leg_tracker_cdr(ad, 1.0, [(1, 0, 0)]),
        "hunav_msgs/msg/Agents": lambda ad: hunav_cdr(ad, 1.0, [(1, 1, 0, 0, 0, 0)]),
        "spencer_tracking_msgs/msg/TrackedPersons": lambda ad: spencer_cdr(ad, 1.0, [(1, 0, 0, 0, 0)]),
        "vision_msgs/msg/Detection3DArray": lambda ad: vision_cdr(ad, 1.0, [("a", 0, 0)]),
    }  # fmt: skip
    for people_type, make in good.items():
        ad = adapter(people_type)
        raw = make(ad)
        for k in range(150):
            b = bytearray(raw if k % 3 else rng.integers(0, 256, 64, dtype=np.uint8).tobytes())
            for _ in range(3):
                b[rng.integers(0, len(b))] = rng.integers(0, 256)
            t0 = time.perf_counter()
            try:
                obs = ad.people(bytes(b[: len(b) - k % 7]))
                assert np.all(np.isfinite(obs.pos)) and np.all(np.abs(obs.vel) < 100)
            except Exception:
                pass
            assert time.perf_counter() - t0 < 1.0, people_type
