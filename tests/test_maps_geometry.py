"""The wall kernels: hand cases with known answers, and random cross-checks against
independent brute-force numpy references (dense sampling, 2x2 linear solves)."""

import math

import numpy as np
import pytest

from ohsn_common.maps.geometry import (
    EMPTY_WALLS,
    Walls,
    point_wall_distance,
    points_wall_distance,
    ray_wall_hits,
    segment_segment_distance,
    sight_blocked,
    swept_disc_hits,
)

# A unit square room's four walls, and one diagonal.
BOX = np.array([[0, 0, 1, 0], [1, 0, 1, 1], [1, 1, 0, 1], [0, 1, 0, 0]], dtype=float)


def ref_point_segment(p: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """Distance from p to each segment, by sampling 5001 points along it."""
    t = np.linspace(0.0, 1.0, 5001)[None, :, None]
    a, b = segs[:, None, :2], segs[:, None, 2:]
    pts = a + t * (b - a)
    return np.min(np.linalg.norm(pts - p, axis=2), axis=1)


def ref_segment_segment(a: np.ndarray, b: np.ndarray, seg: np.ndarray) -> float:
    """Distance between a-b and seg, sampling a-b densely and measuring each sample exactly."""
    t = np.linspace(0.0, 1.0, 4001)[:, None]
    pts = a + t * (b - a)
    c, d = seg[:2], seg[2:]
    v = d - c
    ll = max(float(v @ v), 1e-300)
    s = np.clip(((pts - c) @ v) / ll, 0.0, 1.0)[:, None]
    return float(np.min(np.linalg.norm(pts - (c + s * v), axis=1)))


def ref_ray(o: np.ndarray, ang: float, max_range: float, segs: np.ndarray) -> float:
    """First hit along the ray by solving o + t d = a + u (b - a) with numpy's linear solver."""
    d = np.array([math.cos(ang), math.sin(ang)])
    best = max_range
    for s in segs:
        a, b = s[:2], s[2:]
        m = np.column_stack([d, a - b])
        if abs(np.linalg.det(m)) < 1e-12:
            continue
        t, u = np.linalg.solve(m, a - o)
        if t >= 0 and 0 <= u <= 1:
            best = min(best, t)
    return best


def test_empty_walls_is_empty_and_answers_infinity():
    assert EMPTY_WALLS.empty
    assert EMPTY_WALLS.segments.shape == (0, 4)
    assert point_wall_distance(0.0, 0.0, EMPTY_WALLS.segments) == math.inf
    out = np.zeros(3)
    ray_wall_hits(0.0, 0.0, np.zeros(3), 7.0, EMPTY_WALLS.segments, out)
    assert np.all(out == 7.0)
    assert not swept_disc_hits(np.zeros(2), np.ones(2), 0.3, EMPTY_WALLS.segments)
    assert not sight_blocked(0, 0, 5, 5, EMPTY_WALLS.segments)
    assert EMPTY_WALLS.near(np.zeros(2), 10.0).shape == (0, 4)


def test_walls_are_read_only_and_checked():
    w = Walls(BOX, (BOX[:, :2].copy(),))
    assert not w.empty
    with pytest.raises(ValueError):
        w.segments[0, 0] = 5.0
    with pytest.raises(ValueError):
        w.polygons[0][0, 0] = 5.0
    with pytest.raises(ValueError, match="polygon"):
        Walls(BOX, (np.zeros((1, 2)),))


def test_point_distance_hand_cases():
    segs = BOX
    assert point_wall_distance(0.5, 0.5, segs) == pytest.approx(0.5)
    assert point_wall_distance(0.2, 0.5, segs) == pytest.approx(0.2)
    assert point_wall_distance(2.0, 2.0, segs) == pytest.approx(math.sqrt(2))  # nearest is a corner
    assert point_wall_distance(1.0, 0.3, segs) == 0.0  # on a wall
    # A zero-length segment is a point.
    dot = np.array([[3.0, 4.0, 3.0, 4.0]])
    assert point_wall_distance(0.0, 0.0, dot) == pytest.approx(5.0)


def test_near_returns_the_segments_within_the_radius():
    w = Walls(BOX)
    near = w.near(np.array([0.1, 0.5]), 0.2)
    assert near.tolist() == [[0.0, 1.0, 0.0, 0.0]]
    assert w.near(np.array([0.5, 0.5]), 0.5).shape == (4, 4)
    assert w.near(np.array([0.5, 0.5]), 0.49).shape == (0, 4)


def test_points_distance_matches_the_sampled_reference():
    rng = np.random.default_rng(1)
    segs = rng.uniform(-5, 5, (12, 4))
    pts = rng.uniform(-6, 6, (100, 2))
    out = np.empty(100)
    points_wall_distance(pts, segs, out)
    ref = np.array([ref_point_segment(p, segs).min() for p in pts])
    # The sampled reference is an upper bound within half a sample spacing (< 1.5e-3 m here).
    assert np.all(out <= ref + 1e-12)
    np.testing.assert_allclose(out, ref, atol=1.5e-3)


def test_swept_disc_hand_cases():
    wall = np.array([[0.0, -1.0, 0.0, 1.0]])  # the y axis from -1 to 1
    # Passing straight through the wall mid-step: both ends far away, still a hit.
    assert swept_disc_hits(np.array([-2.0, 0.0]), np.array([2.0, 0.0]), 0.1, wall)
    # Parallel, 0.5 away: a hit for r = 0.6, not for r = 0.5 (strict) or 0.4.
    p0, p1 = np.array([0.5, -3.0]), np.array([0.5, 3.0])
    assert swept_disc_hits(p0, p1, 0.6, wall)
    assert not swept_disc_hits(p0, p1, 0.5, wall)
    assert not swept_disc_hits(p0, p1, 0.4, wall)
    # Past the end of the wall: the nearest point is its end (0, 1), 1.0 from (0, 2) ... (1, 2).
    assert not swept_disc_hits(np.array([-1.0, 2.0]), np.array([1.0, 2.0]), 0.99, wall)
    assert swept_disc_hits(np.array([-1.0, 2.0]), np.array([1.0, 2.0]), 1.01, wall)
    # Standing still is a point query.
    p = np.array([0.3, 0.0])
    assert swept_disc_hits(p, p, 0.31, wall) and not swept_disc_hits(p, p, 0.29, wall)


def test_swept_disc_matches_the_sampled_segment_distance():
    rng = np.random.default_rng(2)
    checked = 0
    for _ in range(400):
        seg = rng.uniform(-3, 3, 4)
        a, b = rng.uniform(-3, 3, 2), rng.uniform(-3, 3, 2)
        r = rng.uniform(0.05, 1.0)
        ref = ref_segment_segment(a, b, seg)
        exact = segment_segment_distance(a[0], a[1], b[0], b[1], *seg)
        assert exact <= ref + 1e-12 and ref - exact < 5e-3
        if abs(ref - r) < 5e-3:
            continue  # too near the threshold for the sampled reference to decide
        assert swept_disc_hits(a, b, r, seg[None, :]) == (ref < r)
        checked += 1
    assert checked > 350


def test_rays_hand_cases():
    out = np.empty(4)
    angles = np.array([0.0, math.pi / 2, math.pi, -math.pi / 2])
    ray_wall_hits(0.25, 0.5, angles, 10.0, BOX, out)
    np.testing.assert_allclose(out, [0.75, 0.5, 0.25, 0.5], atol=1e-12)
    # Out of range: max_range.
    ray_wall_hits(0.25, 0.5, angles, 0.3, BOX, out)
    np.testing.assert_allclose(out, [0.3, 0.3, 0.25, 0.3], atol=1e-12)
    # A ray along a wall's own line stops at its nearer end; from on the wall, at once.
    wall = np.array([[2.0, 0.0, 3.0, 0.0]])
    one = np.empty(1)
    ray_wall_hits(0.0, 0.0, np.array([0.0]), 10.0, wall, one)
    assert one[0] == pytest.approx(2.0)
    ray_wall_hits(2.5, 0.0, np.array([math.pi]), 10.0, wall, one)
    assert one[0] == 0.0
    ray_wall_hits(0.0, 0.0, np.array([math.pi]), 10.0, wall, one)
    assert one[0] == 10.0


def test_rays_match_the_linear_solve_reference():
    rng = np.random.default_rng(3)
    segs = rng.uniform(-5, 5, (15, 4))
    for _ in range(20):
        o = rng.uniform(-4, 4, 2)
        angles = rng.uniform(-math.pi, math.pi, 16)
        out = np.empty(16)
        ray_wall_hits(o[0], o[1], angles, 8.0, segs, out)
        ref = [ref_ray(o, a, 8.0, segs) for a in angles]
        np.testing.assert_allclose(out, ref, atol=1e-9)


def test_sight_hand_cases():
    assert sight_blocked(0.5, 0.5, 1.5, 0.5, BOX)  # out of the room through a wall
    assert not sight_blocked(0.2, 0.2, 0.8, 0.8, BOX)  # inside the room
    assert sight_blocked(-1.0, 1.0, 1.0, -1.0, np.array([[0.0, 0.0, 1.0, 1.0]]))  # touches an end
    assert not sight_blocked(-1.0, 1.0, 1.0, 1.0, np.array([[0.0, 0.0, 0.0, 0.99]]))


def test_sight_matches_the_ray_reference():
    rng = np.random.default_rng(4)
    segs = rng.uniform(-5, 5, (6, 4))
    for _ in range(300):
        a, b = rng.uniform(-5, 5, 2), rng.uniform(-5, 5, 2)
        d = b - a
        length = float(np.hypot(*d))
        hit = ref_ray(a, math.atan2(d[1], d[0]), math.inf, segs)
        if abs(hit - length) < 1e-9:
            continue  # a wall exactly at b: either answer is fair
        assert sight_blocked(a[0], a[1], b[0], b[1], segs) == (hit < length)
