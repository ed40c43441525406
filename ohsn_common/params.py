"""The deployed services' parameters: a profile's [robot], [humans], [orca], [mpc], [fallback],
[ros2] (read by the ROS 2 bridge only).

Nav2's way: one parameters file, a typed struct per table. A profile sets a
subset of fields, the code's defaults fill the rest, and the strict loader
(`dataconf`) rejects an unknown key or a wrong type with its dotted path
("mpc.q_goal: ...") before any service starts. `ohsn up` resolves them once,
writes them to its run folder (`params.toml`) and hands each service that
reads them `--params FILE`; a service started by hand without it gets the
defaults.

With the simulator as the perception source the simulated world is the
robot's world: the scenario's robot, humans.radius, orca and dt win over the
profile's (`for_scenario`), so `ohsn up` plans with exactly the parameters
of the in-process `ohsn bench` on that scenario.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ohsn_common.dataconf import from_dict, load_toml
from ohsn_common.errors import ConfigError
from ohsn_common.interfaces.fallback import FallbackConfig
from ohsn_common.mpc.config import MpcConfig
from ohsn_common.ros2.config import Ros2Config
from ohsn_common.sim.config import OBS_WALL_MARGIN, OrcaConfig, RobotConfig, Scenario
from ohsn_common.tracking.config import TrackFilterConfig, for_sensor


@dataclass(frozen=True)
class PeopleModel:
    """What the planner assumes of the people it meets (a scenario's `humans.radius`)."""

    radius: float = 0.3  # m

    def __post_init__(self) -> None:
        if self.radius <= 0:
            raise ValueError("radius must be positive")


@dataclass(frozen=True)
class ServiceParams:
    robot: RobotConfig = field(default_factory=RobotConfig)
    humans: PeopleModel = field(default_factory=PeopleModel)
    orca: OrcaConfig = field(default_factory=OrcaConfig)  # the social predictor's crowd model
    mpc: MpcConfig = field(default_factory=MpcConfig)
    fallback: FallbackConfig = field(default_factory=FallbackConfig)
    ros2: Ros2Config = field(default_factory=Ros2Config)  # the ROS 2 robot (ros2_bridge only)
    # The track filter of Stage I, Stage II and the MPC: pos_std / vel_std are your tracker's.
    tracking: TrackFilterConfig = field(default_factory=TrackFilterConfig)

    def world(self) -> Scenario:
        """The planner's model of the world as a Scenario (what make_planner takes): its time
        step is the MPC's, as in the in-process methods (MpcConfig(dt=sc.dt))."""
        sc = Scenario()
        humans = dataclasses.replace(sc.humans, radius=self.humans.radius)
        return dataclasses.replace(
            sc, dt=self.mpc.dt, robot=self.robot, humans=humans, orca=self.orca
        )


TABLES = tuple(f.name for f in dataclasses.fields(ServiceParams))
# What a simulated scenario decides (for_scenario): the profile's values of these are replaced.
FROM_SCENARIO = ("robot", "humans", "orca", "mpc.dt", "mpc.wall_reach", "mpc.map_required",
                 "fallback.period_s", "tracking.pos_std", "tracking.vel_std")  # fmt: skip


def params_from(data: dict[str, Any], where: str) -> ServiceParams:
    """The tables of `data` (a profile's or a params file's) as typed configs; strict."""
    try:
        return from_dict(ServiceParams, data)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def for_scenario(params: ServiceParams, sc: Scenario) -> ServiceParams:
    """`params` with the simulated world's robot, people and time step: the control period
    (mpc.dt, fallback.period_s) is the simulator's step, and the track filter is calibrated to
    the simulated tracker (as the in-process methods' is)."""
    return dataclasses.replace(
        params,
        tracking=for_sensor(sc.sensor, params.tracking),
        robot=sc.robot,
        humans=PeopleModel(sc.humans.radius),
        orca=sc.orca,
        mpc=dataclasses.replace(
            params.mpc,
            dt=sc.dt,
            wall_reach=sc.sensor.range + OBS_WALL_MARGIN,
            map_required=not sc.map.empty,
        ),
        fallback=dataclasses.replace(params.fallback, period_s=sc.dt),
    )


def set_fields(params: ServiceParams, only: tuple[str, ...] = TABLES) -> list[str]:
    """Dotted names of the fields that differ from the defaults, among `only` (tables or
    table.field names): what a profile set, for the log line saying what the scenario replaced."""
    out = []
    for table in TABLES:
        ours, default = getattr(params, table), getattr(ServiceParams(), table)
        for f in dataclasses.fields(ours):
            name = f"{table}.{f.name}"
            changed = getattr(ours, f.name) != getattr(default, f.name)
            if changed and (table in only or name in only):
                out.append(name)
    return out


def dumps(params: ServiceParams) -> str:
    """TOML text that params_from reads back as `params` (every field written: the run folder
    then says exactly what the services used). The values are scalars, and JSON's spelling of a
    number, a boolean or a plain string is TOML's; a list is written as an array and a nested
    table (ros2.fixed_frames) inline."""
    lines = ["# The services' parameters as `ohsn up` resolved them (ohsn_common/params.py)."]
    for table in TABLES:
        lines.append(f"\n[{table}]")
        obj = getattr(params, table)
        lines += [f"{f.name} = {_toml(getattr(obj, f.name))}" for f in dataclasses.fields(obj)]
    return "\n".join(lines) + "\n"


def _toml(value: Any) -> str:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        inner = ", ".join(
            f"{f.name} = {_toml(getattr(value, f.name))}" for f in dataclasses.fields(value)
        )
        return "{" + inner + "}"
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return json.dumps(value)


def write(params: ServiceParams, path: Path) -> Path:
    path.write_text(dumps(params))
    return path


def add_params_arg(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument(
        "--params",
        type=Path,
        metavar="FILE",
        help="[robot], [humans], [orca], [mpc], [fallback], [ros2] tables (`ohsn up` writes its "
        "run folder's params.toml from the profile); default: the code's defaults",
    )
    return p


def load_params(args: argparse.Namespace) -> ServiceParams:
    """A service's typed parameters from its --params file (the defaults without one)."""
    path = getattr(args, "params", None)
    if path is None:
        return ServiceParams()
    return params_from(load_toml(Path(path)), str(path))
