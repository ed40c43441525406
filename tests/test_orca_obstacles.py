"""ORCA among static obstacles against RVO2 itself (the oracle), step by step.

Two references, both RVO2 2.0.3's own C++ (snape/RVO2; pyrvo ships it in
pyrvo/src, identical but for one comment and doStep's loop index type):

* the same sources compiled here in double precision (`float` -> `double`, the
  `F` suffixes of literals dropped, so RVO_EPSILON is the port's 1e-5;
  -ffp-contract=off) behind a 20-line C shim (needs g++; ~5 s). Measured on the
  six cases: re-synchronised to the port's state every step (set position and
  velocity, step both, compare) <= 9e-16 m; run freely (each from its own state)
  <= 1.5e-12 m over 60-120 steps. Asserted: 1e-9 m both ways. The residue is
  ulps: RVO2's Vector2 divides by multiplying with the reciprocal (x * (1/s))
  where the port divides (x / s), and the port's agent-agent code (unchanged: it
  keeps the open plane's records bit for bit) is written that way. ORCA's
  branches can amplify such ulps in a free run (a head-on pass of three agents,
  no wall at all, drifted to 1e-6 m in 120 steps), so the synced check is the
  one that proves the semantics.
* pyrvo (PyPI), that C++ as built: single precision. Every input (positions,
  velocities, preferred velocities, vertices, radius, speeds) is rounded to
  float32 and every operation is float32, so the port gets float32-rounded
  inputs here and the agreement is float32's, not 1e-9. Synced: <= 1.5e-5 m per
  step (room; others <= 1.4e-6 m): float32's eps 6e-8 times the speeds, times
  the condition of the LP where two ORCA lines meet at a small angle (pyrvo
  differs from its own source in double by 6.6e-6 m at the same step of the
  same case, so that is RVO2 in float32, not the port). Free: <= 2.4e-5 m except
  the corridor, 4.3e-3 m: four people passing in a 2 m corridor branch on which
  side to pass, and float32's rounding moves them ~1e-7 m a step apart until a
  branch flips (the double build stays within 7e-13 m on the same case).

What is the same by construction, not by luck: the obstacle vertices, including
the ones RVO2's processObstacles adds when its k-D tree splits an edge (compared
with pyrvo's below), and the order of obstacle neighbours (the port walks the
same tree, so equal distances at a shared vertex keep RVO2's order). Agent
neighbours: a linear scan instead of RVO2's agent tree gives the same sorted
list except among exactly equal distances (none here).
"""

from __future__ import annotations

import ctypes
import dataclasses
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from ohsn_common.errors import ConfigError
from ohsn_common.sim.crowd import OrcaCrowd
from ohsn_common.sim.orca import orca_velocities, preferred_velocities
from ohsn_common.sim.orca_obstacles import (
    NO_OBSTACLES,
    agent_velocity_obst,
    obstacle_args,
    obstacle_vertices,
    orca_velocities_obst,
)
from ohsn_common.sim.scenarios import load_scenario

DT, ND, MN, TH, THO, RADIUS, VMAX = 0.25, 10.0, 10, 5.0, 5.0, 0.3, 1.2


def _square(cx: float, cy: float, h: float) -> list[list[float]]:
    return [[cx - h, cy - h], [cx + h, cy - h], [cx + h, cy + h], [cx - h, cy + h]]


