"""`--cluster`: real Ray clusters on this machine, driven through the `ohsn` command.

- `--cluster local` gives the same episodes as one process and as `--workers 2`, with a map
  file and a recorded scene that travel in the payload;
- two nodes (`ray start --head` and `ray start --address`, one CPU each), the worker node
  killed with SIGKILL mid-run: the run completes, says what it ran again, and its episodes
  are the same, none lost or twice;
- Ctrl-C cancels the cluster's tasks and writes nothing.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from tests.test_cluster import walled_and_recorded
from tests.test_harness import _strip_timing

pytest.importorskip("ray")

RAY = str(Path(sys.executable).parent / "ray")


def ray_env(tmp_path: Path, address: str | None = None) -> dict[str, str]:
    """Ray 2.5x wants a token on every node and driver: this test cluster's own."""
    token = tmp_path / "ray_token"
    if not token.exists():
        token.write_text(os.urandom(32).hex())
    env = dict(os.environ, RAY_AUTH_TOKEN_PATH=str(token), RAY_USAGE_STATS_ENABLED="0")
    if address:
        env["RAY_ADDRESS"] = address
    return env


def ohsn(args: list[str], env: dict[str, str], timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ohsn_common.cli", *args], env=env,
                          capture_output=True, text=True, timeout=timeout)  # fmt: skip


def episodes_of(out: Path) -> list[dict]:
    return _strip_timing([json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines()])


def test_a_local_cluster_runs_the_same_episodes_as_this_host(tmp_path):
    _walled, recorded = walled_and_recorded(tmp_path)
    scenarios = f"mid,{tmp_path / 'world' / 'room.toml'},{recorded.recorded.file}"
    env = ray_env(tmp_path)
    runs = {}
    for name, where in (("one", ["--workers", "1"]), ("two", ["--workers", "2"]),
                        ("ray", ["--cluster", "local"])):  # fmt: skip
        out = tmp_path / name
        run = ohsn(["bench", "--methods", "orca,mpc-h4-nocoop", "--scenarios", scenarios,
                    "--episodes", "4", "--out", str(out), *where], env)  # fmt: skip
        assert run.returncode == 0, run.stderr[-3000:]
        runs[name] = (
            episodes_of(out),
            _strip_timing(json.loads((out / "results.json").read_text())["results"]),
        )
    assert runs["one"] == runs["two"] == runs["ray"]
    assert len(runs["ray"][0]) == 2 * 3 * 4
    meta = json.loads((tmp_path / "ray" / "results.json").read_text())["meta"]
    assert meta["runner"] == "Ray cluster local" and meta["retried"] == 0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Node:
    """`ray start --block`: one node of a Ray cluster, a process tree of its own."""

    def __init__(self, args: list[str], env: dict[str, str], log: Path):
        self.log = log
        self.proc = subprocess.Popen([RAY, "start", "--block", "--num-cpus", "1",
                                      "--disable-usage-stats", *args], env=env,
                                     stdout=log.open("w"), stderr=subprocess.STDOUT,
                                     start_new_session=True)  # fmt: skip

    def wait_started(self, timeout: float = 60) -> None:
        end = time.monotonic() + timeout
        while "Ray runtime started" not in self.log.read_text():
            assert self.proc.poll() is None, self.log.read_text()[-3000:]
            assert time.monotonic() < end, f"node did not start: {self.log.read_text()[-3000:]}"
            time.sleep(0.2)

    def raylet(self) -> psutil.Process:
        for child in psutil.Process(self.proc.pid).children(recursive=True):
            if "raylet" in child.name():
                return child
        raise AssertionError("no raylet")

    def running_a_task(self) -> bool:
        return any("run_in_worker" in " ".join(c.cmdline()) for c in self.raylet().children())

    def kill(self) -> None:
        """SIGKILL the whole node: its raylet, its workers (each in a session of their own)."""
        victims = [
            psutil.Process(self.proc.pid),
            *psutil.Process(self.proc.pid).children(recursive=True),
        ]
        for p in victims:
            with contextlib.suppress(psutil.NoSuchProcess):
                p.send_signal(signal.SIGKILL)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)  # `ray start --block` stops its node
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.kill()


