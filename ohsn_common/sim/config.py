"""Every parameter of the simulated world, with the docs/design.md §2 defaults.

A `Scenario` is the whole protocol of one crowd: the built-in `low`, `mid`,
`high`, or a TOML file with the same fields (see `scenarios.py`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from ohsn_common.maps.config import MapConfig
from ohsn_common.sim.layout import LayoutConfig


@dataclass(frozen=True)
class RobotConfig:
    radius: float = 0.3  # m
    v_min: float = -0.5  # m/s; backing up is allowed (the kinematic reward penalises it)
    v_max: float = 1.0  # m/s
    omega_max: float = 2.0  # rad/s
    accel_max: float = 2.0  # m/s², bound on |dv/dt|
    goal_tolerance: float = 0.3  # m, success when the centre is this close to the goal

    def __post_init__(self) -> None:
        if not (self.v_min <= 0.0 < self.v_max):
            raise ValueError("need v_min <= 0 < v_max")
        if min(self.radius, self.omega_max, self.accel_max, self.goal_tolerance) <= 0:
            raise ValueError("radius, omega_max, accel_max and goal_tolerance must be positive")


@dataclass(frozen=True)
class HumanConfig:
    cooperative: int = 0  # humans that see the robot and yield to it
    non_cooperative: int = 20  # humans for which the robot does not exist
    radius: float = 0.3  # m
    v_pref: float = 1.0  # m/s, used when v_pref_range is empty
    v_pref_range: tuple[float, ...] = ()  # (lo, hi): v_pref ~ U(lo, hi) per human
    goal_change_interval: float = 5.0  # s between goal-change draws
    goal_change_prob: float = 0.5  # probability of a new goal at each draw
    goal_tolerance: float = 0.3  # m, a human at its goal takes a new one
    max_heading_change_deg: float = 45.0  # per step, the paper's curvature limit

    def __post_init__(self) -> None:
        if self.cooperative < 0 or self.non_cooperative < 0:
            raise ValueError("human counts must be >= 0")
        if self.v_pref_range and (
            len(self.v_pref_range) != 2 or not 0 < self.v_pref_range[0] <= self.v_pref_range[1]
        ):
            raise ValueError("v_pref_range must be [lo, hi] with 0 < lo <= hi")
        if self.radius <= 0 or self.v_pref <= 0:
            raise ValueError("radius and v_pref must be positive")
        if not 0.0 <= self.goal_change_prob <= 1.0:
            raise ValueError("goal_change_prob must be in [0, 1]")

    @property
    def count(self) -> int:
        return self.cooperative + self.non_cooperative


@dataclass(frozen=True)
class OrcaConfig:
    """ORCA parameters of the simulated humans (RVO2 names)."""

    neighbor_dist: float = 10.0
    max_neighbors: int = 10
    time_horizon: float = 5.0
    time_horizon_obst: float = 5.0  # kept for RVO2 parity; the world has no static obstacles
    safety_space: float = 0.15  # m added to every agent's radius inside ORCA


# Walls within the sensor's range plus this travel in the robot's observation (sim/world.py):
# what the simulated robot knows of its localised map. The MPC service cuts the same from the
# Map message (MpcConfig.wall_reach, set from the scenario by params.for_scenario).
OBS_WALL_MARGIN = 1.0  # m


@dataclass(frozen=True)
class SensorConfig:
    """What the robot's people tracker reports (docs/sensing.md; presets in sim/sensing.py).

    The defaults are a perfect tracker: every person some ray hits, exactly, at
    once, under their own id. Each other field models one way a real tracker
    falls short; `sim/tracker.py` applies them, and all its randomness comes
    from the episode, so every method meets the same noisy tracks.
    """

    range: float = 5.0  # m, centre distance
    fov_deg: float = 360.0  # field of view, centred on the robot's heading (270: lidar, 90: camera)
    n_rays: int = 720  # rays spread over the field of view (occlusion resolution)
    position_noise: float = 0.0  # m, std per axis of the reported position's error
    velocity_noise: float = 0.0  # m/s, std per axis of the reported velocity's error
    # s, correlation time of both errors (Gauss-Markov, AR(1) per step: rho = exp(-dt/tau));
    # 0 = white. A real tracker's errors are smoothed by its filter, so they persist.
    noise_corr_s: float = 0.0
    noise_range_gain: float = 0.0  # 1/m: the stds grow as std * (1 + gain * distance)
    miss_prob: float = 0.0  # per visible person per step: not detected (absent from Tracks)
    ghost_rate: float = 0.0  # expected false tracks reported per step (ids >= 1_000_000)
    ghost_life_s: float = 1.0  # s, mean lifetime of a false track (geometric in steps)
    ghost_near_people: float = 0.5  # share of false tracks born beside a visible person
    ghost_speed: float = 0.5  # m/s, largest speed of a false track not born beside someone
    # m: two reported people whose centres come this close ... (ORCA humans keep their centres
    # >= 0.75 m apart, 2 radii + safety_space, so a smaller value never fires in simulated crowds)
    id_switch_dist: float = 0.9
    id_switch_prob: float = 0.0  # ... swap ids (from then on) with this probability
    birth_delay_steps: int = 0  # a newly seen person is withheld for this many detected steps
    # s a confirmed track survives without detections: a person seen again within it keeps
    # their id and is reported at once; later they are a new track (new id, birth delay again).
    reacquire_s: float = math.inf
    # s, age of the content delivered: Tracks at t describe the world at t - latency_s
    # (interpolated between steps) but are stamped t (see sim/tracker.py).
    latency_s: float = 0.0
    # A people detector, no tracker (DR-SPAAM's PoseArray): positions only, no ids, no
    # velocities. The robot's side makes them up with the ROS bridge's nearest-neighbour
    # tracker (ohsn_common/association.py), so the benchmark pays what a robot would.
    detections: bool = False

    def __post_init__(self) -> None:
        if self.range <= 0 or self.n_rays < 1 or not 0 < self.fov_deg <= 360:
            raise ValueError("need range > 0, n_rays >= 1, 0 < fov_deg <= 360")
        rates = (self.position_noise, self.velocity_noise, self.noise_corr_s,
                 self.noise_range_gain, self.ghost_rate, self.ghost_speed, self.id_switch_dist,
                 self.latency_s)  # fmt: skip
        if min(rates) < 0:
            raise ValueError("noise levels, noise_corr_s, noise_range_gain, ghost_rate, "
                             "ghost_speed, id_switch_dist and latency_s must be >= 0")  # fmt: skip
        for name in ("miss_prob", "ghost_near_people", "id_switch_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1]")
        if self.miss_prob >= 1.0:
            raise ValueError("miss_prob must be < 1 (nobody would ever be seen)")
        if self.ghost_life_s <= 0 or self.reacquire_s <= 0 or self.birth_delay_steps < 0:
            raise ValueError("need ghost_life_s > 0, reacquire_s > 0, birth_delay_steps >= 0")

    @property
    def is_perfect_tracker(self) -> bool:
        """No tracker effect is on: the observation is the visible truth (today's sensing)."""
        return (
            self.position_noise == self.velocity_noise == self.miss_prob == self.ghost_rate == 0
            and self.id_switch_prob == self.latency_s == 0
            and self.birth_delay_steps == 0
            and self.reacquire_s == math.inf
            and not self.detections
        )


@dataclass(frozen=True)
class SpawnConfig:
    """Where the robot and the ORCA humans start."""

    arena_half: float = 6.0  # robot start and goal uniform in [-a, a]²
    min_start_goal_dist: float = 8.0  # m
    circle_radius: float = 6.0 * math.sqrt(2.0)  # m, humans start on this circle
    noise: float = 0.5  # m, uniform jitter of human start and goal
    clearance: float = 0.2  # m of free space required between spawned agents


@dataclass(frozen=True)
class RecordedConfig:
    """Humans replayed from an ETH/UCY file instead of simulated by ORCA."""

    file: str = ""  # path, relative to the scenario file if not absolute
    # Seconds per unit of the frame-id column (see recorded.py): 0.04 for UCY and ETH-hotel
    # (25 fps, rows every 10 frames = 0.4 s), 1/15 for ETH-univ (`biwi_eth`, 15 fps, every 6).
    frame_period_s: float = 0.04
    min_start_goal_dist: float = 8.0  # m, shrunk for small scenes (see scenarios.py)
    # Episodes start within this share of the recording's time: training on its start and
    # evaluating on its end keeps the two apart (e.g. [0, 0.7] and [0.8, 1]).
    span: tuple[float, float] = (0.0, 1.0)

    def __post_init__(self) -> None:
        if not (self.frame_period_s > 0 and math.isfinite(self.frame_period_s)):
            raise ValueError("frame_period_s must be a positive number of seconds")
        if len(self.span) != 2 or not 0.0 <= self.span[0] < self.span[1] <= 1.0:
            raise ValueError("span must be [start, end] with 0 <= start < end <= 1")


@dataclass(frozen=True)
class FairStartConfig:
    """A start no method could survive is no test of the method (docs/design.md §2, fair start).

    The robot's start is kept only if no person, moving as they will with the
    robot standing still (simulated: the crowd rolled forward; recorded: their
    real future), comes within r_r + r_h + margin of it in the first `window_s`;
    the goal only if nobody is that close to it within ±goal_window_s of the
    expected arrival (straight-line distance at v_max). Otherwise the episode is
    drawn again from the same seed stream.
    """

    window_s: float = 2.0
    margin: float = 0.2  # m
    goal_window_s: float = 1.0
    max_draws: int = 500


@dataclass(frozen=True)
class MetricsConfig:
    discomfort_dist: float = 0.25  # m of surface distance (AIR)
    frozen_speed: float = 0.05  # m/s; slower than this away from the goal counts as frozen
    frozen_goal_dist: float = 1.0  # m; "away from the goal"
    # m of surface distance: personal-space compliance (Francis et al. 2023's 0.5 m; surface,
    # not centre, since two 0.3 m discs 0.5 m apart centre to centre have already collided)
    personal_space_dist: float = 0.5


@dataclass(frozen=True)
class Scenario:
    name: str = "custom"
    humans_source: Literal["orca", "recorded"] = "orca"
    dt: float = 0.25  # s
    time_limit: float = 50.0  # s, timeout when t >= time_limit
    robot: RobotConfig = field(default_factory=RobotConfig)
    humans: HumanConfig = field(default_factory=HumanConfig)
    orca: OrcaConfig = field(default_factory=OrcaConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    spawn: SpawnConfig = field(default_factory=SpawnConfig)
    recorded: RecordedConfig = field(default_factory=RecordedConfig)
    fair_start: FairStartConfig = field(default_factory=FairStartConfig)
    metrics: MetricsConfig = field(default_factory=MetricsConfig)
    map: MapConfig = field(default_factory=MapConfig)  # static walls; empty = the open plane
    # Where the robot and people start and go among walls (docs/buildings.md); the default
    # is the open plane's draw, so every scenario without a [layout] is as it was.
    layout: LayoutConfig = field(default_factory=LayoutConfig)

    def __post_init__(self) -> None:
        if self.dt <= 0 or self.time_limit <= self.dt:
            raise ValueError("need dt > 0 and time_limit > dt")
        if self.humans_source == "recorded" and not self.recorded.file:
            raise ValueError("humans_source = 'recorded' needs recorded.file")

    @property
    def max_steps(self) -> int:
        return math.ceil(self.time_limit / self.dt - 1e-9)
