"""The Map message: a bounded window of walls around the robot, validated like every message."""

import msgpack
import numpy as np
import pytest

from ohsn_common import messages as m
from ohsn_common import topics
from ohsn_common.maps import window
from ohsn_common.maps.geometry import Walls
from ohsn_common.maps.window import cut_window, map_id


def grid_walls(n: int, spacing: float = 1.0) -> Walls:
    """n x n short walls on a square lattice (n² segments)."""
    xs = np.arange(n) * spacing
    x, y = np.meshgrid(xs, xs)
    segs = np.column_stack([x.ravel(), y.ravel(), x.ravel() + 0.5, y.ravel()])
    return Walls(segs)


def body(w: window.MapWindow, walls: Walls) -> dict:
    return {"t": 2.0, "map_id": map_id(walls), "cx": w.center[0], "cy": w.center[1],
            "radius": w.radius, "complete": w.complete, "segments": w.segments}  # fmt: skip


def test_the_schema_cap_is_the_window_cap_and_a_full_message_fits():
    assert window.MAX_SEGMENTS == m.MAX_SEGMENTS
    assert topics.MAP.schema is m.MAP and topics.BY_TOPIC["map/walls"] is topics.MAP
    walls = grid_walls(100)  # 10^4 segments
    w = cut_window(walls, np.array([50.3, 50.1]), radius=1e3)
    assert 0.99 * m.MAX_SEGMENTS < len(w.segments) <= m.MAX_SEGMENTS and not w.complete
    raw = m.encode(m.MAP, body(w, walls), 0, 0, "sim_source")
    assert len(raw) < m.MAX_PAYLOAD_BYTES / 4
    back = m.decode(raw, m.MAP)
    np.testing.assert_array_equal(back["segments"], w.segments)
    assert back["map_id"] == map_id(walls) and back.header.frame == "world"


def test_more_segments_than_the_cap_are_refused_both_ways():
    b = {"t": 0.0, "map_id": "x", "cx": 0.0, "cy": 0.0, "radius": 1.0, "complete": False,
         "segments": np.zeros((m.MAX_SEGMENTS + 1, 4))}  # fmt: skip
    with pytest.raises(m.DecodeError, match="exceeds the cap 4096"):
        m.encode(m.MAP, b, 0, 0, "x")
    ok = m.encode(m.MAP, b | {"segments": np.zeros((2, 4))}, 0, 0, "x")
    wire = msgpack.unpackb(ok, raw=False)
    wire["body"]["segments"]["shape"] = [2, 3]  # the wrong width
    with pytest.raises(m.DecodeError, match="dimension must be 4"):
        m.decode(msgpack.packb(wire, use_bin_type=True), m.MAP)


@pytest.mark.parametrize(("value", "needle"), [(np.nan, "NaN"), (1e9, "outside")])
def test_bad_coordinates_are_refused(value, needle):
    segs = np.zeros((2, 4))
    segs[1, 2] = value
    b = {"t": 0.0, "map_id": "x", "cx": 0.0, "cy": 0.0, "radius": 1.0, "complete": True,
         "segments": segs}  # fmt: skip
    with pytest.raises(m.DecodeError, match=needle):
        m.encode(m.MAP, b, 0, 0, "x")


def test_the_window_holds_every_segment_nearer_than_its_radius():
    rng = np.random.default_rng(0)
    x0, y0 = rng.uniform(0, 160, (2, 6400))
    x1 = x0 + rng.uniform(0.1, 2.0, 6400)
    walls = Walls(np.column_stack([x0, y0, x1, y0]))  # 6400 horizontal walls over 160 m
    c = np.array([40.3, 71.9])
    w = cut_window(walls, c, radius=20.0)
    # Brute force: distance from the centre to each segment (horizontal, y0 == y1).
    s = walls.segments
    px = np.clip(c[0], s[:, 0], s[:, 2])
    d = np.hypot(px - c[0], s[:, 1] - c[1])
    assert w.radius == 20.0 and not w.complete
    np.testing.assert_array_equal(w.segments, s[d < 20.0])
    # A window over the cap shrinks to the nearest MAX_SEGMENTS.
    big = cut_window(walls, c, radius=500.0)
    assert len(big.segments) <= m.MAX_SEGMENTS and big.radius < 500.0
    np.testing.assert_array_equal(big.segments, s[d < big.radius])
    assert np.sum(d < big.radius) == len(big.segments) and np.sum(d <= big.radius) > len(
        big.segments
    )


def test_a_new_window_is_cut_when_the_robot_moved_half_its_radius():
    walls = grid_walls(80, spacing=2.0)
    w = cut_window(walls, np.array([10.0, 10.0]), radius=20.0)
    assert not w.stale(np.array([19.9, 10.0])) and w.stale(np.array([20.1, 10.0]))
    small = grid_walls(3)
    whole = cut_window(small, np.zeros(2), radius=1.0)
    assert whole.complete and len(whole.segments) == 9 and not whole.stale(np.array([1e4, 0.0]))


def test_the_map_id_is_the_content():
    a, b = grid_walls(4), grid_walls(4)
    assert map_id(a) == map_id(b) and len(map_id(a)) == m.MAP_ID_CHARS
    assert map_id(grid_walls(4, spacing=1.01)) != map_id(a)
