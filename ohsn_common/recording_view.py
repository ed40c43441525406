"""What a recording looks like when it is opened: the blueprint every segment starts with.

The world view takes most of the window, y up as in the world frame (people coloured by
P(cooperative), the simulator's truth faint beneath them, robot with heading and sensing range,
goal, MPC plan); beside it the horizon, solve time and speed plots and the logs. The time panel
is on `sim_time`, paused at its start: a viewer left to play would make `rerun --screenshot-to`
catch whatever moment loading took it to; paused, it always shows the robot, its plan and the
crowd at the start.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ohsn_common.sim.config import HumanConfig, SensorConfig, SpawnConfig

# The recorder sees only the bus, not the scenario: it draws the default sensor range, which
# every built-in scenario uses (a TOML scenario with another range is drawn with this one).
SENSING_RANGE = SensorConfig().range
WORLD = "world"
PLOTS = ("plots/horizon", "plots/solve_ms", "plots/speed")
LOGS = ("log/episodes", "log/mpc_mode", "log/health")
_CIRCLE = np.exp(1j * np.linspace(0.0, 2.0 * np.pi, 65))


def sensing_circle(x: float, y: float, r: float = SENSING_RANGE) -> np.ndarray:
    """(65, 2) closed polyline of radius `r` around (x, y)."""
    return np.column_stack([x + r * _CIRCLE.real, y + r * _CIRCLE.imag])


def arena_half() -> float:
    """Half the side of the square the simulated crowd lives in: people start (and aim) on the
    spawn circle, with jitter, and have a body; the robot starts and aims inside it."""
    spawn = SpawnConfig()
    return spawn.circle_radius + spawn.noise + HumanConfig().radius


def blueprint(half: float | None = None) -> Any:
    """The layout of a recording (`half`: world view bounds ±half m, default the arena)."""
    import rerun.blueprint as rrb  # heavy import, as in recording.py

    a = arena_half() if half is None else half
    world = rrb.Spatial2DView(
        origin="/",  # not /world: the view must apply the y flip logged on /world (`send`)
        contents=f"/{WORLD}/**",
        name="World (people: green yields, red does not)",
        visual_bounds=rrb.VisualBounds2D(x_range=[-a, a], y_range=[-a, a]),
    )
    plots = [rrb.TimeSeriesView(origin=p, name=p.split("/")[-1]) for p in PLOTS]
    logs = rrb.Tabs(
        rrb.TextLogView(origin=LOGS[0], name="Episodes"),
        rrb.TextLogView(
            origin="log", contents=[f"/{e}" for e in LOGS[1:]], name="Modes and health"
        ),
    )
    side = rrb.Vertical(*plots, logs, row_shares=[1, 1, 1, 1.5])
    return rrb.Blueprint(
        rrb.Horizontal(world, side, column_shares=[3, 2]),
        time_panel(rrb),
        collapse_panels=True,
    )


def time_panel(rrb: Any) -> Any:
    """The time panel on the simulation clock, collapsed: one line with the timeline and its
    slider leaves the world view the room. Paused where this rerun-sdk can say so (0.46 dropped
    TimePanel's play_state)."""
    import inspect

    kwargs = {"timeline": "sim_time", "state": "collapsed"}
    if "play_state" in inspect.signature(rrb.TimePanel.__init__).parameters:
        kwargs["play_state"] = "paused"
    return rrb.TimePanel(**kwargs)


def send(rec: Any) -> None:
    """Start a recording (each segment) with the blueprint and the world's orientation."""
    import rerun as rr

    rec.send_blueprint(blueprint())
    # A 2D view draws y downwards (image convention); the world frame has y up (x forward,
    # angles counter-clockwise): flipped, the view shows it as a map, not as its mirror image.
    rec.log(WORLD, rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
