"""The track filter: a people tracker's reports in, smoothed tracks with their uncertainty out.

It stands between the tracks and everything that uses them (Stage I, Stage II, the MPC
and its predictors), in-process and in each service alike, so a real tracker's output is
filtered exactly as in the benchmark. Per track id, two constant-velocity Kalman filters
(steady and manoeuvring) mixed as an interacting multiple model (kalman.py):
- a report that is not finite, or far outside what its track predicts (a 100 m jump), is
  refused and counted, and the track goes on as predicted; the tracker insisting
  `restart_after` times in a row restarts the track where it says;
- a person the tracker stops reporting is predicted on (coasts) for `coast_s`, then dropped;
  one the sensor cannot see from the robot's pose (behind it, out of range) for
  `unseen_coast_s`: a narrow camera must not forget who just left its view;
- a message stamped at or before the last one changes nothing and is counted.
The output is an Observation whose `cov` holds each track's (var_p, cov_pv, var_v), carried
forward by the tracker's latency.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ohsn_common.state import Observation, RobotState
from ohsn_common.tracking import kalman
from ohsn_common.tracking.config import TrackFilterConfig

# What the filter counts (the services add these to their heartbeat counters).
COUNTS = ("nonfinite_tracks", "gated_tracks", "restarted_tracks", "stale_tracks")


class TrackFilter:
    def __init__(self, cfg: TrackFilterConfig | None = None, capacity: int = 32) -> None:
        self.cfg = cfg or TrackFilterConfig()
        self.counts = dict.fromkeys(COUNTS, 0)
        c = self.cfg
        self._q = np.array([c.steady_accel_std**2, c.turn_accel_std**2])
        self._state = np.zeros((capacity, kalman.MODELS, 4))  # per model: x, y, vx, vy
        self._cov = np.zeros((capacity, kalman.MODELS, 3))  # var_p, cov_pv, var_v (each axis)
        self._mu = np.zeros((capacity, kalman.MODELS))  # the models' probabilities
        self._active = np.zeros(capacity, dtype=np.bool_)
        self._seen = np.zeros(capacity)  # t of the last report taken
        self._refused = np.zeros(capacity, dtype=np.int64)  # reports refused in a row
        self._ids = np.zeros(capacity, dtype=np.int64)
        self._slot: dict[int, int] = {}
        self._t: float | None = None
        self._exact_last = Observation(0.0)

    def reset(self) -> None:
        """A new episode (or a restarted tracker): no track, no time."""
        self._active[:] = False
        self._slot.clear()
        self._t = None

    def step(self, obs: Observation, robot: RobotState | None = None) -> Observation:
        """The tracks at obs.t: the reported ids (in report order), then the coasting ones.
        `robot`: where the robot is (without it, every lost track coasts for coast_s)."""
        if self._t is not None and not obs.t > self._t:
            self.counts["stale_tracks"] += len(obs)
            return self._exact_last if self.cfg.exact else self._output(self._t, [], obs)
        if self.cfg.exact:
            self._t = obs.t
            self._exact_last = self._exact(obs)
            return self._exact_last
        if self._t is not None:
            dt = obs.t - self._t
            kalman.predict(
                self._state, self._cov, self._mu, self._active, dt, self._q, self.cfg.p_stay
            )
        self._t = obs.t
        reported = self._fuse(obs)
        self._drop_lost(obs.t, robot)
        return self._output(obs.t, reported, obs)

    def _exact(self, obs: Observation) -> Observation:
        """An exact tracker's reports (no noise, no misses): the limit of the filter, which then
        takes each report as it is. Only what no tracker may send is refused."""
        z = np.concatenate([obs.pos, obs.vel], axis=1).reshape(-1, 4)
        keep = np.all(np.isfinite(z), axis=1)
        self.counts["nonfinite_tracks"] += len(obs) - int(np.count_nonzero(keep))
        _, first = np.unique(obs.ids, return_index=True)
        if keep.all() and len(first) == len(obs):
            return dataclasses.replace(obs, cov=np.zeros((len(obs), 3)))
        once = np.zeros(len(obs), dtype=bool)
        once[first] = True
        rows = np.flatnonzero(keep & once)  # the first report of each id, in report order
        return dataclasses.replace(
            obs, ids=obs.ids[rows], pos=obs.pos[rows], vel=obs.vel[rows],
            cov=np.zeros((len(rows), 3)),
        )  # fmt: skip

    # -- one update ----------------------------------------------------------------------------
    def _fuse(self, obs: Observation) -> list[int]:
        """Each finite report into its id's track (a new id starts one); the slots reported."""
        z = np.concatenate([obs.pos, obs.vel], axis=1).reshape(-1, 4)
        get = self._slot.get
        slots = [get(tid, -1) for tid in obs.ids.tolist()]
        if -1 not in slots and len(set(slots)) == len(slots) and np.isfinite(z).all():
            # The usual step: every report, finite, goes on a track of its own. The same as the
            # loop below, without its per-report Python (a third of the filter's time).
            if slots:
                self._correct(np.array(slots), z, obs.t)
            return slots
        return self._fuse_each(obs, z)

    def _fuse_each(self, obs: Observation, z: np.ndarray) -> list[int]:
        """_fuse report by report: new ids, repeated ids and non-finite reports."""
        finite = np.all(np.isfinite(z), axis=1)
        self.counts["nonfinite_tracks"] += len(obs) - int(np.count_nonzero(finite))
        reported: list[int] = []
        taken: set[int] = set()
        old_slots: list[int] = []
        old_rows: list[int] = []
        for k, (tid, ok) in enumerate(zip(obs.ids.tolist(), finite.tolist())):
            if not ok:
                continue
            slot = self._slot.get(tid)
            if slot is None:
                slot = self._new_slot(tid)
                self._start(slot, z[k], obs.t)
            elif slot in taken:
                continue  # the same id twice in one message: the first report counts
            else:
                old_slots.append(slot)
                old_rows.append(k)
            taken.add(slot)
            reported.append(slot)
        if old_slots:
            self._correct(np.array(old_slots), z[old_rows], obs.t)
        return reported

    def _correct(self, slots: np.ndarray, z: np.ndarray, t: float) -> None:
        """Kalman updates of existing tracks; refused reports counted, insistent ones restart."""
        c = self.cfg
        d2 = np.empty(len(slots))
        r_p, r_v = c.pos_std**2, c.vel_std**2
        kalman.update(self._state, self._cov, self._mu, slots, z, r_p, r_v, c.gate_chi2, d2)
        taken = d2 <= c.gate_chi2
        self._seen[slots[taken]] = t
        self._refused[slots[taken]] = 0
        if taken.all():
            return
        for slot, row in zip(slots[~taken], np.flatnonzero(~taken)):
            self._refused[slot] += 1
            if self._refused[slot] >= c.restart_after:
                self._start(int(slot), z[row], t)
                self.counts["restarted_tracks"] += 1
            else:
                self.counts["gated_tracks"] += 1

    def _start(self, slot: int, z: np.ndarray, t: float) -> None:
        c = self.cfg
        self._state[slot] = z
        self._cov[slot] = (c.pos_std**2, 0.0, c.vel_std**2)
        self._mu[slot] = 1.0 / kalman.MODELS
        self._seen[slot] = t
        self._refused[slot] = 0

    def _drop_lost(self, t: float, robot: RobotState | None) -> None:
        c = self.cfg
        lost = self._active & (t - self._seen > c.coast_s + 1e-9)
        if not lost.any():
            return
        if robot is not None:
            lost &= self._in_view(robot) | (t - self._seen > c.unseen_coast_s + 1e-9)
        for slot in np.flatnonzero(lost):
            del self._slot[int(self._ids[slot])]
        self._active[lost] = False

    def _in_view(self, robot: RobotState) -> np.ndarray:
        """Which tracks' predicted positions the robot's sensor covers (range, field of view)."""
        c = self.cfg
        pos = self._state[:, 0, :2] * self._mu[:, :1] + self._state[:, 1, :2] * self._mu[:, 1:]
        d = pos - np.array([robot.x, robot.y])
        near = np.hypot(d[:, 0], d[:, 1]) <= c.range
        if c.fov_deg >= 360.0:
            return near
        bearing = np.arctan2(d[:, 1], d[:, 0]) - robot.theta
        off = np.abs((bearing + np.pi) % (2 * np.pi) - np.pi)
        return near & (off <= np.radians(c.fov_deg) / 2)

    def _output(self, t: float, reported: list[int], obs: Observation) -> Observation:
        rows = np.array(reported, dtype=np.int64)
        if np.count_nonzero(self._active) > len(rows):  # the reported slots are active, each once
            coasting = self._active.copy()
            coasting[rows] = False
            others = np.flatnonzero(coasting)
            rows = np.concatenate([rows, others[np.argsort(self._ids[others], kind="stable")]])
        st = np.empty((len(rows), 4))
        cov = np.empty((len(rows), 3))
        kalman.combine(self._state[rows], self._cov[rows], self._mu[rows], st, cov)
        lat = self.cfg.latency_s
        if lat > 0:  # the reports describe t - latency: carry them to t
            st[:, :2] += lat * st[:, 2:]
            cov[:, 0] += 2.0 * lat * cov[:, 1] + lat * lat * cov[:, 2]
            cov[:, 1] += lat * cov[:, 2]
        # What else the observation carries (the walls near the robot) passes through.
        return dataclasses.replace(
            obs, t=t, ids=self._ids[rows].copy(), pos=st[:, :2], vel=st[:, 2:], cov=cov
        )

    # -- slots -----------------------------------------------------------------------------------
    def _new_slot(self, track_id: int) -> int:
        free = np.flatnonzero(~self._active)
        if free.size == 0:
            self._grow()
            free = np.flatnonzero(~self._active)
        slot = int(free[0])
        self._active[slot] = True
        self._ids[slot] = track_id
        self._slot[track_id] = slot
        return slot

    def _grow(self) -> None:
        n = self._state.shape[0]
        self._state = np.concatenate([self._state, np.zeros_like(self._state)])
        self._cov = np.concatenate([self._cov, np.zeros_like(self._cov)])
        self._mu = np.concatenate([self._mu, np.zeros_like(self._mu)])
        self._active = np.concatenate([self._active, np.zeros(n, dtype=np.bool_)])
        self._seen = np.concatenate([self._seen, np.zeros(n)])
        self._refused = np.concatenate([self._refused, np.zeros(n, dtype=np.int64)])
        self._ids = np.concatenate([self._ids, np.zeros(n, dtype=np.int64)])
