"""Ray-cast sensing: range, field of view, occlusion."""

import math

import numpy as np

from ohsn_common.sim.sensor import visible_mask


def vis(humans, origin=(0.0, 0.0), heading=0.0, fov=2 * math.pi, rng=5.0, present=None, r=0.3):
    pos = np.array(humans, float).reshape(-1, 2)
    n = len(pos)
    present = np.ones(n, bool) if present is None else np.array(present, bool)
    return visible_mask(
        np.array(origin, float), heading, pos, np.full(n, r), present, rng, fov, 720
    )


def test_in_range_visible_out_of_range_not():
    assert vis([[2, 0], [0, 4.9], [5.2, 0]]).tolist() == [True, True, False]


def test_person_behind_another_is_occluded():
    # (4, 0) is fully hidden behind (2, 0); (4, 1.5) is off to the side and seen.
    assert vis([[2, 0], [4, 0], [4, 1.5]]).tolist() == [True, False, True]


def test_partially_occluded_person_is_visible():
    # Shifted so some rays graze past the occluder's edge.
    assert vis([[2, 0], [4, 0.75]]).tolist() == [True, True]


def test_field_of_view_limits_sight():
    fov = math.radians(90)
    m = vis([[2, 0], [-2, 0], [0, 2]], heading=0.0, fov=fov)
    assert m.tolist() == [True, False, False]


def test_absent_people_neither_seen_nor_occluding():
    m = vis([[2, 0], [4, 0]], present=[False, True])
    assert m.tolist() == [False, True]


def test_ray_wraparound_at_minus_pi():
    # A person straddling the -pi/pi seam is still seen.
    assert vis([[-3, 0.0]]).tolist() == [True]
