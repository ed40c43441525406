"""Worlds with walls: routes, wall collisions, wall occlusion, the new metrics, the suite."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ohsn_common.errors import ConfigError
from ohsn_common.maps.geometry import Walls
from ohsn_common.maps.route import in_solid, is_free, route_graph
from ohsn_common.sim.buildings import is_building
from ohsn_common.sim.config import Scenario
from ohsn_common.sim.layout import FlowConfig, LayoutConfig
from ohsn_common.sim.metrics import EpisodeRecord, summarize
from ohsn_common.sim.routed import count_wall_contacts
from ohsn_common.sim.scenarios import BUILTIN, SUITES, load_scenarios, make_episode
from ohsn_common.sim.sensor import visible_mask_walls
from ohsn_common.sim.world import World
from ohsn_common.state import Command

DOOR = Walls(np.array([[-5.0, 0.0, -0.5, 0.0], [0.5, 0.0, 5.0, 0.0]]))


def test_route_through_a_door_is_near_the_true_shortest_path():
    g = route_graph(DOOR, 0.3)
    a, b = np.array([-3.0, -3.0]), np.array([-2.0, 3.0])
    wps = g.route(a, b)
    assert wps is not None and np.allclose(wps[-1], b)
    # Lower bound: via the door's left jamb, 0.3 m off it; the route may not be shorter,
    # and the octagon's slack keeps it within a few cm.
    jamb = np.array([-0.5, 0.0])
    lower = np.hypot(*(jamb - a)) + np.hypot(*(b - jamb))
    length = g.length(a, b)
    assert lower - 1e-9 <= length <= lower + 0.6
    for p, q in zip(np.vstack([a, wps[:-1]]), wps):
        assert g.clear(p, q)


def test_unreachable_goal_has_no_route_and_solids_are_not_free():
    box = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    edges = np.hstack([box, np.roll(box, -1, axis=0)])
    walls = Walls(edges, (box,))
    g = route_graph(walls, 0.3)
    assert g.route(np.array([-3.0, 0.0]), np.array([0.0, 0.0])) is None
    assert in_solid(np.array([0.0, 0.0]), walls)
    assert not is_free(np.array([0.0, 0.0]), walls, 0.3)
    assert is_free(np.array([-3.0, 0.0]), walls, 0.3)
    assert math.isfinite(g.length(np.array([-3.0, 0.0]), np.array([3.0, 0.0])))


def test_the_robot_route_by_one_search_from_the_goal_is_as_short_as_all_pairs():
    """`route_to` (one Dijkstra from the goal, what a robot's growing map uses) against
    `route` (all pairs, the simulated people's): the same length in the suite's room with
    pillars, round its blind corner and through its door, each leg clear, and None exactly where `route` has none."""
    from ohsn_common.maps.load import walls_of
    from ohsn_common.sim.scenarios import SUITE_DIR, load_scenario

    rng = np.random.default_rng(3)
    for name in ("pillars_room", "blind_corner", "doorway"):
        walls = walls_of(load_scenario(str(SUITE_DIR / f"{name}.toml")).map)
        g = route_graph(walls, 0.4)
        lo, hi = (
            walls.segments.reshape(-1, 2).min(axis=0),
            walls.segments.reshape(-1, 2).max(axis=0),
        )
        pts = [p for p in rng.uniform(lo, hi, (200, 2)) if is_free(p, walls, 0.4)][:30]
        for a, b in zip(pts[:15], pts[15:]):
            ref, got = g.route(a, b), g.route_to(a, b)
            assert (ref is None) == (got is None), name
            if ref is None:
                continue
            length = lambda w, a=a: float(np.sum(np.hypot(*np.diff(np.vstack([a, w]), axis=0).T)))  # noqa: E731
            assert length(got) == pytest.approx(length(ref), abs=1e-9), name
            for p, q in zip(np.vstack([a, got[:-1]]), got):
                assert g.clear(p, q)
            assert np.array_equal(g.route_to(a, b), got)  # the cached tree: the same answer


def test_a_wall_hides_the_person_behind_it():
    pos = np.array([[3.0, 0.0]])
    args = (np.zeros(2), 0.0, pos, np.array([0.3]), np.ones(1, bool), 5.0, 2 * math.pi, 720)
    assert visible_mask_walls(*args, np.zeros((0, 4)))[0]
    wall = np.array([[1.5, -1.0, 1.5, 1.0]])
    assert not visible_mask_walls(*args, wall)[0]
    aside = np.array([[1.5, 1.0, 1.5, 2.0]])  # a wall off the line of sight hides nothing
    assert visible_mask_walls(*args, aside)[0]


def corridor() -> Scenario:
    sc = load_scenarios("buildings")[0]
    assert sc.name == "corridor_frontal"
    return sc


def test_driving_into_a_wall_is_a_wall_collision_counted_apart():
    sc = corridor()
    ep = make_episode(sc, 0, 0)
    ep.robot_start[2] = math.pi / 2  # face the corridor's wall
    world = World(ep)
    assert world.observe().walls.shape[0] > 0  # the robot knows the walls near it
    info = None
    for _ in range(20):
        info = world.step(Command(1.0, 0.0))
        if info.done:
            break
    assert info is not None and info.wall_collision and info.outcome == "wall_collision"
    assert world.wall_distance() < 0.5  # it stopped at the wall, not somewhere else


def _rec(outcome: str, path: float, short: float, t: float, personal: int = 0) -> EpisodeRecord:
    return EpisodeRecord(
        "m", "s", 0, 0, outcome, t, path, 40, 0, 0, None, 0,
        shortest_path_m=short, shortest_time_s=short / 1.0, personal_steps=personal,
    )  # fmt: skip


def test_spl_time_ratio_wall_cr_and_personal_space():
    recs = [
        _rec("success", 12.0, 10.0, 15.0, personal=10),
        _rec("success", 8.0, 10.0, 10.0),  # shorter than l (goal tolerance): capped at 1
        _rec("wall_collision", 3.0, 10.0, 3.0),
        _rec("collision", 3.0, 10.0, 3.0),
    ]
    s = summarize(recs)
    assert s["spl"] == pytest.approx((10 / 12 + 1.0) / 4)
    assert s["time_ratio"] == pytest.approx((1.5 + 1.0) / 2)
    assert s["wall_cr"] == 0.25 and s["cr"] == 0.25
    assert s["personal_space"] == pytest.approx(1 - (10 / 40) / 4)


def test_suite_scenarios_draw_free_starts_and_goals():
    names = [sc.name for sc in load_scenarios("buildings")]
    assert names == list(SUITES["buildings"])
    for sc in load_scenarios("buildings"):
        ep = make_episode(sc, 0, 1)
        r = sc.robot.radius
        assert is_free(ep.robot_start[:2], ep.walls, r) and is_free(ep.goal, ep.walls, r)
        assert ep.shortest_m >= float(np.hypot(*(ep.goal - ep.robot_start[:2]))) - 1e-9
        for p in ep.crowd.pos:
            assert is_free(p, ep.walls, sc.humans.radius)


def test_the_open_plane_is_no_building_and_impossible_regions_fail_in_one_line():
    assert not any(is_building(sc) for sc in BUILTIN.values())
    sc = corridor()
    inside = dataclasses.replace(
        sc.layout, robot_start=(-8.0, 1.4, -7.0, 1.6), robot_goal=sc.layout.robot_goal
    )
    with pytest.raises(ConfigError, match=r"robot_start .* no free place"):
        make_episode(dataclasses.replace(sc, layout=inside), 0, 0)
    with pytest.raises(ValueError, match="start box and a goal box"):
        LayoutConfig(flows=(FlowConfig(count=1),))


def test_people_follow_routes_through_the_door_and_never_touch_a_wall():
    sc = next(s for s in load_scenarios("buildings") if s.name == "doorway")
    ep = make_episode(sc, 0, 0)
    crowd = ep.crowd
    side0 = np.sign(crowd.pos[:, 0])
    crossed = np.zeros(crowd.n, dtype=bool)
    contacts = 0
    away = np.array([50.0, 50.0])  # the robot out of the way: people only
    for _ in range(120):
        p0 = crowd.pos.copy()
        crowd.step(away, np.zeros(2))
        contacts += count_wall_contacts(
            p0, crowd.pos, crowd.radius, crowd.present, ep.walls.segments
        )
        crossed |= np.sign(crowd.pos[:, 0]) != side0
    # Everyone's goal is in the other room: ORCA alone would press them against the wall.
    assert crossed.all()
    assert contacts == 0


def test_the_buildings_table_has_one_table_per_scenario_and_marks_learned_rows():
    from ohsn_common.bench.buildings_report import buildings_tables

    rows = []
    for method, scenario in (("orca", "a"), ("dsrnn", "a"), ("orca", "b")):
        recs = [_rec("success", 12.0, 10.0, 15.0), _rec("wall_collision", 3.0, 10.0, 3.0)]
        for r in recs:
            r.method, r.scenario = method, scenario
        rows.append(summarize(recs))
    text = buildings_tables(rows)
    assert text.count("### ") == 2 and "### a" in text and "### b" in text
    assert "| dsrnn (trained in the open plane) |" in text
    assert "| orca | 2 | 50.0 (9.5–90.5) | 0.0 | 50.0 (9.5–90.5) |" in text


def test_social_force_is_pushed_off_a_wall_and_orca_robot_stays_off_it():
    from ohsn_common.baselines.orca_robot import OrcaRobot
    from ohsn_common.baselines.social_force import SocialForceConfig, wall_force

    wall = np.array([[-5.0, 0.0, 5.0, 0.0]])
    f = wall_force(np.array([0.0, 0.5]), wall, 0.3, SocialForceConfig())
    assert f[1] > 0 and abs(f[0]) < 1e-9
    # The ORCA robot drives along a corridor to a goal beyond a wall end; it never touches it.
    sc = corridor()
    ep = make_episode(sc, 0, 3)
    world, robot = World(ep), OrcaRobot(sc)
    while not world.done:
        world.step(robot.act(world.robot, world.goal, world.observe()))
    assert world.outcome != "wall_collision"


def test_the_success_figure_takes_a_perfect_cell(tmp_path):
    # Wilson's upper end at 100 % comes out as 0.9999999999999999: a negative error bar once.
    from ohsn_common.bench.figures import plot_success_rates

    rows = [{"method": "ours", "scenario": "intersection", "sr": 1.0,
             "sr_ci95": [0.963, 0.9999999999999999]},
            {"method": "stay", "scenario": "intersection", "sr": 0.0,
             "sr_ci95": [1e-17, 0.037]}]  # fmt: skip
    plot_success_rates(rows, tmp_path / "sr.png")
    assert (tmp_path / "sr.png").stat().st_size > 0
