"""The route the ORCA and social-force robots follow among walls (docs/buildings.md).

The known map and its route live in one place, `ohsn_common.maps.known` (Stage III's
planner uses the same class); the baselines head for the route's next waypoint
(`KnownMap.aim`). In the open plane nothing is ever seen and the aim is the goal itself.
"""

from __future__ import annotations

from ohsn_common.maps.known import MARGIN, KnownMap

__all__ = ["MARGIN", "KnownMap"]
