"""Method names of `ohsn bench` (DESIGN.md §5) and how each policy is built.

One registry: a name maps to a factory taking the scenario. Parametrised
names (`mpc-h<k>`, `mpc-h<k>-nocoop`) are parsed here too.
"""

from __future__ import annotations

import re
from collections.abc import Callable

from ohsn_common.baselines.base import RobotPolicy
from ohsn_common.errors import OhsnError
from ohsn_common.sim.config import Scenario

Factory = Callable[[Scenario], RobotPolicy]


def _orca(sc: Scenario) -> RobotPolicy:
    from ohsn_common.baselines.orca_robot import OrcaRobot

    return OrcaRobot(sc)


def _sf(sc: Scenario) -> RobotPolicy:
    from ohsn_common.baselines.social_force import SocialForceRobot

    return SocialForceRobot(sc)


FIXED: dict[str, Factory] = {"orca": _orca, "sf": _sf}

# The rows of Table I, in the paper's order; `--methods all` expands to these.
TABLE_I: list[str] = ["orca", "sf"]


def _mpc(m: re.Match[str]) -> Factory:
    h = int(m.group(1))
    variant = m.group(2) or ""

    def build(sc: Scenario) -> RobotPolicy:
        from ohsn_common.mpc.config import MpcConfig
        from ohsn_common.mpc.policy import FixedHorizon, MpcPolicy, NoCoop, OracleCoop

        cfg = MpcConfig(dt=sc.dt)
        if not 1 <= h <= cfg.h_max:
            from ohsn_common.errors import OhsnError

            raise OhsnError(f"horizon {h} outside 1..{cfg.h_max}")
        coop = NoCoop() if variant == "-nocoop" else OracleCoop()
        return MpcPolicy(sc, FixedHorizon(h), coop, cfg)

    build.info = {  # type: ignore[attr-defined]
        "horizon": h,
        "coop_source": "none" if variant == "-nocoop" else "oracle",
    }
    return build


_PARAMETRISED: list[tuple[re.Pattern[str], Callable[[re.Match[str]], Factory]]] = [
    (re.compile(r"^mpc-h(\d+)(-nocoop|-oracle)?$"), _mpc),
]


def known_methods() -> str:
    patterns = ", ".join(p.pattern.strip("^$") for p, _ in _PARAMETRISED)
    return ", ".join(FIXED) + (f"; patterns: {patterns}" if patterns else "")


def factory(name: str) -> Factory:
    if name in FIXED:
        return FIXED[name]
    for pattern, build in _PARAMETRISED:
        m = pattern.match(name)
        if m:
            return build(m)
    raise OhsnError(f"unknown method {name!r}; known: {known_methods()}")


def expand(spec: str) -> list[str]:
    """Comma-separated method list; `all` stands for the Table I rows. Validates every name."""
    names: list[str] = []
    for part in (p.strip() for p in spec.split(",")):
        if not part:
            continue
        for name in TABLE_I if part == "all" else [part]:
            factory(name)
            if name not in names:
                names.append(name)
    if not names:
        raise OhsnError("no methods given")
    return names


def build(name: str, scenario: Scenario) -> RobotPolicy:
    policy = factory(name)(scenario)
    policy.name = name
    return policy
