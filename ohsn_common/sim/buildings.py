"""Episodes among walls: the scenario's map (and random rooms), starts and goals in free space,
people in flows or on the circle, each with a route (docs/buildings.md).

Only scenarios with a map or a [layout] come here (`is_building`); the open plane
keeps its own draw in scenarios.py, untouched, so its episodes stay bit-identical.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from ohsn_common.errors import ConfigError
from ohsn_common.maps.geometry import EMPTY_WALLS, Walls
from ohsn_common.maps.route import RouteGraph, is_free, route_graph
from ohsn_common.sim.config import Scenario
from ohsn_common.sim.layout import LayoutConfig, RoomsConfig
from ohsn_common.sim.orca_obstacles import ObstacleVertices, obstacle_vertices
from ohsn_common.sim.routed import RoutedCrowd, draw_in_box

if TYPE_CHECKING:
    from ohsn_common.sim.scenarios import Episode

DRAWS = 2000  # tries for one free start or goal
ROUTE_MARGIN = 0.05  # m people's routes keep from walls beyond ORCA's radius + safety_space


def is_building(sc: Scenario) -> bool:
    return sc.layout != LayoutConfig() or not sc.map.empty


def base_walls(sc: Scenario) -> Walls:
    m = sc.map
    if m.empty:
        return EMPTY_WALLS
    from ohsn_common.maps.load import walls_of

    w = walls_of(m)
    # walls_of lists the table's free segments among the edges only; RVO2 (the humans' ORCA)
    # needs each as a two-vertex obstacle too (docs/buildings.md).
    lines = tuple(np.asarray(s, dtype=float).reshape(2, 2) for s in m.segments)
    return Walls(w.segments, (*w.polygons, *lines)) if lines else w


def rectangle(cx: float, cy: float, w: float, h: float, angle: float = 0.0) -> np.ndarray:
    """A solid (counter-clockwise) rectangle centred at (cx, cy)."""
    c, s = math.cos(angle), math.sin(angle)
    local = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) * 0.5
    return local @ np.array([[c, s], [-s, c]]) + np.array([cx, cy])


def square_border(half: float) -> np.ndarray:
    """A clockwise square around the free space."""
    return np.array([[-half, -half], [-half, half], [half, half], [half, -half]], dtype=float)


def random_rooms(rc: RoomsConfig, rng: np.random.Generator) -> list[np.ndarray]:
    """CrowdNav_HEIGHT's random rectangles (and border), from this episode's stream."""
    count = max(0, round(rng.normal(rc.n, rc.n_std))) if rc.n_std > 0 else rc.n
    polys = []
    for _ in range(count):
        w, h = np.clip(np.abs(rng.normal(rc.size, rc.size_std, 2)), rc.min_size, rc.max_size)
        cx, cy = rng.uniform(-rc.spread, rc.spread, 2)
        polys.append(rectangle(cx, cy, w, h, rng.uniform(0.0, math.pi)))
    if rc.border > 0:
        polys.append(square_border(rc.border))
    return polys


def combine(walls: Walls, polygons: list[np.ndarray]) -> Walls:
    if not polygons:
        return walls
    edges = [np.hstack([p, np.roll(p, -1, axis=0)]) for p in polygons]
    segs = np.vstack([walls.segments, *edges])
    return Walls(segs, (*walls.polygons, *polygons))


_CACHE: dict[tuple[bytes, float], Any] = {}


def _cached(walls: Walls, r: float, build: Callable[[], Any]) -> Any:
    """Per-world objects (route graphs, ORCA obstacles), shared by every episode of a map."""
    key = (walls.segments.tobytes() + b"".join(p.tobytes() for p in walls.polygons), r)
    hit = _CACHE.get(key)
    if hit is None:
        if len(_CACHE) >= 96:  # random rooms: a new world each episode
            _CACHE.pop(next(iter(_CACHE)))
        hit = _CACHE[key] = build()
    return hit


def graph_of(walls: Walls, r: float) -> RouteGraph:
    """The route graph of `walls` for a disc of radius r."""
    graph: RouteGraph = _cached(walls, r, lambda: route_graph(walls, r))
    return graph


def obstacles_of(walls: Walls) -> ObstacleVertices:
    """RVO2's obstacle vertices of `walls` (r = -1 keys them apart from the graphs)."""
    obst: ObstacleVertices = _cached(walls, -1.0, lambda: obstacle_vertices(walls.polygons))
    return obst


