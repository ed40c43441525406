"""What a tracker may leave out, made up here: velocities from successive poses per id, and
ids for detections that have none (nearest-neighbour association with gating).

Both are small on purpose. The estimator is a least-squares line through an id's last few
positions (a finite difference is too noisy at ETH/UCY's 2.5 Hz: sqrt(2) sigma / dt). The
tracker predicts each track at constant velocity, pairs detections with predictions greedily
by distance within a gate, lets an unmatched track coast a while (a missed detection is not
a new person) and starts a track for each detection left over. Its costs: a crossing of two
people closer than their step can swap ids, a person missed longer than the coast time comes
back as a new id, and a new track's velocity is zero until its second sighting.

The ROS 2 bridge runs them on a tracker's messages (ros2/people.py), and the simulator on its
`detections` sensing (sim/tracker.py), so the benchmark pays exactly what a robot would; numpy
only, below both.
"""

from __future__ import annotations

from collections import OrderedDict, deque
from collections.abc import Hashable

import numpy as np

WINDOW = 4  # positions per id in the velocity fit
WINDOW_S = 1.5  # ... none older than this
IDS_CAP = 4096  # ids remembered (a tracker may invent a new one per person): the least recent go
GATE_M = 1.0  # a detection farther than this from every prediction starts a new track
COAST_S = 1.0  # an unmatched track is kept this long
MAX_DETECTIONS = 256  # per message: the association is O(n m), a flood must not stall it


class IdMap:
    """A tracker's identities (ints or strings) -> our stable int ids, the most recent IDS_CAP."""

    def __init__(self) -> None:
        self._ids: OrderedDict[Hashable, int] = OrderedDict()
        self._next = 0

    def of(self, key: Hashable) -> int:
        i = self._ids.pop(key, None)
        if i is None:
            i, self._next = self._next, self._next + 1
        self._ids[key] = i  # the most recently seen goes last
        while len(self._ids) > IDS_CAP:
            self._ids.popitem(last=False)
        return i

    def __len__(self) -> int:
        return len(self._ids)


class VelocityEstimator:
    """Per id, the slope of a least-squares line through its last WINDOW positions."""

    def __init__(self) -> None:
        self._hist: OrderedDict[int, deque[tuple[float, np.ndarray]]] = OrderedDict()

    def update(self, t: float, ids: np.ndarray, pos: np.ndarray) -> np.ndarray:
        vel = np.zeros_like(pos, dtype=float)
        for j, i in enumerate(ids.tolist()):
            h = self._hist.pop(i, None) or deque(maxlen=WINDOW)
            if h and not 0.0 < t - h[-1][0] <= WINDOW_S:
                h.clear()  # a repeated stamp, a jump back in time or a long gap: start over
            while h and t - h[0][0] > WINDOW_S:
                h.popleft()
            h.append((t, pos[j].astype(float)))
            self._hist[i] = h
            vel[j] = slope(h)
        while len(self._hist) > IDS_CAP:
            self._hist.popitem(last=False)
        return vel


def slope(h: deque[tuple[float, np.ndarray]]) -> np.ndarray:
    if len(h) < 2:
        return np.zeros(2)
    ts = np.array([s[0] for s in h])
    ps = np.array([s[1] for s in h])
    dt = ts - ts.mean()
    return (dt[:, None] * (ps - ps.mean(axis=0))).sum(axis=0) / float((dt * dt).sum())


class NearestNeighbourTracker:
    """Ids and velocities for id-less detections (see the module's docstring)."""

    def __init__(self, gate_m: float = GATE_M, coast_s: float = COAST_S) -> None:
        self.gate_m, self.coast_s = gate_m, coast_s
        self.tracks: dict[int, tuple[np.ndarray, np.ndarray, float]] = {}  # id -> pos, vel, t
        self.est = VelocityEstimator()
        self._next = 0

    def step(self, t: float, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pos = pos[:MAX_DETECTIONS]
        self.tracks = {i: s for i, s in self.tracks.items() if 0.0 <= t - s[2] <= self.coast_s}
        ids = np.full(len(pos), -1, dtype=np.int64)
        free = set(self.tracks)
        for d, j, i in self._pairs(t, pos):
            if d > self.gate_m:
                break
            if ids[j] < 0 and i in free:
                ids[j] = i
                free.discard(i)
        for j in np.flatnonzero(ids < 0).tolist():
            ids[j] = self._next
            self._next += 1
        vel = self.est.update(t, ids, pos)
        for j, i in enumerate(ids.tolist()):
            self.tracks[i] = (pos[j], vel[j], t)
        return ids, vel

    def _pairs(self, t: float, pos: np.ndarray) -> list[tuple[float, int, int]]:
        if not self.tracks or not len(pos):
            return []
        keys = list(self.tracks)
        pred = np.array([p + v * (t - t0) for p, v, t0 in (self.tracks[i] for i in keys)])
        d = np.linalg.norm(pos[:, None, :] - pred[None, :, :], axis=2)
        js, ks = np.nonzero(d <= self.gate_m)
        return sorted((float(d[j, k]), int(j), keys[k]) for j, k in zip(js, ks, strict=True))