# name: (polygons, starts, goals, steps). Polygons in RVO2's convention.
CASES = {
    "corridor": (
        [[[-6.0, 1.0], [6.0, 1.0]], [[6.0, -1.0], [-6.0, -1.0]]],
        [[-4.0, 0.3], [-5.0, -0.4], [4.0, -0.2], [5.0, 0.5]],
        [[5.0, 0.3], [5.0, -0.4], [-5.0, -0.2], [-5.0, 0.5]],
        100,
    ),
    "corner": (  # an L-shaped solid: (1, 1) is its non-convex vertex
        [[[0.0, 0.0], [4.0, 0.0], [4.0, 1.0], [1.0, 1.0], [1.0, 4.0], [0.0, 4.0]]],
        [[3.0, 2.0], [5.5, -0.8], [-1.0, -1.5], [2.0, 3.2]],
        [[1.2, 1.2], [-0.8, 5.5], [5.0, -0.5], [3.5, 1.5]],
        100,
    ),
    "doorway": (  # a cross wall with a 1.2 m gap
        [[[0.0, -4.0], [0.0, -0.6]], [[0.0, 0.6], [0.0, 4.0]]],
        [[-3.0, 0.2], [-3.5, -0.8], [3.0, -0.1], [3.5, 0.9]],
        [[3.0, 0.1], [3.0, -0.5], [-3.0, 0.0], [-3.0, 0.6]],
        120,
    ),
    "pushed": (  # a walker blind to others (max_neighbors 0) walks into one in an alcove
        [[[-0.5, 1.5], [-0.5, 0.0]], [[-0.5, 0.0], [0.5, 0.0]], [[0.5, 0.0], [0.5, 1.5]]],
        [[0.02, 0.45], [0.0, 3.0]],
        [[0.02, 0.45], [0.0, 0.1]],
        60,
    ),
    "pillar": (
        [_square(0.0, 0.0, 0.5)],
        [[-4.0, 0.05], [4.0, -0.3], [0.1, -4.0]],
        [[4.0, 0.05], [-4.0, 0.2], [0.0, 4.0]],
        100,
    ),
    "room": (  # a bounding wall (clockwise) and four pillars: RVO2's tree splits edges here
        [[[-5.0, -5.0], [-5.0, 5.0], [5.0, 5.0], [5.0, -5.0]]]
        + [_square(x, y, 0.4) for x in (-2.0, 2.0) for y in (-2.0, 2.0)],
        [[-4.0, -4.0], [4.0, 4.2], [-4.2, 3.8], [3.9, -4.1], [0.0, -4.3], [-0.2, 4.1]],
        [[4.0, 4.0], [-4.0, -4.2], [4.2, -3.8], [-3.9, 4.1], [0.1, 4.3], [0.0, -4.1]],
        120,
    ),
}


BLIND = {"pushed": [1]}  # agents with max_neighbors 0: they see walls only


def _polys(name: str) -> list[np.ndarray]:
    return [np.array(p, float) for p in CASES[name][0]]


def wall_distance(p: np.ndarray, polys: list[np.ndarray]) -> float:
    """Distance from point p to the nearest polygon edge (a 2-vertex polygon is one segment)."""
    best = np.inf
    for v in polys:
        k = len(v)
        for a, b in ((v[i], v[(i + 1) % k]) for i in range(k if k > 2 else 1)):
            t = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
            best = min(best, float(np.linalg.norm(p - (a + t * (b - a)))))
    return best


class Port:
    """The project's ORCA stepped like RVO2's doStep (all from one state, then move)."""

    def __init__(
        self, polys: list[np.ndarray], starts: np.ndarray, radius: float, blind: list[int]
    ) -> None:
        self.obst = obstacle_args(obstacle_vertices(polys))
        self.pos = starts.copy()
        self.vel = np.zeros_like(starts)
        n = len(starts)
        self.rad, self.vmax = np.full(n, radius), np.full(n, VMAX)
        self.sees, self.agents = np.ones((n, n), np.bool_), np.arange(n)
        self.sees[blind] = False

    def step(self, pref: np.ndarray) -> None:
        self.vel = orca_velocities_obst(
            self.pos, self.vel, self.rad, pref, self.vmax, self.sees, self.agents,
            ND, MN, TH, THO, DT, *self.obst,
        )  # fmt: skip
        self.pos = self.pos + self.vel * DT


class PyRvo:
    def __init__(
        self, polys: list[np.ndarray], starts: np.ndarray, radius: float, blind: list[int]
    ) -> None:
        pyrvo = pytest.importorskip("pyrvo")
        self.sim = pyrvo.RVOSimulator()
        self.sim.set_time_step(DT)
        self.sim.set_agent_defaults(ND, MN, TH, THO, radius, VMAX)
        for s in starts:
            self.sim.add_agent(tuple(s))
        for v in polys:
            self.sim.add_obstacle([tuple(p) for p in v])
        self.sim.process_obstacles()
        for b in blind:
            self.sim.set_agent_max_neighbors(b, 0)
        self.n = len(starts)

    def set_state(self, pos: np.ndarray, vel: np.ndarray) -> None:
        for i in range(self.n):
            self.sim.set_agent_position(i, tuple(pos[i]))
            self.sim.set_agent_velocity(i, tuple(vel[i]))

    def step(self, pref: np.ndarray) -> None:
        for i in range(self.n):
            self.sim.set_agent_pref_velocity(i, tuple(pref[i]))
        self.sim.do_step()

    @property
    def pos(self) -> np.ndarray:
        return np.array([self.sim.get_agent_position(i).to_tuple() for i in range(self.n)])


