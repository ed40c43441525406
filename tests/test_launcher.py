"""`ohsn up`: profiles, restart with back-off, user errors stop the profile, main service ends it."""

import re
import sys
from types import SimpleNamespace

import pytest

from ohsn_common.errors import ConfigError
from ohsn_common.launch import launcher
from ohsn_common.launch.launcher import Proc, ServiceSpec, load_profile, supervise


def test_shipped_profiles_load():
    for name in ("local", "robot", "workstation", "ros2-sim"):
        p = load_profile(name)
        assert p.services and all(s.name in launcher.SERVICES for s in p.services)
    assert [s.name for s in load_profile("local").services if s.main] == ["sim_source"]
    assert [s.name for s in load_profile("robot").services if s.main] == ["ros2_bridge"]
    sim_robot = load_profile("ros2-sim")  # the simulator plays the ROS robot for the bridge
    assert [s.args for s in sim_robot.services if s.main] == [["--ros2-robot"]]
    assert sim_robot.params.ros2.use_sim_time and sim_robot.has("ros2_bridge")


def test_bad_profile_names_the_problem(tmp_path):
    with pytest.raises(ConfigError, match="no deploy profile"):
        load_profile("nope")
    bad = tmp_path / "bad.toml"
    bad.write_text('[[service]]\nname = "teleporter"\n')
    with pytest.raises(ConfigError, match=r"service\[0\].name"):
        load_profile(str(bad))


def test_a_profile_naming_the_old_perception_service_says_what_to_write(tmp_path):
    old = tmp_path / "old.toml"
    old.write_text('[[service]]\nname = "perception"\nargs = ["--source", "ros2"]\n')
    with pytest.raises(
        ConfigError, match=r"no 'perception' service.*\"sim_source\".*\"ros2_bridge\""
    ):
        load_profile(str(old))


def proc(tmp_path, name, code, main=False):
    cmd = [sys.executable, "-c", f"import sys, time; time.sleep(0.2); sys.exit({code})"]
    return Proc(ServiceSpec(name, [], main), cmd, tmp_path / f"{name}.log")


