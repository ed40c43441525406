"""What every tracker adapter returns: people in the message's frame, with what it gave."""

from __future__ import annotations

from collections.abc import Hashable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Detections:
    t: float  # header stamp, s
    frame: str  # header.frame_id
    pos: np.ndarray  # (n, 2), m, in `frame`
    keys: tuple[Hashable, ...] | None  # the tracker's identities (int or str); None: no ids
    vel: np.ndarray | None  # (n, 2), m/s, in `frame`; None: the tracker gives none


def stamp_s(header: Any) -> float:
    return float(header.stamp.sec) + 1e-9 * float(header.stamp.nanosec)


def xy(points: Sequence[Any]) -> np.ndarray:
    """(n, 2) of the x, y of geometry_msgs Points / Vector3s."""
    return np.array([[p.x, p.y] for p in points], dtype=float).reshape(-1, 2)


def detections(msg: Any, pos: np.ndarray, keys=None, vel=None) -> Detections:
    return Detections(stamp_s(msg.header), str(msg.header.frame_id), pos, keys, vel)
