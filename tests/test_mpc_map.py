"""The MPC service among walls: it takes the walls from the Map message (untrusted: a bad one
is counted and dropped), plans among those near the robot as the in-process planner does on the
observation's walls, and stops when its window no longer covers the robot."""

from dataclasses import replace

import numpy as np

from ohsn_common import bodies
from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.interfaces.fallback import FallbackConfig
from ohsn_common.maps.geometry import Walls
from ohsn_common.maps.window import cut_window, map_id
from ohsn_common.mpc.config import MpcConfig
from ohsn_common.mpc.planner import Planner
from ohsn_common.sim.config import RobotConfig
from ohsn_common.tracking.config import TrackFilterConfig
from services.mpc.core import MpcNode
from services.mpc.loop import MpcLoop
from services.track_filter import FilteredTracks
from tests.fake_runtime import FakeRuntime

# A wall across the way from (0, 0) to the goal (6, 0), open above y = 2; a far wall that is
# out of the robot's reach (it must not reach the planner).
WALLS = Walls(np.array([[3.0, -4.0, 3.0, 2.0], [30.0, -5.0, 30.0, 5.0]]))
GOAL = {"x": 6.0, "y": 0.0, "ttl_s": 60.0}
EMPTY = {"ids": np.zeros(0, np.int64), "pos": np.zeros((0, 2)), "vel": np.zeros((0, 2))}


def msg(schema, body, seq=0):
    return m.decode(m.encode(schema, body, seq, 0, "test"), schema)


def map_body(walls=WALLS, center=(0.0, 0.0), radius=20.0, max_segments=4096, **kw):
    win = cut_window(walls, np.array(center), radius, max_segments)
    body = {"t": 0.0, "map_id": map_id(walls), "cx": win.center[0], "cy": win.center[1],
            "radius": win.radius, "complete": win.complete, "segments": win.segments}  # fmt: skip
    return body | kw


def odom(t, x=0.0, y=0.0):
    return {"t": t, "x": x, "y": y, "theta": 0.0, "v": 0.0, "omega": 0.0}


def planner():
    return Planner(RobotConfig(), 0.3, MpcConfig())


def test_the_node_plans_among_the_map_walls_as_the_in_process_planner_does():
    node = MpcNode(planner(), 6, FallbackConfig())
    assert node.take_map(msg(m.MAP, map_body())) == ""
    tracks, od = msg(m.TRACKS, {"t": 0.25} | EMPTY, 3), msg(m.ODOMETRY, odom(0.25))
    goal = msg(m.GOAL, GOAL)
    d = node.decide(tracks, od, goal, None, None, 10.0, lockstep=False)
    # In process: the observation's walls are the world's within sensor range + 1 m (6 m).
    inproc = planner()
    obs = FilteredTracks(TrackFilterConfig()).of(tracks, od)
    obs = replace(obs, walls=WALLS.near(np.zeros(2), 6.0))
    p = bodies.coop_for(obs, None)
    r = inproc.step(bodies.robot_of(od), bodies.goal_of(goal), obs, p, 6).result
    assert (d.cmd["v"], d.cmd["omega"]) == (r.command.v, r.command.omega)
    np.testing.assert_array_equal(node.planner.known.segments, WALLS.segments[:1])
    # ... and the walls change the plan: it heads for the gap (left), not through the wall.
    blind = MpcNode(planner(), 6, FallbackConfig()).decide(tracks, od, goal, None, None, 10.0,
                                                          lockstep=False)  # fmt: skip
    assert d.cmd["omega"] > 0.1 and abs(blind.cmd["omega"]) < 1e-3


def stack(until=3.0):
    rt = FakeRuntime("mpc", until=until)
    node = MpcNode(planner(), 6, FallbackConfig())
    loop = MpcLoop(rt, node, rt.robot_id, lockstep=False, rehearse=False)
    rt.at(0.1, tp.GOAL, m.GOAL, GOAL, source="operator")
    return rt, loop


def perceive(rt, at, seq, x=0.0):
    rt.at(at, tp.ODOM, m.ODOMETRY, odom(at, x), source="sim_source")
    rt.at(at, tp.TRACKS, m.TRACKS, {"t": at} | EMPTY, seq=seq, source="sim_source")


def cmds(rt, at):
    """The commands answering the Tracks sent at these times (not the blind stops between)."""
    return [c for t, c in rt.published(tp.CMD_VEL, m.VELOCITY_CMD) if t in at and c["t"] == t]


def test_bad_map_messages_are_counted_and_dropped_and_the_last_good_window_stays():
    rt, loop = stack(until=0.6)  # before tracks go stale (no blind stops)
    rt.at(0.2, tp.MAP, m.MAP, map_body(), source="sim_source")
    rt.at(0.3, tp.MAP, m.MAP, map_body(map_id="not-a-hash"), source="sim_source")
    rt.at(0.4, tp.MAP, m.MAP, map_body(complete=False, radius=0.0), source="sim_source")
    rt.bus.put_raw(tp.key(rt.robot_id, tp.MAP), b"\x00garbage")  # not even msgpack
    for k, at in enumerate((0.25, 0.35, 0.45)):
        perceive(rt, at, k)
    loop.run()
    assert rt.counters["maps"] == 1 and rt.counters["map_rejected"] == 2
    assert loop.node.map is not None and loop.node.map.map_id == map_id(WALLS)
    answers = cmds(rt, (0.25, 0.35, 0.45))
    assert len(answers) == 3 and all(c["mode"] != "stopped" for c in answers)


