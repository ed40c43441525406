"""The reachability bound (bench/reachable.py): what any robot could reach among robot-blind people."""

from __future__ import annotations

import numpy as np
import pytest

from ohsn_common.bench.reachable import (
    GRID_M,
    arrival_times,
    crowd_paths,
    first_arrival_s,
    grid_of,
)
from ohsn_common.errors import ConfigError
from ohsn_common.maps.geometry import Walls
from ohsn_common.sim.scenarios import load_scenario, make_episode

R = 0.3  # robot radius and person radius alike
DT = 0.25


def corridor(half_width: float = 1.5) -> Walls:
    return Walls(
        np.array([[-6.0, -half_width, 6.0, -half_width], [-6.0, half_width, 6.0, half_width]])
    )


def still_person(x: float, y: float, steps: int) -> tuple[np.ndarray, np.ndarray]:
    return np.tile([[x, y]], (steps + 1, 1, 1)), np.ones((steps + 1, 1), dtype=bool)


def arrive(walls: Walls, pos, present, margin: float, steps: int = 60) -> float | None:
    grid = grid_of(walls, np.array([-6.0, -1.5]), np.array([6.0, 1.5]), R)
    return first_arrival_s(grid, np.array([-4.0, 0.0]), np.array([4.0, 0.0]), 0.3, pos[: steps + 1],
                           present[: steps + 1], 2 * R + margin, 1.0, DT)  # fmt: skip


def test_an_empty_corridor_takes_the_straight_line_at_top_speed():
    pos, present = np.zeros((61, 0, 2)), np.zeros((61, 0), dtype=bool)
    t = arrive(corridor(), pos, present, 0.0)
    assert t is not None
    assert 7.7 - 2 * GRID_M <= t <= 7.7 + DT  # 8 m less the 0.3 m tolerance, at 1 m/s


def test_someone_standing_in_the_middle_leaves_room_for_a_margin_up_to_the_gap():
    # Beside a person at the centre, a robot centre may be 0.6 + margin from theirs and 0.3
    # from the wall at 1.5: room for margins up to 0.6 m.
    pos, present = still_person(0.0, 0.0, 60)
    assert arrive(corridor(), pos, present, 0.5) is not None
    assert arrive(corridor(), pos, present, 0.7) is None


def test_the_detour_round_someone_costs_time_and_a_closed_corridor_is_never_passed():
    pos, present = still_person(0.0, 0.0, 60)
    straight = arrive(corridor(), np.zeros((61, 0, 2)), np.zeros((61, 0), bool), 0.5)
    around = arrive(corridor(), pos, present, 0.5)  # round a 1.1 m circle: 0.3 m longer
    assert straight is not None and around is not None and around >= straight + 0.25
    narrow = corridor(half_width=0.55)  # a 1.1 m corridor: no passing a person in it
    assert arrive(narrow, pos, present, 0.0) is None


def test_the_robot_waits_for_someone_blocking_a_lane_until_they_step_aside():
    # A lane where the robot's centre keeps |y| <= 0.3 (the grid's edge); someone stands in it
    # at x = 0 for 6 s, then walks off sideways at 1 m/s (or never).
    steps = 60
    lane = grid_of(Walls(np.zeros((0, 4))), np.array([-6.0, -0.3]), np.array([6.0, 0.3]), R)
    pos = np.zeros((steps + 1, 1, 2))
    t = np.arange(steps + 1) * DT
    pos[:, 0, 1] = np.maximum(t - 6.0, 0.0)
    start, goal = np.array([-4.0, 0.0]), np.array([4.0, 0.0])
    present = np.ones((steps + 1, 1), bool)
    waited = first_arrival_s(lane, start, goal, 0.3, pos, present, 2 * R, 1.0, DT)
    assert waited is not None
    # Past x = 0 once they are 0.3 m up (t = 6.3 s, the robot at y = -0.3), 3.7 m to go
    assert 6.3 + 3.7 - 0.5 < waited < 6.3 + 3.7 + 0.5
    stays = np.zeros((steps + 1, 1, 2))
    assert first_arrival_s(lane, start, goal, 0.3, stays, present, 2 * R, 1.0, DT) is None


def test_crowds_that_see_the_robot_are_refused_and_blind_ones_are_stepped_without_it():
    with pytest.raises(ConfigError, match="cooperative"):
        crowd_paths(make_episode(load_scenario("mid"), 0, 0), 4)
    ep = make_episode(load_scenario("pedestrian_overtaking"), 4100, 0)
    pos, present = crowd_paths(ep, 8)
    assert pos.shape == (9, 3, 2) and present.all()
    assert np.all(pos[-1, :, 0] - pos[0, :, 0] > 1.0)  # they run along the corridor
    # The episode's own crowd is untouched: a method run afterwards meets the same people.
    assert np.array_equal(ep.crowd.pos, make_episode(ep.scenario, 4100, 0).crowd.pos)


def test_a_fast_crowd_from_behind_is_passable_touching_but_not_with_a_wide_margin():
    ep = make_episode(load_scenario("pedestrian_overtaking"), 4100, 0)
    touching, wide = arrival_times(ep, [0.0, 0.3])
    assert touching is not None and wide is None