SHIM = r"""
#include <vector>
#include "RVOSimulator.h"
#include "Vector2.h"
using RVO::RVOSimulator; using RVO::Vector2;
extern "C" {
void *sim_new(double dt, double nd, unsigned long mn, double th, double tho, double r, double v) {
  RVOSimulator *s = new RVOSimulator(); s->setTimeStep(dt);
  s->setAgentDefaults(nd, mn, th, tho, r, v); return s; }
void sim_free(void *s) { delete static_cast<RVOSimulator *>(s); }
void add_agent(void *s, double x, double y) { static_cast<RVOSimulator *>(s)->addAgent(Vector2(x, y)); }
void add_obstacle(void *s, const double *xy, unsigned long k) {
  std::vector<Vector2> v; for (unsigned long i = 0; i < k; ++i) v.push_back(Vector2(xy[2 * i], xy[2 * i + 1]));
  static_cast<RVOSimulator *>(s)->addObstacle(v); }
void process(void *s) { static_cast<RVOSimulator *>(s)->processObstacles(); }
void set_state(void *s, unsigned long i, double x, double y, double vx, double vy) {
  static_cast<RVOSimulator *>(s)->setAgentPosition(i, Vector2(x, y));
  static_cast<RVOSimulator *>(s)->setAgentVelocity(i, Vector2(vx, vy)); }
void set_pref(void *s, unsigned long i, double x, double y) {
  static_cast<RVOSimulator *>(s)->setAgentPrefVelocity(i, Vector2(x, y)); }
void set_max_neighbors(void *s, unsigned long i, unsigned long k) {
  static_cast<RVOSimulator *>(s)->setAgentMaxNeighbors(i, k); }
void step(void *s) { static_cast<RVOSimulator *>(s)->doStep(); }
void get_pos(void *s, unsigned long i, double *out) {
  const Vector2 &p = static_cast<RVOSimulator *>(s)->getAgentPosition(i); out[0] = p.x(); out[1] = p.y(); }
}
"""


@pytest.fixture(scope="module")
def rvo2_double(tmp_path_factory: pytest.TempPathFactory) -> ctypes.CDLL:
    """pyrvo's RVO2 sources compiled in double precision (skips without pyrvo or g++)."""
    pyrvo = pytest.importorskip("pyrvo")
    src = Path(pyrvo.__file__).parent / "src"
    gxx = shutil.which("g++")
    if gxx is None or not (src / "Agent.cc").exists():
        pytest.skip("needs g++ and pyrvo's bundled RVO2 sources")
    out = tmp_path_factory.mktemp("rvo2d")
    for f in [*src.glob("*.cc"), *src.glob("*.h")]:
        text = re.sub(r"\bfloat\b", "double", f.read_text())
        (out / f.name).write_text(re.sub(r"\b(\d+\.\d*)F\b", r"\1", text))
    (out / "Export.h").write_text("#define RVO_EXPORT\n")  # CMake generates it upstream
    (out / "shim.cc").write_text(SHIM)
    names = [
        f"{m}.cc"
        for m in ("Agent", "KdTree", "Line", "Obstacle", "RVOSimulator", "Vector2", "shim")
    ]
    # -ffp-contract=off: no fused multiply-add, so the C++ rounds like numba does.
    cmd = [gxx, "-O2", "-ffp-contract=off", "-shared", "-fPIC", "-std=c++11", "-o", "librvo.so"]
    subprocess.run(cmd + names, cwd=out, check=True, capture_output=True)
    lib = ctypes.CDLL(str(out / "librvo.so"))
    d, u, p = ctypes.c_double, ctypes.c_ulong, ctypes.c_void_p
    lib.sim_new.restype, lib.sim_new.argtypes = p, [d, d, u, d, d, d, d]
    sigs = {
        "sim_free": [p], "add_agent": [p, d, d], "add_obstacle": [p, ctypes.c_void_p, u],
        "process": [p], "set_state": [p, u, d, d, d, d], "set_pref": [p, u, d, d],
        "step": [p], "get_pos": [p, u, ctypes.c_void_p], "set_max_neighbors": [p, u, u],
    }  # fmt: skip
    for name, args in sigs.items():
        getattr(lib, name).argtypes, getattr(lib, name).restype = args, None
    return lib


class Rvo2Double:
    def __init__(
        self, lib: ctypes.CDLL, polys: list[np.ndarray], starts: np.ndarray, blind: list[int]
    ) -> None:
        self.lib, self.n = lib, len(starts)
        self.sim = lib.sim_new(DT, ND, MN, TH, THO, RADIUS, VMAX)
        for s in starts:
            lib.add_agent(self.sim, *s)
        for v in polys:
            a = np.ascontiguousarray(v, float)
            lib.add_obstacle(self.sim, a.ctypes.data, len(a))
        lib.process(self.sim)
        for b in blind:
            lib.set_max_neighbors(self.sim, b, 0)

    def __del__(self) -> None:
        self.lib.sim_free(self.sim)

    def set_state(self, pos: np.ndarray, vel: np.ndarray) -> None:
        for i in range(self.n):
            self.lib.set_state(self.sim, i, *pos[i], *vel[i])

    def step(self, pref: np.ndarray) -> None:
        for i in range(self.n):
            self.lib.set_pref(self.sim, i, *pref[i])
        self.lib.step(self.sim)

    @property
    def pos(self) -> np.ndarray:
        out = np.zeros((self.n, 2))
        for i in range(self.n):
            self.lib.get_pos(self.sim, i, out[i].ctypes.data)
        return out


