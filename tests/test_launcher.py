"""`ohsn up`: profiles, restart with back-off, user errors stop the profile, main service ends it."""

import sys

import pytest

from ohsn_common.errors import ConfigError
from services import launcher
from services.launcher import Proc, ServiceSpec, load_profile, supervise


def test_shipped_profiles_load():
    for name in ("local", "robot", "workstation"):
        p = load_profile(name)
        assert p.services and all(s.name in launcher.SERVICES for s in p.services)
    assert [s.name for s in load_profile("local").services if s.main] == ["perception"]


def test_bad_profile_names_the_problem(tmp_path):
    with pytest.raises(ConfigError, match="no deploy profile"):
        load_profile("nope")
    bad = tmp_path / "bad.toml"
    bad.write_text('[[service]]\nname = "teleporter"\n')
    with pytest.raises(ConfigError, match=r"service\[0\].name"):
        load_profile(str(bad))


def proc(tmp_path, name, code, main=False):
    cmd = [sys.executable, "-c", f"import sys, time; time.sleep(0.2); sys.exit({code})"]
    return Proc(ServiceSpec(name, [], main), cmd, tmp_path / f"{name}.log")


def test_crashing_service_is_restarted_with_backoff(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(launcher, "BACKOFF_S", (0.1, 0.2))
    crash = proc(tmp_path, "mpc", 1)
    main = Proc(ServiceSpec("perception", [], True),
                [sys.executable, "-c", "import time; time.sleep(2.0)"], tmp_path / "p.log")  # fmt: skip
    for p in (crash, main):
        p.start()
    assert supervise([crash, main], main, lambda: False) == 0
    out = capsys.readouterr().err
    assert "mpc exited with code 1; restarting in 0 s" in out
    assert "restarted mpc" in out and crash.restarts >= 2
    assert "perception finished" in out


def test_user_error_stops_the_profile(tmp_path, capsys):
    bad = proc(tmp_path, "horizon_policy", 2)
    main = proc(tmp_path, "perception", 0, main=True)
    main.cmd = [sys.executable, "-c", "import time; time.sleep(5)"]
    bad.log_path.write_text("horizon_policy: error: horizon policy weights not found: x.pt\n")
    for p in (bad, main):
        p.start()
    assert supervise([bad, main], main, lambda: False) == 2
    assert "refused to start" in capsys.readouterr().err
    launcher.stop_all([bad, main])