def _free_point(
    rng: np.random.Generator,
    box: tuple[float, ...],
    walls: Walls,
    r: float,
    what: str,
    sc: Scenario,
) -> np.ndarray:
    for _ in range(DRAWS):
        p = draw_in_box(rng, box)
        if is_free(p, walls, r):
            return p
    raise ConfigError(
        f"{sc.name}: {what} {list(box)} has no free place for a disc of radius {r:.2f} m "
        "(every draw is inside or too near a wall)"
    )


def draw_robot(
    sc: Scenario, rng: np.random.Generator, walls: Walls, graph: RouteGraph
) -> tuple[np.ndarray, np.ndarray, float]:
    """Robot start and goal in free space, the goal reachable; and the shortest path length."""
    lay, sp = sc.layout, sc.spawn
    r = sc.robot.radius + lay.clearance
    arena = (-sp.arena_half, -sp.arena_half, sp.arena_half, sp.arena_half)
    start_box = lay.robot_start or arena
    goal_box = lay.robot_goal or arena
    min_dist = 0.0 if lay.robot_start else sp.min_start_goal_dist
    for _ in range(DRAWS):
        start = _free_point(rng, start_box, walls, r, "layout.robot_start", sc)
        goal = _free_point(rng, goal_box, walls, r, "layout.robot_goal", sc)
        if np.hypot(*(goal - start)) < max(min_dist, sc.robot.goal_tolerance):
            continue
        length = graph.length(start, goal)
        if math.isfinite(length):
            return start, goal, length
    raise ConfigError(
        f"{sc.name}: the robot's goal region cannot be reached from its start region "
        "(no route for its disc); widen the passage or move the regions"
    )


def _human_slots(sc: Scenario) -> list[int]:
    """The flow of each person in order (-1: the circle crossing)."""
    if not sc.layout.flows:
        return [-1] * sc.humans.count
    return [f for f, flow in enumerate(sc.layout.flows) for _ in range(flow.count)]


def _human_pair(
    sc: Scenario, rng: np.random.Generator, f: int, walls: Walls, graph: RouteGraph
) -> tuple[np.ndarray, np.ndarray] | None:
    r = sc.humans.radius + sc.layout.clearance
    if f < 0:
        a = rng.uniform(0.0, 2.0 * math.pi)
        ring = np.array([math.cos(a), math.sin(a)]) * sc.spawn.circle_radius
        p = ring + rng.uniform(-sc.spawn.noise, sc.spawn.noise, 2)
        g = -ring + rng.uniform(-sc.spawn.noise, sc.spawn.noise, 2)
    else:
        flow = sc.layout.flows[f]
        p, g = draw_in_box(rng, flow.start), draw_in_box(rng, flow.goal)
    if not (is_free(p, walls, r) and is_free(g, walls, r)):
        return None
    return (p, g) if graph.route(p, g) is not None else None


PLACE_RESTARTS = 20  # a sequential placement can box itself in: start it over


