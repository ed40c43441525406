"""Predictors by name, and the default every MPC method and the MPC service use.

The default is chosen by measurement (docs/stage3.md): with foresight,
constant velocity navigates as well as any of ours in the simulator and
best on the recorded ETH/UCY crowds, where the `social` ORCA roll-out
predicts worse than constant velocity.
"""

from __future__ import annotations

from ohsn_common.errors import OhsnError
from ohsn_common.sim.config import Scenario

DEFAULT_PREDICTOR = "cv"
PREDICTORS = ("cv", "social", "learned", "future")


def make_predictor(kind: str, sc: Scenario):
    if kind == "cv":
        from ohsn_common.predict.cv import ConstantVelocity

        return ConstantVelocity(sc.dt, sc.humans.radius)
    if kind == "social":
        from ohsn_common.predict.social import SocialPredictor

        return SocialPredictor(sc.dt, sc.humans.radius, sc.robot.radius, sc.orca)
    if kind == "learned":
        from ohsn_common.predict.learned import LearnedPredictor

        return LearnedPredictor(sc.dt)
    if kind == "future":
        from ohsn_common.predict.oracle import FuturePredictor

        return FuturePredictor(sc.dt)
    raise OhsnError(f"unknown predictor {kind!r}; known: {', '.join(PREDICTORS)}")
