"""The track filter's parameters (a profile's `[tracking]` table; docs/sensing.md).

The measurement noise is the tracker's: set `pos_std` and `vel_std` to what
your tracker reports (its datasheet, or the spread of a person standing
still). With the simulator as the source, the scenario's sensor wins, as its
robot and people do (`for_sensor`): the robot's filter is calibrated to its
tracker, as a real robot's would be.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from ohsn_common.sim.config import SensorConfig

# Floors of a simulated tracker's noise for the filter: a tracker with no noise but misses
# or false tracks still gets a (nearly pass-through) filter.
POS_STD_FLOOR_M = 0.01
VEL_STD_FLOOR = 0.02


@dataclass(frozen=True)
class TrackFilterConfig:
    pos_std: float = 0.1  # m, the tracker's position error (std per axis)
    vel_std: float = 0.2  # m/s, the tracker's velocity error (std per axis)
    # How fast people change their velocity, as the std of a white acceleration (m/s^2 per
    # sqrt(s)) in each of the filter's two models: walking steadily and manoeuvring. A model
    # stays in force with probability `p_stay` per step (kalman.py).
    steady_accel_std: float = 0.1
    turn_accel_std: float = 1.5
    p_stay: float = 0.95
    # A person the tracker stops reporting is predicted on for this long (a missed detection,
    # a short occlusion), then dropped. 0: only what the tracker reports this step.
    coast_s: float = 0.5
    # A person the sensor cannot see from where the robot is now (outside its field of view or
    # range: `fov_deg`, `range`, the robot's own sensor) is kept longer: their absence from the
    # tracks says nothing about where they went. Needs the robot's pose (TrackFilter.step).
    unseen_coast_s: float = 2.0
    fov_deg: float = 360.0
    range: float = 1.0e5  # m (the default: no limit)
    # The tracker's delay: its reports describe the world this long before their stamp; the
    # filter's output is carried forward by it (constant velocity).
    latency_s: float = 0.0
    # A report this unlikely under the track's prediction (Mahalanobis d^2 over position and
    # velocity, 4 degrees of freedom; 18.5 is the 99.9 % point) is refused and counted ...
    gate_chi2: float = 18.5
    # ... unless the tracker insists: this many refusals in a row restart the track there (the
    # tracker re-assigned the id, or the person really moved).
    restart_after: int = 3
    # An exact tracker (the simulator's perfect sensing: no noise, no misses, no false tracks):
    # the filter's limit for zero measurement noise, which takes each report as it is.
    exact: bool = False

    def __post_init__(self) -> None:
        values = (self.pos_std, self.vel_std, self.steady_accel_std, self.turn_accel_std,
                  self.gate_chi2)  # fmt: skip
        if not all(math.isfinite(v) and v > 0 for v in values):
            raise ValueError("pos_std, vel_std, the accel_stds and gate_chi2 must be positive")
        if not 0.5 <= self.p_stay < 1.0:
            raise ValueError("p_stay must be in [0.5, 1)")
        coasts = (self.coast_s, self.unseen_coast_s, self.latency_s)
        if not all(math.isfinite(v) and v >= 0 for v in coasts):
            raise ValueError("coast_s, unseen_coast_s and latency_s must be >= 0")
        if not (0 < self.fov_deg <= 360 and self.range > 0):
            raise ValueError("need 0 < fov_deg <= 360 and range > 0")
        if self.restart_after < 1:
            raise ValueError("restart_after must be >= 1")


def for_sensor(sensor: SensorConfig, base: TrackFilterConfig | None = None) -> TrackFilterConfig:
    """The filter calibrated to a simulated tracker: its noise (at least the floors), its field
    of view, range and delay; for perfect sensing, exact (the reports pass unchanged, so the
    ideal case plans exactly as it did before there was a filter)."""
    base = base or TrackFilterConfig()
    perfect = SensorConfig(range=sensor.range, fov_deg=sensor.fov_deg, n_rays=sensor.n_rays)
    return dataclasses.replace(
        base,
        exact=sensor == perfect,
        pos_std=max(sensor.position_noise, POS_STD_FLOOR_M),
        vel_std=max(sensor.velocity_noise, VEL_STD_FLOOR),
        fov_deg=sensor.fov_deg,
        range=sensor.range,
        latency_s=sensor.latency_s,
    )
