"""The services' parameters (issue 14): typed tables from a profile, strict, and the scenario's
robot, people and time step winning over them when the simulator is the source."""

import dataclasses
from types import SimpleNamespace

import pytest

from ohsn_common.errors import ConfigError
from ohsn_common.interfaces.fallback import FallbackConfig
from ohsn_common.mpc.config import MpcConfig
from ohsn_common.params import (
    ServiceParams,
    dumps,
    for_scenario,
    load_params,
    params_from,
    set_fields,
)
from ohsn_common.sim.config import RobotConfig, Scenario
from ohsn_common.sim.scenarios import scenario_from_toml
from ohsn_common.tracking.config import POS_STD_FLOOR_M, VEL_STD_FLOOR


def test_defaults_are_the_code_defaults():
    p = params_from({}, "x.toml")
    assert p == ServiceParams()
    assert (p.robot, p.mpc, p.fallback) == (RobotConfig(), MpcConfig(), FallbackConfig())
    assert set_fields(p) == []
    assert load_params(SimpleNamespace(params=None)) == ServiceParams()  # a service run by hand


def test_overrides_fill_the_rest_with_defaults():
    p = params_from({"robot": {"v_max": 0.8}, "mpc": {"q_goal": 2, "h_default": 4},
                     "humans": {"radius": 0.25}, "fallback": {"periods_to_stop": 2}}, "x")  # fmt: skip
    assert p.robot.v_max == 0.8 and p.robot.omega_max == RobotConfig().omega_max
    assert p.mpc.q_goal == 2.0 and isinstance(p.mpc.q_goal, float) and p.mpc.h_default == 4
    assert p.humans.radius == 0.25 and p.fallback.periods_to_stop == 2
    assert set_fields(p) == ["robot.v_max", "humans.radius", "mpc.h_default", "mpc.q_goal",
                             "fallback.periods_to_stop"]  # fmt: skip
    assert set_fields(p, ("robot", "mpc.dt")) == ["robot.v_max"]
    # The world the planner is built for: make_planner's Scenario, its dt the MPC's.
    world = p.world()
    assert (world.robot, world.humans.radius, world.dt) == (p.robot, 0.25, p.mpc.dt)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"mpc": {"q_gaol": 1.0}}, r"^prof\.toml: mpc\.q_gaol: unknown field \(known: .*q_goal"),
        ({"robot": {"v_max": "fast"}}, r"^prof\.toml: robot\.v_max: expected a number"),
        ({"fallback": {"periods_to_stop": 1.5}}, r"fallback\.periods_to_stop: expected an integer"),
        ({"mpc": {"h_default": 20}}, r"^prof\.toml: mpc: need 1 <= h_default <= h_max"),
        ({"robot": {"v_max": -1.0}}, r"^prof\.toml: robot: need v_min <= 0 < v_max"),
        ({"fallback": {"period_s": 0.0}}, r"fallback: .*period_s must be positive"),
        ({"mpc": 3}, r"^prof\.toml: mpc: expected a table"),
        ({"humans": {"count": 3}}, r"humans\.count: unknown field \(known: radius\)"),
    ],
)
def test_a_mistake_is_one_line_with_the_dotted_path(data, message):
    with pytest.raises(ConfigError, match=message) as err:
        params_from(data, "prof.toml")
    assert "\n" not in str(err.value)


def test_the_written_file_reads_back_exactly(tmp_path):
    p = params_from({"robot": {"v_max": 0.8}, "mpc": {"eps_rel": 1e-7, "sqp_iters": 3}}, "x")
    path = tmp_path / "params.toml"
    path.write_text(dumps(p))
    assert load_params(SimpleNamespace(params=path)) == p
    path.write_text("[mpc]\nq_goal = nope\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_params(SimpleNamespace(params=path))


def test_a_scenario_sets_robot_people_and_time_step(tmp_path):
    f = tmp_path / "slow.toml"
    f.write_text(
        "dt = 0.2\n[robot]\nv_max = 0.7\n[humans]\nradius = 0.35\n[orca]\nsafety_space = 0.1\n"
    )
    sc = scenario_from_toml(f)
    profile = params_from({"robot": {"v_max": 0.5}, "mpc": {"q_goal": 2.0}}, "x")
    p = for_scenario(profile, sc)
    assert p.robot == sc.robot and p.humans.radius == 0.35 and p.orca == sc.orca
    assert p.mpc.dt == 0.2 and p.fallback.period_s == 0.2
    assert p.mpc.q_goal == 2.0  # the MPC's weights stay the profile's
    # What the in-process methods plan with on that scenario: make_planner(sc) = these.
    world = p.world()
    assert (world.dt, world.robot, world.humans.radius, world.orca) == (
        sc.dt, sc.robot, sc.humans.radius, sc.orca)  # fmt: skip
    # The track filter is calibrated to the simulated tracker (perfect here: the floors).
    p = for_scenario(ServiceParams(), Scenario())
    assert (p.tracking.pos_std, p.tracking.vel_std) == (POS_STD_FLOOR_M, VEL_STD_FLOOR)
    assert dataclasses.replace(p, tracking=ServiceParams().tracking) == ServiceParams()