def _place(
    sc: Scenario,
    rng: np.random.Generator,
    walls: Walls,
    graph: RouteGraph,
    slots: list[int],
    robot: tuple[np.ndarray, np.ndarray],
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Starts and goals of every person: free, reachable, apart from each other and the robot."""
    hc, sp = sc.humans, sc.spawn
    need, need_robot = 2 * hc.radius + sp.clearance, hc.radius + sc.robot.radius + sp.clearance
    for _restart in range(PLACE_RESTARTS):
        starts: list[np.ndarray] = []
        goals: list[np.ndarray] = []
        for f in slots:
            for _ in range(DRAWS // PLACE_RESTARTS):
                pair = _human_pair(sc, rng, f, walls, graph)
                if pair is None:
                    continue
                p, g = pair
                if (
                    all(np.hypot(*(p - q)) >= need for q in starts)
                    and all(np.hypot(*(g - q)) >= need for q in goals)
                    and min(np.hypot(*(p - robot[0])), np.hypot(*(p - robot[1]))) >= need_robot
                ):
                    starts.append(p)
                    goals.append(g)
                    break
            else:
                break
        if len(starts) == len(slots):
            return starts, goals
    raise ConfigError(
        f"{sc.name}: cannot place {len(slots)} people in free space in their start and goal "
        "regions without overlap; use fewer people or larger regions"
    )


def draw_humans(
    sc: Scenario,
    rng: np.random.Generator,
    walls: Walls,
    start: np.ndarray,
    goal: np.ndarray,
    humans_ss: np.random.SeedSequence,
) -> RoutedCrowd:
    hc = sc.humans
    graph = graph_of(walls, hc.radius + sc.orca.safety_space + ROUTE_MARGIN)
    slots = _human_slots(sc)
    starts, goals = _place(sc, rng, walls, graph, slots, (start, goal))
    n = len(slots)
    v_pref = (
        rng.uniform(hc.v_pref_range[0], hc.v_pref_range[1], n)
        if hc.v_pref_range
        else np.full(n, hc.v_pref)
    )
    coop = _cooperative(sc, rng, slots)
    goal_rngs = [np.random.default_rng(s) for s in humans_ss.spawn(n)]
    return RoutedCrowd(
        sc,
        np.array(starts).reshape(-1, 2),
        np.array(goals).reshape(-1, 2),
        v_pref,
        coop,
        goal_rngs,
        walls,
        graph,
        np.array(slots, dtype=np.int64),
        obstacles_of(walls),
    )


def _cooperative(sc: Scenario, rng: np.random.Generator, slots: list[int]) -> np.ndarray:
    """Who cooperates is drawn (ids carry no label): within each flow, or over the circle."""
    slots_arr = np.array(slots, dtype=np.int64)
    coop = np.zeros(len(slots), dtype=bool)
    groups = (
        [(-1, sc.humans.cooperative)]
        if not sc.layout.flows
        else [(f, fl.cooperative) for f, fl in enumerate(sc.layout.flows)]
    )
    for f, k in groups:
        members = np.flatnonzero(slots_arr == f)
        coop[members[rng.permutation(members.size)[:k]]] = True
    return coop


def episode_walls(sc: Scenario, rng: np.random.Generator) -> Walls:
    return combine(base_walls(sc), random_rooms(sc.layout.rooms, rng))


def building_episode(sc: Scenario, base_seed: int, index: int) -> Episode:
    """make_episode for a world with walls: same seeding and fair-start rule as the open plane."""
    from ohsn_common.sim.scenarios import Episode, episode_seed, is_fair, tracker_seed

    ss = episode_seed(base_seed, sc, index)
    init_ss, noise_ss, humans_ss, rooms_ss = ss.spawn(4)
    rng = np.random.default_rng(init_ss)
    walls = episode_walls(sc, np.random.default_rng(rooms_ss))
    robot_graph = graph_of(walls, sc.robot.radius)
    fs = sc.fair_start
    for draw in range(1, fs.max_draws + 1):
        start, goal, length = draw_robot(sc, rng, walls, robot_graph)
        crowd = draw_humans(sc, rng, walls, start, goal, humans_ss.spawn(1)[0])
        if is_fair(sc, start, goal, crowd, path_m=length):
            wps = robot_graph.route(start, goal)
            aim = goal if wps is None else wps[0]
            heading = math.atan2(aim[1] - start[1], aim[0] - start[0])
            return Episode(
                scenario=sc,
                base_seed=base_seed,
                index=index,
                robot_start=np.array([start[0], start[1], heading]),
                goal=goal,
                crowd=crowd,
                noise_rng=np.random.default_rng(noise_ss),
                draws=draw,
                walls=walls,
                shortest_path_m=length,
                tracker_seed=tracker_seed(ss, sc.sensor),
            )
    raise ConfigError(
        f"{sc.name}: no fair robot start and goal in {fs.max_draws} draws (someone reaches "
        f"the robot within {fs.window_s:g} s every time); the crowd is too dense for the layout"
    )
