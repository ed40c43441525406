"""/map (nav_msgs/msg/OccupancyGrid) -> our walls: where the walls land, map_server's
thresholds, the frame check, hostile grids refused, and when the bridge sends which window."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rosbags.serde import SerdeError

from ohsn_common.maps.geometry import Walls, point_wall_distance
from ohsn_common.maps.window import RESEND_PERIOD_S, MapFeed
from ohsn_common.ros2 import types, wire
from ohsn_common.ros2.config import FixedFrame, Ros2Config
from ohsn_common.ros2.occupancy import MAX_CELLS, MAX_GRID_BYTES
from ohsn_common.ros2.people import FrameRejected
from services.ros2_bridge.core import MapIntake, Ros2Adapter
from services.ros2_bridge.link import Link

RES = 0.1


def grid_msg(values, frame="odom", origin=(-1.0, -1.0, 0.0), res=RES, width=None, height=None,
             t=3.0, T=None):  # fmt: skip
    """An OccupancyGrid of `values` ((h, w) array, row 0 the bottom as ROS has it), built
    with the types of `T` (ours by default; the test peer's own)."""
    T = types.typestore().types if T is None else T
    v = np.asarray(values, dtype=np.int8)
    x, y, yaw = origin
    stamp = T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=0)
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](
            x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
        ),
    )
    info = T["nav_msgs/msg/MapMetaData"](
        map_load_time=stamp, resolution=float(res),
        width=v.shape[1] if width is None else width, height=v.shape[0] if height is None else height,
        origin=pose,
    )  # fmt: skip
    return T[types.MAP](header=T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame), info=info,
                        data=v.ravel())  # fmt: skip


def cdr(msg) -> bytes:
    return bytes(types.typestore().serialize_cdr(msg, types.MAP))


def room_with_wall() -> np.ndarray:
    """4 m x 2 m at 10 cm from (-1, -1): free, but a 10 cm wall at x = 1.0..1.1 from the
    bottom edge up to y = 0.5 (rows 0..14 of column 20)."""
    v = np.zeros((20, 40), dtype=np.int8)
    v[:15, 20] = 100
    return v


def on_rect(p, x0, y0, x1, y1, tol=0.08) -> bool:
    """Point p on the boundary of the rectangle (within tol: contours cut corners by ~1 cell)."""
    x, y = p
    inside = x0 - tol <= x <= x1 + tol and y0 - tol <= y <= y1 + tol
    near_edge = min(abs(x - x0), abs(x - x1), abs(y - y0), abs(y - y1)) <= tol
    return inside and near_edge


@pytest.fixture(scope="module")
def ad():
    return Ros2Adapter(Ros2Config())


def test_a_wall_in_the_grid_becomes_segments_where_it_is(ad):
    rm = ad.map(cdr(grid_msg(room_with_wall())))
    segs = rm.walls.segments
    assert rm.t == 3.0 and rm.frame == "odom"
    # the wall's two long faces, on the cells' edges (to float32: the resolution's CDR type),
    # from the bottom to y = 0.5
    faces = [s for s in segs if abs(s[0] - s[2]) < 1e-6
             and min(abs(s[0] - 1.0), abs(s[0] - 1.1)) < 1e-6]  # fmt: skip
    assert len(faces) == 2, segs
    for s in faces:
        lo, hi = sorted((s[1], s[3]))
        assert hi == pytest.approx(0.5) and lo < -0.85
    # every end point is on the map's outline (beyond the map is solid) or on the wall
    for p in segs.reshape(-1, 2):
        assert on_rect(p, -1, -1, 3, 1) or on_rect(p, 1.0, -1, 1.1, 0.5), p
    # free space reads as free: the distance to the walls is what the grid says
    assert point_wall_distance(0.0, 0.0, segs) == pytest.approx(1.0, abs=0.08)  # wall face, border
    assert point_wall_distance(1.05, 0.75, segs) == pytest.approx(0.25, abs=0.01)  # above the wall
    # beyond the wall: its far face, 0.9 m away
    assert point_wall_distance(2.0, 0.0, segs) == pytest.approx(0.9, abs=0.01)


def test_map_server_thresholds_unknown_and_occupied_are_solid(ad):
    """Free below 25 % occupancy (map_saver's free_thresh); 25..100 and -1 (unknown) solid."""
    for value, solid in [(0, False), (24, False), (25, True), (65, True), (100, True), (-1, True)]:
        v = np.zeros((20, 20), dtype=np.int8)
        v[8:12, 8:12] = value  # a 40 cm block in the middle of a 2 m room
        segs = ad.map(cdr(grid_msg(v))).walls.segments
        d = point_wall_distance(0.0, 0.0, segs)  # the block's centre: (-1, -1) + 1 m
        assert (d < 0.25) == solid, (value, d)