def _pref(pos: np.ndarray, goals: np.ndarray) -> np.ndarray:
    out = np.zeros_like(pos)
    preferred_velocities(pos, goals, np.full(len(pos), VMAX), DT, out)
    return out


def _f32(a: object) -> np.ndarray:
    return np.asarray(a, float).astype(np.float32).astype(float)


def compare(
    port: Port, ref: PyRvo | Rvo2Double, goals: np.ndarray, steps: int, sync: bool, f32: bool
) -> np.ndarray:
    """Max position difference per step: re-synchronised (ref starts every step from the
    port's state) or free (each runs from its own state, preferred velocities alike). f32:
    the port's state and preferred velocities are rounded to float32 first (pyrvo's inputs)."""
    errs = []
    for _ in range(steps):
        if f32:
            port.pos, port.vel = _f32(port.pos), _f32(port.vel)
        if sync:
            ref.set_state(port.pos, port.vel)
        pref = _pref(port.pos, goals)
        ref.step(pref if sync else _pref(ref.pos, goals))
        port.step(_f32(pref) if f32 else pref)
        errs.append(float(np.abs(ref.pos - port.pos).max()))
    return np.array(errs)


def _case(name: str, f32: bool = False):
    polys, starts, goals, steps = CASES[name]
    cast = _f32 if f32 else (lambda a: np.asarray(a, float))
    return [cast(v) for v in polys], cast(starts), cast(goals), steps, BLIND.get(name, [])


@pytest.mark.parametrize("name", sorted(CASES))
def test_matches_rvo2_in_double_precision(rvo2_double: ctypes.CDLL, name: str) -> None:
    p, s, g, steps, blind = _case(name)
    runs = {}
    for sync in (True, False):
        ref = Rvo2Double(rvo2_double, p, s, blind)
        runs[sync] = compare(Port(p, s, RADIUS, blind), ref, g, steps, sync=sync, f32=False)
    print(
        f"{name}: RVO2 double, synced max {runs[True].max():.2e} m, free {runs[False].max():.2e} m"
    )
    assert runs[True].max() <= 1e-9, f"{name}: step {runs[True].argmax()} differs"
    assert runs[False].max() <= 1e-9, f"{name}: free run drifts {runs[False].max():.3g} m"


@pytest.mark.parametrize("name", sorted(CASES))
def test_matches_pyrvo_in_single_precision(name: str) -> None:
    pytest.importorskip("pyrvo")
    p, s, g, steps, blind = _case(name, f32=True)
    r = float(np.float32(RADIUS))
    runs = {}
    for sync in (True, False):
        ref = PyRvo(p, s, r, blind)
        runs[sync] = compare(Port(p, s, r, blind), ref, g, steps, sync=sync, f32=True)
    print(f"{name}: pyrvo, synced max {runs[True].max():.2e} m, free {runs[False].max():.2e} m")
    assert runs[True].max() <= 5e-5, f"{name}: step {runs[True].argmax()} differs"  # float32
    assert runs[False].max() <= 1e-2, (
        f"{name}: free run drifts {runs[False].max():.3g} m"
    )  # corridor


def test_vertices_and_tree_splits_match_pyrvo() -> None:
    pyrvo = pytest.importorskip("pyrvo")
    polys = _polys("room") + _polys("corner") + _polys("doorway")
    sim = pyrvo.RVOSimulator()
    for v in polys:
        sim.add_obstacle([tuple(q) for q in v])
    sim.process_obstacles()
    ov = obstacle_vertices(polys)
    n = sim.get_num_obstacle_vertices()
    assert ov.points.shape[0] == n > sum(len(v) for v in polys)  # the tree split some edges
    ref = np.array([sim.get_obstacle_vertex(i).to_tuple() for i in range(n)])
    np.testing.assert_allclose(ov.points, ref, atol=1e-5)
    assert list(ov.next) == [sim.get_next_obstacle_vertex(i) for i in range(n)]
    assert list(ov.prev) == [sim.get_prev_obstacle_vertex(i) for i in range(n)]


