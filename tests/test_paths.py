"""ohsn_common.paths: deploy data found in a checkout, outputs under one root, --ship never
writes into an installed package (the wheel itself: tests/test_install.py)."""

import re
import tomllib
from pathlib import Path

from ohsn_common import paths
from ohsn_common.bench import methods

ROOT = Path(__file__).resolve().parents[1]


def test_outputs_default_to_the_working_directory():
    assert paths.home() == Path()
    assert paths.runs("up", "x") == Path("runs/up/x")
    assert paths.recordings() == Path("recordings")
    assert paths.out("bench") == Path("out/bench")
    assert paths.cache("coop") == Path(".cache/coop")


def test_ohsn_home_moves_every_output(monkeypatch, tmp_path):
    monkeypatch.setenv(paths.HOME_ENV, str(tmp_path))
    for p in (paths.runs("up"), paths.recordings(), paths.out("sweep"), paths.cache("coop")):
        assert p.parent == tmp_path or p.parent.parent == tmp_path


def test_a_checkout_reads_its_own_deploy_folder():
    assert paths.source_root() == ROOT
    assert paths.deploy_dir() == ROOT / "deploy"
    assert (paths.deploy_dir() / "profiles" / "local.toml").is_file()


def test_no_output_path_is_hard_coded():
    # Every runs/, recordings/, out/, .cache/ goes through paths (one root, $OHSN_HOME).
    pattern = re.compile(r"""Path\(\s*["'](runs|recordings|out|\.cache)\b""")
    offenders = [
        f"{f.relative_to(ROOT)}:{i}"
        for top in ("ohsn_common", "services")
        for f in sorted((ROOT / top).rglob("*.py"))
        for i, line in enumerate(f.read_text().splitlines(), 1)
        if pattern.search(line)
    ]
    assert not offenders


def test_every_package_data_pattern_matches_a_file():
    conf = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    for package, patterns in conf["package-data"].items():
        for pattern in patterns:
            assert list((ROOT / package).glob(pattern)), f"{package}: {pattern} matches nothing"


def test_ship_writes_the_tracked_file_in_a_checkout(monkeypatch, tmp_path):
    target = tmp_path / "fixed_horizon.json"  # stands in for the tracked file
    monkeypatch.setattr(methods, "FIXED_HORIZON_FILE", target)
    msg = methods.ship_fixed_horizon({"horizon": 7})
    assert target.is_file() and str(target) in msg
    assert methods.best_fixed_horizon() == 7


def test_ship_never_writes_an_installed_package(monkeypatch, tmp_path):
    package = tmp_path / "site-packages" / "ohsn_common" / "weights"
    package.mkdir(parents=True)
    shipped = package / "fixed_horizon.json"
    shipped.write_text('{"horizon": 10}\n')
    monkeypatch.setattr(methods, "FIXED_HORIZON_FILE", shipped)
    monkeypatch.setattr(paths, "source_root", lambda: None)  # as from a wheel
    monkeypatch.setenv(paths.HOME_ENV, str(tmp_path / "home"))
    assert methods.best_fixed_horizon() == 10  # nothing shipped by the user yet
    msg = methods.ship_fixed_horizon({"horizon": 4})
    mine = tmp_path / "home" / "weights" / "fixed_horizon.json"
    assert mine.is_file() and str(mine) in msg and paths.HOME_ENV in msg
    assert shipped.read_text() == '{"horizon": 10}\n'
    assert methods.best_fixed_horizon() == 4  # ours-fixed-h uses the user's choice
    assert paths.ship_path(Path("/pkg/weights/horizon_policy.pt")) == mine.with_name(
        "horizon_policy.pt"
    )