def test_origin_and_rotation_place_the_map(ad):
    """The origin is the pose of cell (0, 0)'s lower-left corner: rotated by 90 degrees the
    4 m x 2 m room spans x in [-2, 0], y in [0, 4] from (0, 0)."""
    v = np.zeros((20, 40), dtype=np.int8)
    segs = ad.map(cdr(grid_msg(v, origin=(0.0, 0.0, math.pi / 2)))).walls.segments
    pts = segs.reshape(-1, 2)
    assert pts[:, 0].min() == pytest.approx(-2.0) and pts[:, 0].max() == pytest.approx(0.0)
    assert pts[:, 1].min() == pytest.approx(0.0) and pts[:, 1].max() == pytest.approx(4.0)


def test_frames_odom_or_a_fixed_world_frame_else_refused():
    fixed = (
        FixedFrame("map", "odom", x=10.0, y=-2.0, yaw=0.0),
        FixedFrame("base_laser", "base", x=0.2),
    )
    ad = Ros2Adapter(Ros2Config(fixed_frames=fixed))
    here = ad.map(cdr(grid_msg(room_with_wall()))).walls.segments
    there = ad.map(cdr(grid_msg(room_with_wall(), frame="map"))).walls.segments
    np.testing.assert_allclose(there, here + np.array([10.0, -2.0, 10.0, -2.0]))
    assert ad.map(cdr(grid_msg(room_with_wall(), frame="/odom"))).frame == "/odom"  # ROS 1 habit
    for frame in ("base_laser", "laser", ""):  # on the robot, unknown, none
        with pytest.raises(FrameRejected):
            ad.map(cdr(grid_msg(room_with_wall(), frame=frame)))


@pytest.mark.parametrize(
    "bad",
    [
        lambda: cdr(grid_msg(room_with_wall(), width=41)),  # size does not add up
        lambda: cdr(grid_msg(room_with_wall(), width=0, height=0)),
        lambda: cdr(grid_msg(np.zeros((1, 1)), width=1 << 12, height=(1 << 11) + 1)),  # too big
        lambda: cdr(grid_msg(room_with_wall(), res=float("nan"))),
        lambda: cdr(grid_msg(room_with_wall(), res=0.0)),
        lambda: cdr(grid_msg(room_with_wall(), origin=(float("inf"), 0.0, 0.0))),
        lambda: cdr(grid_msg(room_with_wall(), origin=(2e5, 0.0, 0.0))),  # beyond the protocol
        lambda: cdr(grid_msg(np.full((5, 5), 101))),  # not an occupancy
        lambda: cdr(grid_msg(np.full((5, 5), -1))),  # no free cell
        lambda: b"\x00\x01\x00\x00garbage",
        lambda: cdr(grid_msg(room_with_wall()))[:60],  # truncated
        lambda: b"\x00\x01\x00\x00" + bytes(MAX_GRID_BYTES),  # oversized: refused undecoded
    ],
)
def test_hostile_grids_are_refused_not_used(ad, bad):
    with pytest.raises((ValueError, SerdeError)):  # the bridge counts either as bad_cdr
        ad.map(bad())


def test_the_size_limit_is_the_cells_the_inbox_takes():
    assert MAX_GRID_BYTES > MAX_CELLS  # a grid of MAX_CELLS cells fits the map inbox


def many_walls(n=6000) -> Walls:
    """More segments than one Map message holds: windows are cut, not sent whole."""
    rng = np.random.default_rng(0)
    a = rng.uniform(-100, 100, (n, 2))
    return Walls(np.hstack([a, a + 0.5]))


def test_feed_cuts_recuts_and_resends():
    feed = MapFeed(many_walls())
    first = feed.due(np.zeros(2), 0.0)
    assert first is not None and not first.complete
    assert feed.due(np.zeros(2), 0.5) is None  # nothing new within a second
    assert feed.due(np.zeros(2), 0.5 + RESEND_PERIOD_S) is first  # the same window again
    moved = np.array([0.6 * first.radius, 0.0])
    second = feed.due(moved, 1.6)  # half the radius away: a new cut around the robot
    assert second is not first and second.center == (moved[0], 0.0)
    small = MapFeed(Walls(np.array([[0.0, 0.0, 1.0, 0.0]])))
    whole = small.due(np.zeros(2), 0.0)
    assert whole is not None and whole.complete and small.due(np.array([1e4, 0]), 0.1) is None


