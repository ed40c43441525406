"""ohsn_common.paths: deploy data found in a checkout, outputs under one root."""

import re
from pathlib import Path

from ohsn_common import paths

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
