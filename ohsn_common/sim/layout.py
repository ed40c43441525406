"""Where things start and go in a world with walls (docs/buildings.md): the scenario's [layout].

Every field defaults to "as in the open plane", so a scenario without a [layout]
table (low, mid, high and every existing TOML) is drawn exactly as before.

A box is [xmin, ymin, xmax, ymax] in metres; an empty box means "the open-plane
rule" (the robot uniform in [-arena_half, arena_half]², humans on the circle).
"""

from __future__ import annotations

from dataclasses import dataclass, field

Box = tuple[float, ...]


def check_box(box: Box, what: str) -> None:
    if box and (len(box) != 4 or not (box[0] <= box[2] and box[1] <= box[3])):
        raise ValueError(f"{what} must be [xmin, ymin, xmax, ymax] with min <= max")


@dataclass(frozen=True)
class FlowConfig:
    """A stream of people: `count` of them start in `start` and walk to `goal`.

    At the goal a person turns back (a new goal in `start`, then `goal` again, ...),
    so the traffic keeps flowing for the whole episode; a goal change (humans.*)
    draws a new point in the box the person is heading to.
    """

    count: int = 0
    cooperative: int = 0  # how many of `count` see the robot and yield to it
    start: Box = ()
    goal: Box = ()

    def __post_init__(self) -> None:
        if self.count < 0 or not 0 <= self.cooperative <= self.count:
            raise ValueError("need count >= 0 and 0 <= cooperative <= count")
        if not self.start or not self.goal:
            raise ValueError("a flow needs a start box and a goal box")
        check_box(self.start, "flow start")
        check_box(self.goal, "flow goal")


@dataclass(frozen=True)
class RoomsConfig:
    """Random rectangles, drawn per episode (like CrowdNav_HEIGHT): count ~ round(N(n, n_std)),
    sides ~ |N(size, size_std)| clipped to [min_size, max_size], centres uniform in [-spread, spread]²,
    inside a square border of half-size `border` (0: no border)."""

    n: int = 0  # mean count; 0 = no random rectangles
    n_std: float = 0.0
    size: float = 1.0  # m, mean side
    size_std: float = 0.6
    min_size: float = 0.2
    max_size: float = 3.0
    spread: float = 5.0  # m
    border: float = 0.0  # m

    def __post_init__(self) -> None:
        if self.n < 0 or self.n_std < 0 or self.size_std < 0:
            raise ValueError("n, n_std and size_std must be >= 0")
        if not 0 < self.min_size <= self.max_size or self.spread <= 0 or self.border < 0:
            raise ValueError("need 0 < min_size <= max_size, spread > 0, border >= 0")


@dataclass(frozen=True)
class LayoutConfig:
    robot_start: Box = ()  # where the robot starts (empty: the open-plane arena)
    robot_goal: Box = ()  # where its goal is drawn
    # Streams of people; empty: the open-plane circle crossing with the humans.* counts.
    flows: tuple[FlowConfig, ...] = ()
    rooms: RoomsConfig = field(default_factory=RoomsConfig)
    clearance: float = 0.1  # m between a drawn start/goal disc and the nearest wall

    def __post_init__(self) -> None:
        check_box(self.robot_start, "layout.robot_start")
        check_box(self.robot_goal, "layout.robot_goal")
        if bool(self.robot_start) != bool(self.robot_goal):
            raise ValueError("give both robot_start and robot_goal, or neither")
        if self.clearance < 0:
            raise ValueError("clearance must be >= 0")

    @property
    def human_count(self) -> int:
        return sum(f.count for f in self.flows)

    @property
    def cooperative_count(self) -> int:
        return sum(f.cooperative for f in self.flows)
