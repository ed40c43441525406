"""The robot's track filter as each consuming service runs it (Stage I, Stage II, the MPC).

Every service that reads Tracks filters them itself, with the same code and parameters
(ohsn_common/tracking/, a profile's [tracking]), so all three see the same tracks without
another hop on the control path, and exactly what the in-process methods see
(interfaces/episode.py). A service that missed messages (a restart, a full inbox) converges
again within a second. What the filter refuses is counted in the service's heartbeat.
"""

from __future__ import annotations

from ohsn_common import bodies
from ohsn_common.messages import Message
from ohsn_common.state import Observation
from ohsn_common.tracking.config import TrackFilterConfig
from ohsn_common.tracking.filter import TrackFilter


class FilteredTracks:
    def __init__(self, cfg: TrackFilterConfig) -> None:
        self.filter = TrackFilter(cfg)
        self._counted = dict(self.filter.counts)

    def of(self, tracks: Message, odom: Message) -> Observation:
        """The filtered tracks of one Tracks message and its Odometry (every pair, in order)."""
        return self.filter.step(bodies.observation_of(tracks), bodies.robot_of(odom))

    def reset(self) -> None:
        """Time ran backwards (a new episode, a restarted source): start again."""
        self.filter.reset()

    def count_into(self, rt) -> None:
        """Add what the filter refused since the last call to the service's counters."""
        for name, n in self.filter.counts.items():
            if n != self._counted[name]:
                rt.count(name, n - self._counted[name])
                self._counted[name] = n
