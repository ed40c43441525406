"""Which parameters a profile's services get (`ohsn up`): the profile's tables, or the scenario's.

The tables themselves (and how a service reads them) are in ohsn_common/params.py.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ohsn_common.errors import ConfigError
from ohsn_common.params import FROM_SCENARIO, ServiceParams, for_scenario, set_fields

if TYPE_CHECKING:
    from ohsn_common.launch.launcher import Profile


def last_flag(args: list[str], name: str, default: str | None = None) -> str | None:
    """The value a service's parser will see for `name` in `args` (the last one wins)."""
    values = [args[i + 1] for i, a in enumerate(args[:-1]) if a == name]
    return values[-1] if values else default


def suite_scenario(spec: str) -> str:
    """A scenario of a shipped suite by its name (`doorway`: the buildings suite's
    sim/suite/doorway.toml); any other spec as it is. A built-in name wins."""
    from ohsn_common.sim.scenarios import BUILTIN, SUITE_DIR, SUITES

    if spec not in BUILTIN and any(spec in names for names in SUITES.values()):
        return str(SUITE_DIR / f"{spec}.toml")
    return spec


def resolve_params(profile: Profile, opts: dict[str, Any]) -> tuple[ServiceParams, str]:
    """The services' parameters and the log line saying where they come from.

    With the simulator as source (either clock) the simulated robot is the robot: the
    scenario's robot, humans.radius, orca and dt replace the profile's, so that `ohsn up`
    plans as the in-process `ohsn bench` does on that scenario. The scenario is loaded here,
    so a bad one stops the profile before anything starts, and opts["scenario"] is set to it:
    the simulator then runs exactly the world the parameters came from. A suite's scenario may
    be named (`--scenario doorway`): the simulator gets its file.
    """
    from ohsn_common.sim.scenarios import DEFAULT_SCENARIO, load_scenario

    own = set_fields(profile.params)
    source = next((s for s in profile.services if s.name == "sim_source"), None)
    if source is None:  # a real robot (ros2_bridge): the profile's tables are the robot
        return profile.params, f"parameters: {', '.join(own) or 'the defaults'} from the profile"
    # sim_source's default, passed to it explicitly, so that parameters and world agree
    spec = suite_scenario(
        str(opts.get("scenario") or last_flag(source.args, "--scenario", DEFAULT_SCENARIO))
    )
    sc = load_scenario(spec, _frame_period(opts, source.args))
    opts["scenario"] = spec
    replaced = set_fields(profile.params, FROM_SCENARIO)
    rest = [n for n in own if n not in replaced]
    note = f"parameters: robot, humans.radius, orca and dt from the scenario {sc.name}"
    if replaced:
        note += f" (over the profile's {', '.join(replaced)})"
    if rest:
        note += f", {', '.join(rest)} from the profile"
    return for_scenario(profile.params, sc), note


def _frame_period(opts: dict[str, Any], source_args: list[str]) -> float | None:
    period = opts.get("frame_period") or last_flag(source_args, "--frame-period")
    try:
        return None if period is None else float(period)
    except ValueError:
        raise ConfigError(f"sim_source --frame-period: expected seconds, got {period!r}") from None
