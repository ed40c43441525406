"""Scenarios: the built-in crowds of Table I, TOML files, recorded scenes; episode generation.

An episode is fully determined by (base seed, scenario content, episode
index): the same initial state, cooperation flags and human random streams
for every method, so that methods are compared on identical crowds. The
scenario's *content* (every field that differs from the defaults, and the
bytes of a recorded file), not its name, seeds the episodes: a renamed file
gives the same episodes, an edited one different ones.

Starts are fair (docs/design.md §2): a draw whose robot start some person would
reach within 2 s with the robot standing still, or whose goal is occupied at
the expected arrival, is drawn again from the same stream (`FairStartConfig`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ohsn_common.dataconf import from_dict, load_toml
from ohsn_common.errors import ConfigError
from ohsn_common.maps.geometry import EMPTY_WALLS, Walls
from ohsn_common.maps.load import walls_of
from ohsn_common.maps.ros import map_sha256
from ohsn_common.sim.config import HumanConfig, Scenario, SensorConfig
from ohsn_common.sim.crowd import OrcaCrowd
from ohsn_common.sim.geometry import swept_min_distances
from ohsn_common.sim.open_plane import orca_crowd as _orca_crowd
from ohsn_common.sim.open_plane import robot_start_goal as _robot_start_goal
from ohsn_common.sim.recorded import RecordedCrowd, Recording, load_recording
from ohsn_common.sim.sensing import expand_sensor_table

# Bumped whenever episode generation changes (caches of simulated data key on it).
# 2: fair starts, episodes seeded by scenario content.
EPISODE_PROTOCOL = 2
DEFAULT_SCENARIO = "mid"  # what the simulator source runs when no scenario is named

BUILTIN: dict[str, Scenario] = {
    "low": Scenario(name="low", humans=HumanConfig(cooperative=0, non_cooperative=20)),
    "mid": Scenario(name="mid", humans=HumanConfig(cooperative=5, non_cooperative=15)),
    "high": Scenario(name="high", humans=HumanConfig(cooperative=10, non_cooperative=10)),
}

# Scenario sets: one name for several scenarios. `realcrowds` is the four ETH/UCY scenes in
# shared/data/ethucy with their frame periods (seconds per frame id, see recorded.py).
SETS: dict[str, tuple[tuple[str, float], ...]] = {
    "realcrowds": (
        ("biwi_hotel.txt", 0.04),
        ("crowds_zara01.txt", 0.04),
        ("students001.txt", 0.04),
        ("uni_examples.txt", 0.04),
    ),
}


# Scenario suites shipped with the package: `--scenarios buildings` is the walls suite
# (docs/buildings.md), TOML files in sim/suite/, in this order.
SUITE_DIR = Path(__file__).resolve().parent / "suite"
SUITES: dict[str, tuple[str, ...]] = {
    "buildings": (
        "corridor_frontal",
        "pedestrian_overtaking",
        "robot_overtaking",
        "doorway",
        "intersection",
        "blind_corner",
        "parallel_traffic",
        "pillars_room",
        "random_rooms",
    ),
}


def ethucy_dir() -> Path:
    """The ETH/UCY data: $OHSN_ETHUCY_DIR, else shared/data/ethucy beside the checkout."""
    env = os.environ.get("OHSN_ETHUCY_DIR")
    if env:
        return Path(env)
    for base in (Path.cwd(), *Path.cwd().parents, *Path(__file__).resolve().parents):
        cand = base / "shared" / "data" / "ethucy"
        if cand.is_dir():
            return cand
    raise ConfigError(
        "no ETH/UCY data found: set OHSN_ETHUCY_DIR to the folder with the .txt files "
        "(or keep shared/data/ethucy beside the checkout)"
    )


def load_scenario(spec: str, frame_period_s: float | None = None) -> Scenario:
    """A built-in name, a scenario of a shipped suite by its name (`doorway`), a TOML
    scenario file, or an ETH/UCY .txt file (recorded humans).

    A recorded file is read and checked here, so a bad file stops the command
    before any episode runs (one line naming file, line and problem).
    """
    if spec in BUILTIN:
        return BUILTIN[spec]
    if any(spec in names for names in SUITES.values()):
        spec = str(SUITE_DIR / f"{spec}.toml")
    path = Path(spec)
    if path.suffix == ".txt":
        sc = _recorded_scenario(path.stem, path, frame_period_s)
    elif path.suffix == ".toml":
        sc = scenario_from_toml(path)
    else:
        sets = f", a set ({', '.join([*SETS, *SUITES])})"
        raise ConfigError(
            f"unknown scenario {spec!r}: use one of {', '.join(BUILTIN)}{sets}, a suite's scenario "
            "(e.g. doorway), a .toml scenario "
            "file or an ETH/UCY .txt trajectory file"
        )
    if sc.humans_source == "recorded":
        recording_of(sc)  # parse + check now
    if not sc.map.empty:
        walls_of(sc.map)  # read + check the map now (built once: it is cached by content)
    return sc


def load_scenarios(spec: str, frame_period_s: float | None = None) -> list[Scenario]:
    """A comma list of scenarios and sets, every name unique within the run.

    `frame_period_s` applies to the .txt files named directly (a TOML scenario
    or a set carries its own). Two different files with the same name get
    names qualified by their folder; the same file twice runs once.
    """
    parts = [s.strip() for s in spec.split(",") if s.strip()]
    if not parts:
        raise ConfigError("no scenarios given")
    if frame_period_s is not None and not any(p.endswith(".txt") for p in parts):
        raise ConfigError("--frame-period applies to ETH/UCY .txt files given in --scenarios")
    out: list[tuple[str, Scenario]] = []
    for part in parts:
        if part in SUITES:
            for stem in SUITES[part]:
                toml = str(SUITE_DIR / f"{stem}.toml")
                out.append((toml, load_scenario(toml)))
        elif part in SETS:
            base = ethucy_dir()
            for file, set_period in SETS[part]:
                out.append(
                    (str((base / file).resolve()), load_scenario(str(base / file), set_period))
                )
        else:
            period = frame_period_s if part.endswith(".txt") else None
            key = str(Path(part).resolve()) if part not in BUILTIN else part
            out.append((key, load_scenario(part, period)))
    return unique_names(out)


def unique_names(items: list[tuple[str, Scenario]]) -> list[Scenario]:
    seen: dict[str, Scenario] = {}
    for key, sc in items:
        if key not in seen:
            seen[key] = sc
    by_name: dict[str, list[str]] = {}
    for key, sc in seen.items():
        by_name.setdefault(sc.name, []).append(key)
    result = []
    for key, sc in seen.items():
        if len(by_name[sc.name]) > 1 and key not in BUILTIN:
            sc = dataclasses.replace(sc, name=f"{Path(key).parent.name}/{sc.name}")
        result.append(sc)
    names = [sc.name for sc in result]
    dup = next((n for n in names if names.count(n) > 1), None)
    if dup is not None:
        raise ConfigError(f"two scenarios are both named {dup!r}; give one a different `name`")
    return result


def scenario_from_toml(path: Path) -> Scenario:
    data = load_toml(path)
    data.setdefault("name", path.stem)
    if isinstance(data.get("sensor"), dict):  # `preset = "lidar-tracker"` + overrides
        data["sensor"] = expand_sensor_table(data["sensor"])
    scenario = from_dict(Scenario, data, path="")
    if scenario.map.file and not Path(scenario.map.file).is_absolute():
        map_file = str((path.parent / scenario.map.file).resolve())
        scenario = dataclasses.replace(
            scenario, map=dataclasses.replace(scenario.map, file=map_file)
        )
    if scenario.humans_source == "recorded":
        file = Path(scenario.recorded.file)
        if not file.is_absolute():
            file = (path.parent / file).resolve()
        if not file.exists():
            raise ConfigError(f"{path}: recorded.file: no such file {file}")
        scenario = dataclasses.replace(
            scenario, recorded=dataclasses.replace(scenario.recorded, file=str(file))
        )
    return scenario


def _recorded_scenario(name: str, file: Path, frame_period_s: float | None) -> Scenario:
    if not file.exists():
        raise ConfigError(f"{file}: no such trajectory file")
    base = Scenario()
    rec = dataclasses.replace(base.recorded, file=str(file.resolve()))
    if frame_period_s is not None:
        try:
            rec = dataclasses.replace(rec, frame_period_s=frame_period_s)
        except ValueError as exc:
            raise ConfigError(f"--frame-period: {exc}") from None
    return dataclasses.replace(base, name=name, humans_source="recorded", recorded=rec)


def recording_of(scenario: Scenario) -> Recording:
    rc = scenario.recorded
    return load_recording(rc.file, scenario.dt, rc.frame_period_s)


def _changed_fields(obj: Any, default: Any) -> dict[str, Any]:
    """The fields of a config dataclass that differ from its defaults, recursively."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        v, d = getattr(obj, f.name), getattr(default, f.name)
        if dataclasses.is_dataclass(v):
            sub = _changed_fields(v, d)
            if sub:
                out[f.name] = sub
        elif v != d:
            out[f.name] = _plain(v)
    return out


