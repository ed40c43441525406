"""Method names of `ohsn bench` (docs/design.md §5) and how each policy is built.

One registry: a name maps to a factory taking the scenario. Parametrised
names (`mpc-h<k>`, `mpc-h<k>-nocoop`) are parsed here too.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ohsn_common import paths
from ohsn_common.errors import OhsnError
from ohsn_common.interfaces.policy import RobotPolicy
from ohsn_common.predict.registry import DEFAULT_PREDICTOR
from ohsn_common.sim.config import Scenario

Factory = Callable[[Scenario], RobotPolicy]


@dataclass(frozen=True)
class Described:
    """A factory with the fields it declares about itself for results.json (method_info)."""

    build: Factory
    info: dict[str, Any]

    def __call__(self, sc: Scenario) -> RobotPolicy:
        return self.build(sc)


def _orca(sc: Scenario) -> RobotPolicy:
    from ohsn_common.baselines.orca_robot import OrcaRobot

    return OrcaRobot(sc)


def _sf(sc: Scenario) -> RobotPolicy:
    from ohsn_common.baselines.social_force import SocialForceRobot

    return SocialForceRobot(sc)


def _stay(sc: Scenario) -> RobotPolicy:
    from ohsn_common.baselines.stay import StayRobot

    return StayRobot()


# Every method known by its exact name (Table I rows, `ours` with its learned horizon included);
# `mpc-h<k>...` and the other patterns are parsed in `factory`.
NAMED: dict[str, Factory] = {"orca": _orca, "sf": _sf, "stay": _stay}

# The rows of Table I, in the paper's order; `--methods all` expands to these.
TABLE_I_ROWS: list[str] = ["orca", "sf"]


def _coop_source(kind: str):
    from ohsn_common.mpc.policy import NoCoop, OracleCoop

    if kind == "stage1":
        from ohsn_common.coop.infer import StageICoop

        return StageICoop()
    return NoCoop() if kind == "none" else OracleCoop()


def mpc_policy(
    sc: Scenario, horizon_source, coop: str, predictor: str, foresight: bool,
    mpc_cfg=None, foresight_cfg=None,
):  # fmt: skip
    from ohsn_common.mpc.planner import make_planner
    from ohsn_common.mpc.policy import MpcPolicy

    planner = make_planner(sc, predictor, foresight, mpc_cfg, foresight_cfg)
    return MpcPolicy(sc, horizon_source, _coop_source(coop), planner=planner)


def _variant(m: re.Match[str], group: int) -> tuple[str, bool]:
    """(predictor, foresight) from the name's suffixes. No suffix: the default predictor with
    foresight. -cv alone is today's MPC (constant velocity, no search); -cv-fs is constant
    velocity with search; -nofs drops the search from any other predictor."""
    if not m.group(group):
        return DEFAULT_PREDICTOR, m.group(group + 1) != "-nofs"
    pred = m.group(group)[1:]
    flag = m.group(group + 1) or ""
    return pred, flag == "-fs" or (pred != "cv" and flag != "-nofs")


def _mpc(m: re.Match[str]) -> Factory:
    """mpc-h<k>: fixed horizon k; P(cooperative) from Stage I, none (-nocoop) or the truth
    (-oracle); the default predictor with foresight, or -cv / -social / -learned / -future
    (-future: the simulator's true future, a yardstick), -nofs: without foresight."""
    from ohsn_common.mpc.config import MpcConfig

    h = int(m.group(1))
    h_max = MpcConfig().h_max
    if not 1 <= h <= h_max:  # here, when the name is read: before any episode runs
        raise OhsnError(f"{m.group(0)}: horizon {h} outside 1..{h_max}")
    coop = {"": "stage1", "-nocoop": "none", "-oracle": "oracle"}[m.group(2) or ""]
    predictor, foresight = _variant(m, 3)

    def build(sc: Scenario) -> RobotPolicy:
        from ohsn_common.mpc.policy import FixedHorizon

        return mpc_policy(sc, FixedHorizon(h), coop, predictor, foresight)

    return Described(
        build, {"horizon": h, "coop_source": coop, "predictor": predictor, "foresight": foresight}
    )


FIXED_HORIZON_FILE = Path(__file__).resolve().parents[1] / "weights" / "fixed_horizon.json"


def best_fixed_horizon() -> int:
    """The single fixed horizon of ablation (i), chosen by `ohsn sweep-horizon --ship`."""
    path = paths.shipped(FIXED_HORIZON_FILE)  # an installed package: the user's --ship, if any
    try:
        return int(json.loads(path.read_text())["horizon"])
    except (OSError, ValueError, KeyError) as exc:
        raise OhsnError(
            f"{path}: no best fixed horizon ({exc}); run "
            "`ohsn sweep-horizon --seed 100 --ship` to choose it on development seeds"
        ) from None


def ship_fixed_horizon(record: dict) -> str:
    """`ohsn sweep-horizon --ship`: record the best single horizon; the message to print.

    What a user expects of --ship is that ours-fixed-h then uses that horizon. In a source
    checkout that means the tracked weights/fixed_horizon.json, which is how the shipped
    file is made (reviewed and committed with the sweep). An installed package is never
    written (pip owns it, an upgrade would undo it, it may be read-only and shared): the
    file goes to $OHSN_HOME/weights/, where best_fixed_horizon() looks first.
    """
    target = paths.ship_path(FIXED_HORIZON_FILE)
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(json.dumps(record, indent=2) + "\n")
    h = record["horizon"]
    if target == FIXED_HORIZON_FILE:
        return f"ours-fixed-h will use h = {h} (wrote {target})"
    return (
        f"ours-fixed-h will use h = {h} when run with this {paths.HOME_ENV} (wrote {target}; "
        "an installed package is never written, its shipped choice stays as it was)"
    )


def _ours(m: re.Match[str]) -> Factory:
    """ours (learned horizon + Stage I), -fixed-h (ablation i), -no-coop (ablation ii); each with
    the default predictor and foresight, or -cv (the paper's constant velocity, no search) etc."""
    horizon = "best_fixed" if m.group(1) == "-fixed-h" else "learned"
    coop = "none" if m.group(1) == "-no-coop" else "stage1"
    predictor, foresight = _variant(m, 2)

    def build(sc: Scenario) -> RobotPolicy:
        from ohsn_common.mpc.policy import FixedHorizon, HorizonSource

        source: HorizonSource
        if horizon == "learned":
            from ohsn_common.horizon.infer import LearnedHorizon

            source = LearnedHorizon(sc.robot)
        else:
            source = FixedHorizon(best_fixed_horizon())
        return mpc_policy(sc, source, coop, predictor, foresight)

    return Described(
        build,
        {"horizon": horizon, "coop_source": coop, "predictor": predictor, "foresight": foresight},
    )


def _learned(algo: str) -> Factory:
    def build(sc: Scenario) -> RobotPolicy:
        from ohsn_common.baselines.learned.policy import LearnedNavPolicy

        return LearnedNavPolicy(algo, sc)

    info: dict[str, dict[str, Any]] = {
        "dsrnn": {"network": "attention over spatial edges + node LSTM (RecurrentPPO)"},
        "gstrl": {
            "network": "human-human + robot-human attention",
            "predictor": "constant velocity, 5 steps",
        },
    }
    return Described(build, info[algo])


NAMED["dsrnn"] = _learned("dsrnn")
NAMED["gstrl"] = _learned("gstrl")
TABLE_I_ROWS.extend(["dsrnn", "gstrl", "ours", "ours-fixed-h", "ours-no-coop"])


_PREDICTOR_SUFFIX = r"(-cv|-social|-learned|-future)?(-nofs|-fs)?"
_PARAMETRISED: list[tuple[re.Pattern[str], Callable[[re.Match[str]], Factory]]] = [
    (re.compile(r"^mpc-h(\d+)(-nocoop|-oracle)?" + _PREDICTOR_SUFFIX + "$"), _mpc),
    (re.compile(r"^ours(-fixed-h|-no-coop)?" + _PREDICTOR_SUFFIX + "$"), _ours),
]


def _one_setting_changed(m: re.Match[str]) -> Factory:
    """`mpc-h8[foresight.kappa_sigma=0.3]`: a variant of `ohsn sweep-mpc`, known by its name
    alone, so that any process (a pool worker, a cluster's node) can build it."""
    from ohsn_common.bench.tune import parse_settings, variant_factory

    ((section, name, value),) = parse_settings([f"{m.group(2)}.{m.group(3)}={m.group(4)}"])
    return variant_factory(m.group(1), section, name, value)


_PARAMETRISED.append(
    (re.compile(r"^(mpc-h[^\[\]]*)\[(\w+)\.(\w+)=([-+0-9.eE]+)\]$"), _one_setting_changed)
)


def known_methods() -> str:
    patterns = ", ".join(p.pattern.strip("^$") for p, _ in _PARAMETRISED)
    return ", ".join(NAMED) + (f"; patterns: {patterns}" if patterns else "")


def factory(name: str) -> Factory:
    if name in NAMED:
        return NAMED[name]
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
        for name in TABLE_I_ROWS if part == "all" else [part]:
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