@pytest.fixture
def two_nodes(tmp_path):
    port, client_port = free_port(), free_port()
    address = f"127.0.0.1:{port}"
    env = ray_env(tmp_path, address)
    head = Node(["--head", "--port", str(port), "--ray-client-server-port", str(client_port),
                 "--include-dashboard=false"], env, tmp_path / "head.log")  # fmt: skip
    head.client = f"ray://127.0.0.1:{client_port}"
    head.wait_started()
    worker = Node(["--address", address], env, tmp_path / "worker.log")
    worker.wait_started()
    yield head, worker, env
    worker.stop()
    head.stop()


BENCH = ["bench", "--methods", "mpc-h4-nocoop", "--scenarios", "mid", "--episodes", "120"]
# Cut short by Ctrl-C: so long that it cannot end by itself before the signal (120 episodes took
# 10 s, and the worker node may get its first task late)
LONG = [*BENCH[:-1], "2000"]


def test_a_node_killed_mid_run_loses_no_episode_and_counts_none_twice(tmp_path, two_nodes):
    _head, worker, env = two_nodes
    reference = ohsn([*BENCH, "--workers", "2", "--out", str(tmp_path / "ref")], env)
    assert reference.returncode == 0, reference.stderr[-3000:]
    out = tmp_path / "cluster"
    run = subprocess.Popen([sys.executable, "-m", "ohsn_common.cli", *BENCH, "--cluster", "auto",
                            "--out", str(out)], env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)  # fmt: skip
    end = time.monotonic() + 120
    while not worker.running_a_task():  # the worker node is busy with some of the episodes
        assert run.poll() is None, run.stderr.read()[-3000:] if run.stderr else ""
        assert time.monotonic() < end, "the worker node never ran a task"
        time.sleep(0.1)
    time.sleep(1.0)
    worker.kill()
    _stdout, stderr = run.communicate(timeout=300)
    assert run.returncode == 0, stderr[-3000:]
    meta = json.loads((out / "results.json").read_text())["meta"]
    assert meta["nodes"] == 2 and meta["retried"] >= 1, meta
    assert "running its job again" in stderr
    eps = episodes_of(out)
    assert sorted(e["index"] for e in eps) == list(range(120))  # none lost, none twice
    assert eps == episodes_of(tmp_path / "ref")


def test_ctrl_c_cancels_the_clusters_tasks_and_writes_nothing(tmp_path, two_nodes):
    _, worker, env = two_nodes
    out = tmp_path / "cut"
    run = subprocess.Popen([sys.executable, "-m", "ohsn_common.cli", *LONG, "--cluster", "auto",
                            "--out", str(out)], env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)  # fmt: skip
    end = time.monotonic() + 120
    while not worker.running_a_task():
        assert run.poll() is None and time.monotonic() < end
        time.sleep(0.1)
    run.send_signal(signal.SIGINT)
    _, stderr = run.communicate(timeout=60)
    assert run.returncode == 130, stderr[-3000:]
    assert "interrupted" in stderr and "Traceback" not in stderr
    assert not (out / "results.json").exists()
    # Cancelled, not left running: the worker node is idle again within seconds.
    end = time.monotonic() + 20
    while worker.running_a_task():
        assert time.monotonic() < end, "a cancelled task is still running"
        time.sleep(0.2)


def test_a_driver_elsewhere_joins_through_ray_client(tmp_path, two_nodes):
    head, _, env = two_nodes
    env = {k: v for k, v in env.items() if k != "RAY_ADDRESS"}
    small = ["bench", "--methods", "orca", "--scenarios", "low", "--episodes", "6"]
    here = ohsn([*small, "--workers", "1", "--out", str(tmp_path / "here")], env)
    there = ohsn([*small, "--cluster", head.client, "--out", str(tmp_path / "there")], env)
    assert here.returncode == 0 and there.returncode == 0, there.stderr[-3000:]
    assert episodes_of(tmp_path / "here") == episodes_of(tmp_path / "there")
    assert json.loads((tmp_path / "there" / "results.json").read_text())["meta"]["nodes"] == 2