def test_a_window_that_no_longer_covers_the_robot_stops_it():
    rt, loop = stack()
    # A partial window of 8 m around the origin: complete within 8 m of it. The robot at x = 1
    # has its 6 m reach inside; at x = 3 it does not.
    rt.at(0.2, tp.MAP, m.MAP, map_body(radius=8.0, max_segments=1), source="sim_source")
    perceive(rt, 0.25, 0, x=1.0)
    perceive(rt, 0.5, 1, x=3.0)
    loop.run()
    first, second = cmds(rt, (0.25, 0.5))
    assert first["mode"] != "stopped" and first["v"] > 0.0
    assert second["mode"] == "stopped" and (second["v"], second["omega"]) == (0.0, 0.0)
    assert rt.counters["stale_map"] == 1


def test_a_withheld_map_stops_a_robot_that_is_among_walls_until_one_comes():
    """`mpc.map_required` (set for a simulated world with walls, or by a robot's profile):
    before any Map message every Tracks is answered with a stop (counted `stale_map`), from the
    first Map on the robot plans; without the setting, no map is the open plane."""
    from ohsn_common.params import ServiceParams, for_scenario
    from ohsn_common.sim.scenarios import load_scenario

    assert for_scenario(ServiceParams(), load_scenario("doorway")).mpc.map_required
    assert not for_scenario(ServiceParams(), load_scenario("mid")).mpc.map_required
    rt = FakeRuntime("mpc", until=1.0)
    node = MpcNode(Planner(RobotConfig(), 0.3, replace(MpcConfig(), map_required=True)), 6,
                   FallbackConfig())  # fmt: skip
    loop = MpcLoop(rt, node, rt.robot_id, lockstep=False, rehearse=False)
    rt.at(0.1, tp.GOAL, m.GOAL, GOAL, source="operator")
    perceive(rt, 0.25, 0)
    rt.at(0.4, tp.MAP, m.MAP, map_body(), source="sim_source")
    perceive(rt, 0.5, 1)
    loop.run()
    before, after = cmds(rt, (0.25, 0.5))
    assert before["mode"] == "stopped" and (before["v"], before["omega"]) == (0.0, 0.0)
    assert after["mode"] != "stopped" and rt.counters["stale_map"] >= 1
    rt, loop = stack(until=0.4)  # the default: no map is the open plane
    perceive(rt, 0.25, 0)
    loop.run()
    assert cmds(rt, (0.25,))[0]["mode"] != "stopped"


def test_walls_through_the_robot_brake_it_and_crash_nothing():
    # Valid as a message, absurd as a map: walls through the robot, and a zero-length segment.
    absurd = Walls(np.array([[-1.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 1.0], [0.1, 0.1, 0.1, 0.1]]))
    node = MpcNode(planner(), 6, FallbackConfig())
    assert node.take_map(msg(m.MAP, map_body(absurd))) == ""
    for k in range(3):
        t = 0.25 * (k + 1)
        tracks, od = msg(m.TRACKS, {"t": t} | EMPTY, k), msg(m.ODOMETRY, odom(t))
        d = node.decide(tracks, od, msg(m.GOAL, GOAL), None, None, 10.0, lockstep=False)
        assert (d.cmd["v"], d.cmd["omega"]) == (0.0, 0.0) and d.cmd["mode"] == "fallback"


def test_bench_mpc_among_walls_hands_the_mpc_the_walls_and_ipopt_the_same_problem():
    """`ohsn bench-mpc --scenario pillars_room`: states from that room, the walls near the robot
    in every solve as hard rows, IPOPT given the same walls exactly; no solver failure, and the
    QP's planned positions stay clear of the walls (the wall margin may be eaten by at most the
    linearisation's few centimetres, never the robot's radius)."""
    from ohsn_common.mpc.benchmark import bench_mpc
    from ohsn_common.sim.scenarios import load_scenario

    res = bench_mpc([6], 12, 2, 0, False, None, load_scenario("pillars_room"))
    row = res["rows"][0]
    assert res["scenario"] == "pillars_room" and row["solver_failures"] == 0
    assert row["mean_walls_near"] > 0
    assert row["ipopt_compared"] >= 1, row
    for key in ("qp_wall_clearance_min_m", "fs_qp_wall_clearance_min_m"):
        if key in row:
            assert row[key] > -MpcConfig().wall_margin, row
    assert res["full_step"][0]["total"]["median_ms"] > 0


ROUTE = {"points": np.array([[0.0, 0.0], [1.0, 2.5], [5.0, 2.5], [6.0, 0.0]]), "ttl_s": 60.0}


def test_a_route_from_outside_is_followed_while_it_ends_at_the_goal():
    """Nav2's Path (as a Route message): in the open plane the robot heads along it, not
    straight for the goal; a route that ends elsewhere, expired or of one point is not used."""
    routes = {"nav2": ROUTE, "elsewhere": ROUTE | {"points": ROUTE["points"] + [0.0, 3.0]},
              "one_point": ROUTE | {"points": ROUTE["points"][:1]}}  # fmt: skip
    omegas = {}
    for name, body in [("none", None), *routes.items()]:
        rt, loop = stack(until=0.5)
        if body is not None:
            rt.at(0.15, tp.ROUTE, m.ROUTE, body, source="ros2_bridge")
        perceive(rt, 0.25, 0)
        loop.run()
        (c,) = cmds(rt, (0.25,))
        omegas[name] = c["omega"]
        if name == "one_point":
            assert rt.counters["rejected"] >= 1
    assert omegas["nav2"] > 0.1, omegas  # left, towards (1, 2.5)
    for name in ("elsewhere", "one_point"):
        assert omegas[name] == omegas["none"], omegas  # exactly as without a route
