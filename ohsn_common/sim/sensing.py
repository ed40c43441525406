"""Sensing presets: what a perfect, a 2D-lidar and an RGB-D camera people tracker report.

One place for them: `PRESETS`. A preset is a whole `[sensor]` table
(docs/sensing.md gives each value and where it comes from). Two ways in:
- `ohsn bench --sensing perfect,lidar-tracker` runs every scenario once per
  preset, as `mid@lidar-tracker` (`with_sensing`); the preset replaces the
  scenario's whole sensor table and the crowd stays the same (the sensor is
  no part of the crowd's seed), so the runs are a paired comparison;
- a scenario file's `[sensor]` may name `preset = "lidar-tracker"` and
  override some of its fields (`expand_sensor_table`).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from ohsn_common.errors import ConfigError
from ohsn_common.sim.config import Scenario, SensorConfig

PRESETS: dict[str, SensorConfig] = {
    # Today's sensing: every person some ray hits, exact, at once, under their own id.
    "perfect": SensorConfig(),
    # A 2D lidar at knee height (270°, 0.25° steps) with a detector such as DR-SPAAM and a
    # nearest-neighbour tracker (SPENCER-like). Values: docs/sensing.md.
    "lidar-tracker": SensorConfig(
        fov_deg=270.0,
        n_rays=1080,
        position_noise=0.08,
        velocity_noise=0.2,
        noise_corr_s=0.5,
        miss_prob=0.1,
        ghost_rate=0.2,
        ghost_life_s=1.0,
        id_switch_prob=0.1,
        birth_delay_steps=1,
        reacquire_s=1.0,
        latency_s=0.1,
    ),
    # A people detector without a tracker (DR-SPAAM publishing a PoseArray): exact positions
    # of everyone in view, but no ids and no velocities; the nearest-neighbour tracker of the
    # ROS bridge gives both (the cost of id-less input, apart from any noise).
    "detections": SensorConfig(detections=True),
    # A forward RGB-D camera (~87° wide, e.g. a RealSense D435) with an image detector and
    # tracker: narrower, noisier with distance, later, more misses, fewer false tracks.
    "camera-tracker": SensorConfig(
        range=6.0,
        fov_deg=90.0,
        n_rays=360,
        position_noise=0.08,
        velocity_noise=0.3,
        noise_corr_s=0.5,
        noise_range_gain=0.15,
        miss_prob=0.15,
        ghost_rate=0.1,
        ghost_life_s=0.75,
        id_switch_prob=0.1,
        birth_delay_steps=1,
        reacquire_s=1.0,
        latency_s=0.15,
    ),
}


def preset(name: str) -> SensorConfig:
    if name not in PRESETS:
        raise ConfigError(f"unknown sensing preset {name!r}: use one of {', '.join(PRESETS)}")
    return PRESETS[name]


def sensing_name(sensor: SensorConfig) -> str:
    """The preset this sensor table is, or 'custom'."""
    return next((n for n, p in PRESETS.items() if p == sensor), "custom")


def sensor_changes(sensor: SensorConfig) -> dict[str, Any]:
    """The fields of a sensor table that differ from perfect sensing (for results.json)."""
    default = SensorConfig()
    return {
        f.name: getattr(sensor, f.name)
        for f in dataclasses.fields(sensor)
        if getattr(sensor, f.name) != getattr(default, f.name)
    }


def with_sensing(scenarios: list[Scenario], spec: str | None) -> list[Scenario]:
    """Every scenario once per preset named in `spec` (a comma list), named `scenario@preset`;
    no spec: the scenarios as they are."""
    if not spec:
        return scenarios
    names = list(dict.fromkeys(s.strip() for s in spec.split(",") if s.strip()))
    if not names:
        raise ConfigError("--sensing: no preset given")
    sensors = [(n, preset(n)) for n in names]
    return [
        dataclasses.replace(sc, name=f"{sc.name}@{n}", sensor=sensor)
        for sc in scenarios
        for n, sensor in sensors
    ]


def expand_sensor_table(table: dict[str, Any], where: str = "sensor") -> dict[str, Any]:
    """A TOML `[sensor]` table with `preset = NAME`: the preset's fields, overridden by the
    table's others. Without `preset` the table is returned as it is (defaults = perfect)."""
    if "preset" not in table:
        return table
    rest = dict(table)
    name = rest.pop("preset")
    if not isinstance(name, str):
        raise ConfigError(f"{where}.preset: expected a preset name, got {name!r}")
    try:
        base = preset(name)
    except ConfigError as exc:
        raise ConfigError(f"{where}.preset: {exc}") from None
    # Only the preset's non-default fields: the strict loader fills the rest and checks all.
    return sensor_changes(base) | rest