def test_crashing_service_is_restarted_with_backoff(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(launcher, "BACKOFF_S", (0.1, 0.2))
    crash = proc(tmp_path, "mpc", 1)
    main = Proc(ServiceSpec("sim_source", [], True),
                [sys.executable, "-c", "import time; time.sleep(2.0)"], tmp_path / "p.log")  # fmt: skip
    for p in (crash, main):
        p.start()
    assert supervise([crash, main], main, lambda: False) == 0
    out = capsys.readouterr().err
    assert "mpc exited with code 1; restarting in 0.10 s" in out
    assert "restarted mpc" in out and crash.restarts >= 2
    assert "sim_source finished" in out


def test_user_error_stops_the_profile(tmp_path, capsys):
    bad = proc(tmp_path, "horizon_policy", 2)
    main = proc(tmp_path, "sim_source", 0, main=True)
    main.cmd = [sys.executable, "-c", "import time; time.sleep(5)"]
    bad.log_path.write_text("horizon_policy: error: horizon policy weights not found: x.pt\n")
    for p in (bad, main):
        p.start()
    assert supervise([bad, main], main, lambda: False) == 2
    assert "refused to start" in capsys.readouterr().err
    launcher.stop_all([bad, main])


def opts(**kw):
    base = {"robot_id": "robot1", "port": 7447, "connect": None, "clock": "realtime",
            "secure": None, "offboard_listen": None, "recording": "x.rrd"}  # fmt: skip
    return base | kw


def commands(profile, tmp_path, **kw):
    procs = launcher.build_commands(load_profile(profile), opts(**kw), tmp_path)
    return {p.spec.name: p.cmd for p in procs}


def flag(cmd, name):
    return [cmd[i + 1] for i, a in enumerate(cmd) if a == name]


def test_plain_text_stays_on_loopback(tmp_path):
    cmds = commands("robot", tmp_path)
    assert flag(cmds["router"], "--listen") == ["tcp/127.0.0.1:7447"]
    assert flag(cmds["mpc"], "--connect") == ["tcp/127.0.0.1:7447"]
    assert not any("--secure" in c for c in cmds.values())
    with pytest.raises(ConfigError, match="plain text is for loopback only"):
        commands("workstation", tmp_path, connect="tcp/192.168.1.10:7447")
    with pytest.raises(ConfigError, match="needs --secure"):
        commands("workstation", tmp_path, connect="tls/192.168.1.10:7448")
    with pytest.raises(ConfigError, match="starts no router"):
        commands("workstation", tmp_path)
    with pytest.raises(ConfigError, match="expected tcp/HOST:PORT"):
        commands("workstation", tmp_path, connect="192.168.1.10")


def test_secure_robot_and_workstation_commands(tmp_path):
    from ohsn_common.security import init_certs

    certs = tmp_path / "certs"
    init_certs(certs, "robot1", ["10.0.0.5"])
    cmds = commands("robot", tmp_path, secure=certs)
    assert flag(cmds["router"], "--listen") == ["tcp/127.0.0.1:7447", "tls/0.0.0.0:7448"]
    assert flag(cmds["router"], "--secure") == [str(certs)]
    # Onboard services keep to the loopback listener: no TLS, no certificate needed.
    assert (
        flag(cmds["mpc"], "--connect") == ["tcp/127.0.0.1:7447"] and "--secure" not in cmds["mpc"]
    )
    ws = commands("workstation", tmp_path, secure=certs, connect="tls/10.0.0.5:7448")
    for name in ("coop_inference", "horizon_policy"):
        assert flag(ws[name], "--connect") == ["tls/10.0.0.5:7448"]
        assert flag(ws[name], "--secure") == [str(certs)]
    with pytest.raises(ConfigError, match="must be tls/"):
        commands("workstation", tmp_path, secure=certs, connect="tcp/10.0.0.5:7448")
    with pytest.raises(
        ConfigError, match=r"is for 'robot\.robot1\.ohsn', not 'robot\.other\.ohsn'"
    ):
        commands("robot", tmp_path, secure=certs, robot_id="other")
    with pytest.raises(ConfigError, match="missing"):
        commands("robot", tmp_path, secure=tmp_path / "nowhere")
    with pytest.raises(ConfigError, match="no off-board endpoint"):
        commands("local", tmp_path, secure=certs)
    with pytest.raises(ConfigError, match="robot id"):
        commands("local", tmp_path, robot_id="a/b")


def test_only_the_simulator_gets_the_run_flags(tmp_path):
    sim = commands("local", tmp_path, clock="lockstep", scenario="high", episodes=2)["sim_source"]
    assert flag(sim, "--clock") == ["lockstep"] and flag(sim, "--scenario") == ["high"]
    assert flag(sim, "--results") == [str(tmp_path / "results.json")]
    assert flag(sim, "--wait-for") == ["coop_inference,horizon_policy,mpc"]
    assert sim[:3] == [sys.executable, "-m", "services.sim_source"]
    bridge = commands("robot", tmp_path, scenario="high", episodes=2)["ros2_bridge"]
    assert bridge[:3] == [sys.executable, "-m", "services.ros2_bridge"]
    assert not {"--clock", "--results", "--wait-for", "--scenario", "--episodes"} & set(bridge)


def test_joining_on_purpose_starts_no_router(tmp_path):
    cmds = commands("local", tmp_path, connect="tcp/127.0.0.1:7500")
    assert "router" not in cmds
    assert all(flag(c, "--connect") == ["tcp/127.0.0.1:7500"] for c in cmds.values())


def test_a_taken_port_is_named_and_nothing_starts(tmp_path, capsys):
    import socket

    from ohsn_common.cli import main

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        args = ["up", "local", "--port", str(port), "--episodes", "1"]
        assert main(args) == 2
    err = capsys.readouterr().err
    assert f"port {port} is taken" in err and f"--connect tcp/127.0.0.1:{port}" in err
    assert len(err.strip().splitlines()) == 1


def profile_file(tmp_path, tables: str, source: str = "sim_source", restart: str = "") -> str:
    """A local-like profile with parameter tables and a source (sim_source or ros2_bridge)."""
    path = tmp_path / "prof.toml"
    path.write_text(f'zenoh = "local"\nclock = "lockstep"\n{tables}\n'
                    '[[service]]\nname = "router"\n[[service]]\nname = "horizon_policy"\n'
                    f'[[service]]\nname = "mpc"\n{restart}\n'
                    f'[[service]]\nname = "{source}"\n')  # fmt: skip
    return str(path)


def launched_commands(profile, tmp_path, **kw):
    """What run_profile does before it starts anything: resolve, write params.toml, commands."""
    from ohsn_common.launch.resolve import resolve_params
    from ohsn_common.params import write

    o = opts(clock="lockstep", **kw)
    params, note = resolve_params(profile, o)
    o["params"] = write(params, tmp_path / "params.toml")
    return {p.spec.name: p.cmd for p in launcher.build_commands(profile, o, tmp_path)}, note


def test_a_profiles_tables_reach_the_mpc_planner_and_the_horizon_service(tmp_path):
    from ohsn_common.params import load_params
    from services.horizon_policy.__main__ import parser as horizon_parser
    from services.mpc.__main__ import parser, planner_of

    tables = "[robot]\nv_max = 0.8\n[mpc]\nq_goal = 2.5\nh_default = 4\n[humans]\nradius = 0.25\n"
    profile = load_profile(profile_file(tmp_path, tables, source="ros2_bridge"))  # not simulated
    cmds, note = launched_commands(profile, tmp_path)
    assert "humans.radius, mpc.h_default, mpc.q_goal" in note
    args = parser().parse_args(cmds["mpc"][3:])  # the command minus `python -m services.mpc`
    planner = planner_of(args, load_params(args))
    assert planner.cfg.q_goal == 2.5 and planner.cfg.h_default == 4
    assert planner.robot_cfg.v_max == 0.8 and planner.human_radius == 0.25
    assert load_params(horizon_parser().parse_args(cmds["horizon_policy"][3:])).mpc.h_default == 4
    assert flag(cmds["mpc"], "--params") == [str(tmp_path / "params.toml")]


def test_with_the_simulator_the_scenario_wins(tmp_path):
    sc = tmp_path / "slow.toml"
    sc.write_text("dt = 0.2\n[robot]\nv_max = 0.7\n[humans]\nradius = 0.35\n")
    profile = load_profile(profile_file(tmp_path, "[robot]\nv_max = 0.5\n[mpc]\nq_goal = 2.5\n"))
    cmds, note = launched_commands(profile, tmp_path, scenario=str(sc))
    assert "from the scenario slow (over the profile's robot.v_max), mpc.q_goal from" in note
    from ohsn_common.params import load_params

    p = load_params(SimpleNamespace(params=tmp_path / "params.toml"))
    assert (p.robot.v_max, p.humans.radius, p.mpc.dt, p.mpc.q_goal) == (0.7, 0.35, 0.2, 2.5)
    assert flag(cmds["sim_source"], "--scenario") == [str(sc)]
    # No --scenario: the simulator's default, named explicitly so that both sides agree.
    cmds, note = launched_commands(profile, tmp_path)
    assert flag(cmds["sim_source"], "--scenario") == ["mid"] and "scenario mid" in note


def test_a_suite_scenario_by_name_is_its_file(tmp_path):
    from ohsn_common.sim.scenarios import SUITE_DIR

    profile = load_profile(profile_file(tmp_path, ""))
    cmds, note = launched_commands(profile, tmp_path, scenario="doorway")
    assert flag(cmds["sim_source"], "--scenario") == [str(SUITE_DIR / "doorway.toml")]
    assert "from the scenario doorway" in note
    with pytest.raises(ConfigError, match="unknown scenario 'doorwya'"):
        launched_commands(profile, tmp_path, scenario="doorwya")


@pytest.mark.parametrize(
    ("tables", "message"),
    [
        ("[mpc]\nq_gaol = 1.0\n", r"prof\.toml: mpc\.q_gaol: unknown field \(known: "),
        ("[robot]\nv_max = 'fast'\n", r"prof\.toml: robot\.v_max: expected a number"),
        ("[fallback]\nperiod_s = 0\n", r"prof\.toml: fallback: .*must be positive"),
        ("[rbot]\nv_max = 1.0\n", r"prof\.toml: rbot: unknown field \(known: .*robot"),
    ],
)
def test_a_bad_table_stops_ohsn_up_with_one_line(tmp_path, capsys, monkeypatch, tables, message):
    from ohsn_common import paths
    from ohsn_common.cli import main

    monkeypatch.setenv(paths.HOME_ENV, str(tmp_path))
    assert main(["up", profile_file(tmp_path, tables), "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert re.search(message, err), err
    assert not (tmp_path / "runs").exists()  # nothing started, no run folder


def test_service_entries_are_strict_and_carry_a_restart_policy(tmp_path):
    p = load_profile(profile_file(tmp_path, "", restart='restart = "never"'))
    assert [s.restart for s in p.services] == ["always", "always", "never", "always"]
    with pytest.raises(ConfigError, match=r"service\[2\]\.restart must be one of always, never"):
        load_profile(profile_file(tmp_path, "", restart='restart = "sometimes"'))
    with pytest.raises(ConfigError, match=r"service\[2\]\.restrat: unknown field"):
        load_profile(profile_file(tmp_path, "", restart='restrat = "never"'))


def test_a_service_that_must_not_restart_stops_the_profile(tmp_path, capsys):
    crash = proc(tmp_path, "mpc", 1)
    crash.spec.restart = "never"
    main = Proc(ServiceSpec("sim_source", [], True),
                [sys.executable, "-c", "import time; time.sleep(5)"], tmp_path / "p.log")  # fmt: skip
    for p in (crash, main):
        p.start()
    assert supervise([crash, main], main, lambda: False) == 1
    assert 'mpc exited with code 1 and has restart = "never"' in capsys.readouterr().err
    assert crash.restarts == 0
    launcher.stop_all([crash, main])


def test_the_control_path_gets_its_own_cpu_and_the_rest_share_the_others(tmp_path, monkeypatch):
    monkeypatch.setattr(launcher, "available_cpus", lambda: frozenset({0, 1, 2, 3}))
    cmds = commands("local", tmp_path)
    assert flag(cmds["mpc"], "--cpus") == ["0"] and flag(cmds["sim_source"], "--cpus") == ["0"]
    for name in ("router", "recorder", "coop_inference", "horizon_policy"):
        assert flag(cmds[name], "--cpus") == ["1,2,3"], name
    monkeypatch.setattr(launcher, "available_cpus", lambda: frozenset({0}))  # nothing left over
    assert not any("--cpus" in c for c in commands("local", tmp_path).values())


def test_cpu_placement_is_explained_and_never_fails_a_profile():
    from ohsn_common.launch.cpus import place

    claims = [("mpc", (0,)), ("sim_source", (0,)), ("coop_inference", None)]
    placed, line = place(claims, {0, 1})
    assert placed == {"mpc": (0,), "sim_source": (0,), "coop_inference": (1,)}
    assert line == "CPUs: mpc, sim_source on CPU 0; coop_inference on CPU 1"
    assert place(claims, {0}) == ({}, "CPUs: not pinned (the claims take all of CPU 0, none is "
                                      "left for coop_inference)")  # fmt: skip
    assert place([("mpc", (7,))], {0, 1}) == (
        {}, "CPUs: not pinned (the profile claims CPU 7, not one of CPUs 0-1 here)")  # fmt: skip
    assert place([("mpc", None)], {0, 1}) == ({}, "")  # no claims: the OS places everything


@pytest.mark.parametrize("value", ["0", "[]", "[-1]", "[true]", '["0"]', "[0.5]"])
def test_a_bad_cpus_entry_names_the_field(tmp_path, value):
    with pytest.raises(ConfigError, match=r"service\[2\]\.cpus must be a non-empty list of CPU"):
        load_profile(profile_file(tmp_path, "", restart=f"cpus = {value}"))
    ok = load_profile(profile_file(tmp_path, "", restart="cpus = [1, 0, 1]"))
    assert ok.services[2].cpus == (0, 1)


def test_a_service_runs_on_the_cpus_it_is_given(tmp_path):
    """--cpus pins the process before Zenoh starts its threads, so every thread inherits it."""
    import subprocess

    code = ("import os, sys; from services.common import add_common_args, run_main; "
            "import argparse; p = add_common_args(argparse.ArgumentParser()); "
            "run_main('t', p, lambda a: print(sorted(os.sched_getaffinity(0))))")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code, "--cpus", "0"], capture_output=True,
                         text=True, timeout=60)  # fmt: skip
    assert out.returncode == 0 and out.stdout.strip() == "[0]", out.stderr
    bad = subprocess.run([sys.executable, "-c", code, "--cpus", "4095"], capture_output=True,
                         text=True, timeout=60)  # fmt: skip
    assert bad.returncode == 2 and "--cpus 4095: this process may only use" in bad.stderr
    assert "Traceback" not in bad.stderr