@pytest.mark.parametrize("transport", ["bridge", "rmw_zenoh"])
def test_link_map_subscription(transport):
    cfg = Ros2Config(transport=transport, namespace="robotA")
    link = Link(cfg)
    key, cache = link.map_subscription()
    assert key not in link.subscriptions()  # its own inbox, not the streaming one
    if transport == "bridge":
        assert (key, cache) == ("robotA/map", "@ros2_pub_cache/*/robotA/map")
        assert link.classify("robotA/map", None).role == "map"
    else:
        assert (key, cache) == ("0/robotA/map/*/*", None)
        k = wire.data_key(0, "robotA/map", types.MAP, types.type_hash(types.MAP))
        assert link.classify(k, wire.Writer().next()).role == "map"
        (token,) = [t for t in link.tokens("abc") if "%robotA%map/" in t]
        assert "/MS/" in token and "/nav_msgs::msg::dds_::OccupancyGrid_/" in token
        assert token.endswith("/" + wire.LATCHED_QOS)  # the graph says transient local
    assert Link(Ros2Config(transport=transport, map_topic="")).map_subscription() is None


def test_intake_converts_each_map_once_and_at_most_once_a_second():
    intake = MapIntake(period_s=1.0)
    assert intake.due(0.0) is None  # nothing came
    intake.offer(b"A")
    assert intake.due(0.0) == b"A"
    intake.offer(b"A")  # the cache's copy of the map that came live: not again
    assert intake.due(5.0) is None
    intake.offer(b"B")
    assert intake.due(0.5) is None  # within a second of the last conversion
    for raw in (b"C", b"D"):  # a flood: only the newest waits
        intake.offer(raw)
    assert intake.due(1.0) == b"D" and intake.due(9.0) is None
    intake.offer(b"B")  # an older map again is a new map (the robot went back to it)
    assert intake.due(2.0) == b"B"


def path_cdr(points, frame="odom") -> bytes:
    """A nav_msgs/msg/Path through `points`, as Nav2's planner_server publishes it."""
    ts = types.typestore()
    T = ts.types
    stamp = T["builtin_interfaces/msg/Time"](sec=3, nanosec=0)
    head = T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)
    q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    poses = [T["geometry_msgs/msg/PoseStamped"](header=head, pose=T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0), orientation=q))
        for x, y in points]  # fmt: skip
    return bytes(ts.serialize_cdr(T[types.PATH](header=head, poses=poses), types.PATH))


def test_a_nav2_path_becomes_route_points_in_the_odometry_frame():
    """Nav2's 5 cm path: thinned to >= 10 cm, ends kept, placed through a fixed world frame;
    a path in an unknown frame, of one pose or with a non-finite pose is refused."""
    from ohsn_common.ros2.path import SPACING_M

    dense = np.c_[np.linspace(0.0, 4.0, 81), np.zeros(81)]  # 5 cm apart
    pts = Ros2Adapter(Ros2Config()).path(path_cdr(dense))
    assert pts[0].tolist() == [0.0, 0.0] and pts[-1].tolist() == [4.0, 0.0]
    assert np.all(np.hypot(*np.diff(pts, axis=0).T) >= SPACING_M - 1e-9) and len(pts) == 41
    shifted = Ros2Config(fixed_frames=(FixedFrame("map", "odom", 1.0, 2.0, math.pi / 2),))
    np.testing.assert_allclose(Ros2Adapter(shifted).path(path_cdr(dense, "map"))[-1], [1.0, 6.0],
                               atol=1e-12)  # fmt: skip
    ad = Ros2Adapter(Ros2Config())
    with pytest.raises(FrameRejected):
        ad.path(path_cdr(dense, "map"))
    for bad in ([[0.0, 0.0]], [[0.0, 0.0], [math.nan, 1.0]], [[0.0, 0.0], [1e9, 0.0]]):
        with pytest.raises(ValueError):
            ad.path(path_cdr(bad))


def test_a_longer_path_than_a_route_carries_is_subsampled_to_fit():
    from ohsn_common import messages as m
    from ohsn_common.ros2.path import thinned

    long = np.c_[np.linspace(0.0, 500.0, 10_001), np.zeros(10_001)]
    pts = thinned(long)
    assert (
        len(pts) <= m.MAX_ROUTE and pts[-1].tolist() == [500.0, 0.0] and pts[0].tolist() == [0, 0]
    )