def test_vertex_structure() -> None:
    ov = obstacle_vertices([*_polys("corner"), np.array([[0.0, 0.0], [2.0, 0.0]])])
    assert list(ov.convex[:6]) == [True, True, True, False, True, True]  # (1, 1) is reflex
    assert list(ov.next[:6]) == [1, 2, 3, 4, 5, 0] and list(ov.prev[:6]) == [5, 0, 1, 2, 3, 4]
    np.testing.assert_allclose(ov.dirs[0], [1.0, 0.0])
    seg = slice(6, 8)  # a segment: two convex vertices, each the other's next
    assert ov.convex[seg].all() and list(ov.next[seg]) == [7, 6]
    np.testing.assert_allclose(ov.dirs[seg], [[1.0, 0.0], [-1.0, 0.0]])
    wall = obstacle_vertices(_polys("room")[:1])
    assert not wall.convex.any()  # a clockwise bounding wall: every vertex is reflex
    assert NO_OBSTACLES.empty and obstacle_vertices([]).points.shape == (0, 2)
    with pytest.raises(ConfigError, match="polygon 0"):
        obstacle_vertices([np.array([[0.0, 0.0]])])
    with pytest.raises(ConfigError, match="repeats"):
        obstacle_vertices([np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])])


def test_open_plane_is_bit_identical() -> None:
    rng = np.random.default_rng(7)
    for _ in range(50):
        n = int(rng.integers(1, 25))
        pos, vel = rng.uniform(-4, 4, (n, 2)), rng.uniform(-1, 1, (n, 2))
        rad, pref = rng.uniform(0.2, 0.5, n), rng.uniform(-1.5, 1.5, (n, 2))
        vmax, sees = rng.uniform(0.5, 1.5, n), rng.random((n, n)) < 0.8
        agents = rng.permutation(n)[: rng.integers(1, n + 1)]
        common = (pos, vel, rad, pref, vmax, sees, agents, ND, MN, TH)
        a = orca_velocities(*common, DT)
        b = orca_velocities_obst(*common, THO, DT, *obstacle_args(NO_OBSTACLES))
        assert np.array_equal(a, b)


@pytest.mark.parametrize("name", sorted(CASES))
def test_no_human_wall_contact(name: str) -> None:
    p, s, g, steps, blind = _case(name)
    port = Port(p, s, RADIUS, blind)
    clearance = np.inf
    for _ in range(steps):
        port.step(_pref(port.pos, g))
        clearance = min(clearance, min(wall_distance(q, p) for q in port.pos) - RADIUS)
    print(f"{name}: smallest human-wall clearance {clearance:.4f} m")
    assert clearance >= -1e-9


def test_pushed_human_keeps_the_wall_hard() -> None:
    """The blind walker comes straight at the stander in the alcove: the stander's half of the
    avoidance points into the walls, so its LP is infeasible and linearProgram3 relaxes the
    agent line, never the walls'."""
    p, s, g, steps, blind = _case("pushed")
    port = Port(p, s, RADIUS, blind)
    out, relaxed = np.zeros(2), 0
    for _ in range(steps):
        pref = _pref(port.pos, g)
        fail = agent_velocity_obst(
            0, port.pos, port.vel, port.rad, pref[0, 0], pref[0, 1], VMAX, port.sees[0],
            ND, MN, TH, THO, DT, *port.obst, out,
        )  # fmt: skip
        relaxed += fail >= 0  # linearProgram2 failed: linearProgram3 ran
        port.step(pref)
        assert wall_distance(port.pos[0], p) >= RADIUS - 1e-9
    assert relaxed > steps // 2


@pytest.mark.parametrize("name", ["corridor", "doorway", "room"])
def test_crowd_keeps_off_walls_despite_its_heading_limit(name: str) -> None:
    """OrcaCrowd limits each person's heading change after ORCA; in the corridor that limit
    alone walks people into the walls (112 of 200 steps touching before it was checked)."""
    p, s, g, steps, _ = _case(name)
    sc = load_scenario("low")
    n = len(s)
    hum = dataclasses.replace(sc.humans, cooperative=n, non_cooperative=0, goal_change_prob=0.0)
    sc = dataclasses.replace(sc, humans=hum)
    rngs = [np.random.default_rng(i) for i in range(n)]
    crowd = OrcaCrowd(sc, s, g, np.ones(n), np.ones(n, bool), rngs, obstacle_vertices(p))
    far = np.array([100.0, 100.0])
    for _ in range(2 * steps):
        crowd.step(far, np.zeros(2))
        assert min(wall_distance(q, p) for q in crowd.pos) >= sc.humans.radius