def _plain(v: Any) -> Any:
    """A field value as JSON can hold it (tuples of numbers or of tables, e.g. layout.flows)."""
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return dataclasses.asdict(v) if dataclasses.is_dataclass(v) else v  # type: ignore[arg-type]


def scenario_fingerprint(scenario: Scenario) -> str:
    """What the scenario *is*: its non-default fields (not its name), its recording's bytes
    and its map's (YAML and image) bytes.

    Only changed fields count, so a new config field with a default leaves every
    existing scenario's episodes as they were.
    """
    content = _changed_fields(scenario, Scenario())
    content.pop("name", None)
    if scenario.humans_source == "recorded":
        content.setdefault("recorded", {}).pop("file", None)
        content["recording_sha256"] = recording_of(scenario).sha256
    if scenario.map.file:  # a map is what its files hold, wherever they lie
        content["map"].pop("file")
        content["map_sha256"] = map_sha256(Path(scenario.map.file))
    text = json.dumps(content, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def episode_seed(base_seed: int, scenario: Scenario, index: int) -> np.random.SeedSequence:
    # The sensor is no part of the crowd: `mid` and `mid` seen by a lidar tracker get the
    # same crowds, starts and goals (a paired comparison); the tracker's own streams come
    # from tracker_seed.
    crowd_only = dataclasses.replace(scenario, sensor=SensorConfig())
    fp = int(scenario_fingerprint(crowd_only)[:16], 16)
    return np.random.SeedSequence([base_seed, fp, index])


def tracker_seed(ss: np.random.SeedSequence, sensor: SensorConfig) -> np.random.SeedSequence:
    """The tracker model's seed: the episode's, specialised by the sensor's non-default fields
    (a fourth child beside make_episode's three, so it shares no stream with the crowd)."""
    text = json.dumps(_changed_fields(sensor, SensorConfig()), sort_keys=True)
    key = int(hashlib.sha256(text.encode()).hexdigest()[:16], 16)
    return np.random.SeedSequence(ss.entropy, spawn_key=(*ss.spawn_key, 3, key))


@dataclass
class Episode:
    """Everything a world needs to start; built once, identical for every method."""

    scenario: Scenario
    base_seed: int
    index: int
    robot_start: np.ndarray  # (x, y, theta)
    goal: np.ndarray  # (2,)
    crowd: OrcaCrowd | RecordedCrowd
    noise_rng: np.random.Generator
    draws: int = 1  # how many draws the fair-start rule took
    tracker_seed: np.random.SeedSequence | None = None  # sim/tracker.py's streams
    walls: Walls = EMPTY_WALLS  # the world's static geometry (empty: the open plane)
    shortest_path_m: float | None = None  # robot's shortest path on the map (None: straight)

    @property
    def shortest_m(self) -> float:
        """The shortest path from start to goal (SPL's l): on the map, else the straight line."""
        if self.shortest_path_m is not None:
            return self.shortest_path_m
        return float(np.hypot(*(self.goal - self.robot_start[:2])))


def make_episode(scenario: Scenario, base_seed: int, index: int) -> Episode:
    from ohsn_common.sim.buildings import building_episode, is_building

    if is_building(scenario):
        return building_episode(scenario, base_seed, index)
    ss = episode_seed(base_seed, scenario, index)
    init_ss, noise_ss, humans_ss = ss.spawn(3)
    rng = np.random.default_rng(init_ss)
    fs = scenario.fair_start
    draw, fair = 0, False
    crowd: OrcaCrowd | RecordedCrowd
    while not fair and draw < fs.max_draws:
        draw += 1
        if scenario.humans_source == "recorded":
            start, goal, crowd = _recorded_draw(scenario, rng)
        else:
            start, goal = _robot_start_goal(scenario, rng)
            # Each draw gets its own human streams, so a redraw is a whole new crowd.
            crowd = _orca_crowd(scenario, rng, start, goal, humans_ss.spawn(1)[0])
        fair = is_fair(scenario, start, goal, crowd)
    if not fair:
        raise ConfigError(
            f"{scenario.name}: no fair robot start and goal in {fs.max_draws} draws (someone "
            f"reaches the robot within {fs.window_s:g} s every time); the crowd is too dense "
            "for the arena"
        )
    heading = math.atan2(goal[1] - start[1], goal[0] - start[0])
    return Episode(
        scenario=scenario,
        base_seed=base_seed,
        index=index,
        robot_start=np.array([start[0], start[1], heading]),
        goal=goal,
        crowd=crowd,
        noise_rng=np.random.default_rng(noise_ss),
        draws=draw,
        tracker_seed=tracker_seed(ss, scenario.sensor),
    )


def is_fair(
    scenario: Scenario,
    start: np.ndarray,
    goal: np.ndarray,
    crowd: OrcaCrowd | RecordedCrowd,
    path_m: float | None = None,
) -> bool:
    """Nobody reaches the unmoving robot early, nobody stands on the goal at arrival.

    The crowd is rolled forward on a copy with the robot standing at its start:
    exactly what happens to a robot that does not move (the `stay` method). Among walls
    the arrival is timed on the shortest path `path_m` (default: the straight line).
    """
    fs = scenario.fair_start
    dt = scenario.dt
    clear = scenario.robot.radius + scenario.humans.radius + fs.margin
    trip = float(np.hypot(*(goal - start))) if path_m is None else path_m
    t_arrive = trip / scenario.robot.v_max
    n_start = math.ceil(fs.window_s / dt - 1e-9)
    k_goal_lo = max(0, math.floor((t_arrive - fs.goal_window_s) / dt))
    k_goal_hi = math.ceil((t_arrive + fs.goal_window_s) / dt)
    sim = crowd.clone()
    still = np.zeros(2)
    dist = np.empty(sim.n)
    for k in range(max(n_start, k_goal_hi)):
        p0, present0 = sim.pos.copy(), sim.present.copy()
        sim.step(start, still)
        p0 = np.where(present0[:, None], p0, sim.pos)
        if k < n_start:
            swept_min_distances(start, start, p0, sim.pos, dist)
            if np.any(sim.present & (dist < clear)):
                return False
        if k_goal_lo <= k < k_goal_hi:
            swept_min_distances(goal, goal, p0, sim.pos, dist)
            if np.any(sim.present & (dist < clear)):
                return False
    here = crowd.pos[crowd.present]
    return not (here.size and np.min(np.hypot(*(here - start).T)) < clear)


def _recorded_draw(
    scenario: Scenario, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, RecordedCrowd]:
    """A window of the recording and a start and goal in its occupied part."""
    rec = recording_of(scenario)
    rc = scenario.recorded
    horizon = min(scenario.max_steps, max(rec.n_steps - 1, 1))
    first = int(rc.span[0] * rec.n_steps)
    last_start = max(min(rec.n_steps - horizon, int(rc.span[1] * rec.n_steps)), first + 1)
    occupied = rec.pos[rec.present]
    span = occupied.max(axis=0) - occupied.min(axis=0)
    # Small scenes (ETH hotel is ~7 m wide) cannot fit an 8 m trip: use 60 % of the diagonal.
    min_dist = min(rc.min_start_goal_dist, 0.6 * float(np.hypot(*span)))
    for _ in range(10_000):
        k0 = int(rng.integers(first, last_start))
        window_present = rec.present[k0 : k0 + horizon]
        pts = rec.pos[k0 : k0 + horizon][window_present]
        if pts.shape[0] < 2:
            continue
        start = pts[rng.integers(pts.shape[0])]
        goal = pts[rng.integers(pts.shape[0])]
        if np.linalg.norm(goal - start) < min_dist:
            continue
        return start.copy(), goal.copy(), RecordedCrowd(rec, k0, scenario.humans.radius)
    raise ConfigError(f"{rc.file}: cannot find a robot start and goal in the recorded scene")
