"""A non-editable install works: build the wheel, install it into a scratch venv, `ohsn up`.

No network: the scratch venv borrows this venv's dependencies through a .pth file (a path
line in a .pth is not itself scanned for .pth files, so this venv's editable-install hook
stays out and the wheel's copy is the only ohsn_common it can import). Everything runs from
folders outside the checkout, so nothing is imported from the source tree by accident.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

from tests.integration.stack import free_port

ROOT = Path(__file__).resolve().parents[1]
# What the build reads: the wheel is built from a copy, so the checkout gets no build/.
BUILD_INPUTS = ("pyproject.toml", "setup.py", "MANIFEST.in", "README.md")
BUILD_DIRS = ("ohsn_common", "services", "deploy")


def build_wheel(tmp: Path) -> Path:
    src = _mkdir(tmp / "src")
    for name in BUILD_INPUTS:
        shutil.copy2(ROOT / name, src / name)
    for name in BUILD_DIRS:
        shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    dist = tmp / "dist"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input"]
    run([*pip, "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(dist), str(src)])
    return next(dist.glob("ohsn-*.whl"))


def _mkdir(p: Path) -> Path:
    p.mkdir(parents=True)
    return p


def scratch_venv(tmp: Path, wheel: Path) -> Path:
    venv = tmp / "venv"
    run([sys.executable, "-m", "venv", "--without-pip", str(venv)])
    python = venv / "bin" / "python"
    site = Path(query(python, "import sysconfig; print(sysconfig.get_path('purelib'))"))
    (site / "ohsn_deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    run([sys.executable, "-m", "pip", "--disable-pip-version-check", "--python", str(python),
         "install", "-q", "--no-deps", "--no-index", str(wheel)])  # fmt: skip
    return venv


def run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    res = subprocess.run(cmd, capture_output=True, text=True, **kw)
    assert res.returncode == 0, f"{cmd} -> {res.returncode}\n{res.stdout}\n{res.stderr}"
    return res


def query(python: Path, code: str) -> str:
    return run([str(python), "-c", code], cwd="/").stdout.strip()


def snapshot(*dirs: Path) -> dict[str, int]:
    # __pycache__ is the interpreter's and numba's bytecode cache, not an output of ours.
    return {
        str(f): f.stat().st_mtime_ns
        for d in dirs
        for f in d.rglob("*")
        if f.is_file() and "__pycache__" not in f.parts
    }


# About 25 s, most of it `ohsn up`: under the ~30 s of a `slow` test, so `make test` (and CI)
# catches a broken wheel.
def test_wheel_runs_ohsn_up_outside_the_checkout(tmp_path):
    wheel = build_wheel(tmp_path)
    names = zipfile.ZipFile(wheel).namelist()
    assert "ohsn_common/deploy/profiles/local.toml" in names
    assert "ohsn_common/deploy/zenoh/local.json5" in names
    assert "ohsn_common/weights/horizon_policy.pt" in names

    venv = scratch_venv(tmp_path, wheel)
    python = venv / "bin" / "python"
    where = json.loads(query(python, (
        "import json, ohsn_common, services; from ohsn_common import paths; "
        "print(json.dumps([ohsn_common.__file__, services.__file__, str(paths.deploy_dir())]))"
    )))  # fmt: skip
    site = Path(where[0]).parents[1]
    assert site.is_relative_to(venv), where  # the wheel's copy, not the source tree
    assert Path(where[1]).is_relative_to(venv) and Path(where[2]) == site / "ohsn_common" / "deploy"
    installed = (site / "ohsn_common", site / "services")
    before = snapshot(*installed)

    cwd, home = _mkdir(tmp_path / "cwd"), tmp_path / "home"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env |= {"OHSN_HOME": str(home), "OMP_NUM_THREADS": "1",
            "PATH": f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"}  # fmt: skip
    cmd = [str(venv / "bin" / "ohsn"), "up", "local", "--episodes", "1",
           "--robot-id", "wheel", "--port", str(free_port())]  # fmt: skip
    res = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=240)
    assert res.returncode == 0, res.stderr[-4000:]

    (run_dir,) = (home / "runs" / "up").iterdir()
    results = json.loads((run_dir / "results.json").read_text())
    assert results["summary"]["episodes"] == 1
    assert list((home / "recordings").glob("*.rrd")), "the recorder wrote under OHSN_HOME"
    assert not list(cwd.iterdir()), "with OHSN_HOME set, nothing lands in the working directory"
    assert snapshot(*installed) == before, "nothing is written into the installed package"
