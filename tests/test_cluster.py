"""Where episodes run (ohsn_common/cluster), without Ray: results come back in job order
wherever they ran, and a cluster worker gets the driver's files from the payload, not from
a shared disk. The Ray runs themselves are tests/integration/test_cluster.py."""

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ohsn_common import paths
from ohsn_common.bench import methods
from ohsn_common.bench.harness import Task, run_task
from ohsn_common.cluster import Runner, run_jobs
from ohsn_common.cluster.payload import Installed, collect, scenarios_in
from ohsn_common.errors import ConfigError
from ohsn_common.maps.synthetic import write_map
from ohsn_common.sim.scenarios import load_scenario, scenario_fingerprint, scenario_from_toml
from tests.test_recorded import walkers


def square(x: int) -> int:
    return x * x


@pytest.mark.parametrize("runner", [Runner(workers=1), Runner(workers=2)])
def test_results_come_back_in_job_order(runner):
    jobs = list(range(40, 0, -1))  # later jobs are quicker: they would finish first
    results, stats = run_jobs(square, jobs, runner, "squares")
    assert results == [x * x for x in jobs]
    assert stats.retried == 0 and stats.wall_s > 0


def walled_and_recorded(tmp_path: Path):
    img = np.full((200, 200), 254, np.uint8)  # 20 x 20 m about the crossing, a pillar in it
    img[60:70, 120:130] = 0
    write_map(tmp_path / "world" / "maps", img, 0.1, origin=(-10.0, -10.0, 0.0))
    toml = tmp_path / "world" / "room.toml"
    toml.write_text(
        '[humans]\ncooperative = 2\nnon_cooperative = 1\n[map]\nfile = "maps/map.yaml"\n'
    )
    walled = scenario_from_toml(toml)
    scene = tmp_path / "scene.txt"
    scene.write_text(walkers(n_frames=120, people=4))
    return walled, load_scenario(str(scene))


def test_a_worker_reads_the_drivers_maps_and_recordings_from_the_payload(tmp_path):
    walled, recorded = walled_and_recorded(tmp_path)
    job = Task("orca", walled, 3, (0, 1))
    payload = collect([job, ("x", [recorded])])
    assert {sc.name for sc in scenarios_in([job, ("x", [recorded])])} == {
        walled.name,
        recorded.name,
    }
    # The worker's disk has none of the driver's files: its copies are all it reads.
    mine = Installed(payload, tmp_path / "worker")
    try:
        local_job, (_, [local_rec]) = mine.localize(job), mine.localize(("x", [recorded]))
        assert local_job.scenario.map.file.startswith(str(tmp_path / "worker"))
        assert local_rec.recorded.file.startswith(str(tmp_path / "worker"))
        assert (
            Path(local_rec.recorded.file).read_bytes() == Path(recorded.recorded.file).read_bytes()
        )
        # The same content is the same scenario: the same seeds, the same episodes.
        assert scenario_fingerprint(local_job.scenario) == scenario_fingerprint(walled)
        assert scenario_fingerprint(local_rec) == scenario_fingerprint(recorded)
        moved = tmp_path / "gone"
        (tmp_path / "world").rename(moved)  # the driver's files are not there any more
        here = [r.to_dict() for r in run_task(local_job)]
        (moved).rename(tmp_path / "world")
        there = [r.to_dict() for r in run_task(job)]
        for r in here + there:
            r.pop("solve_ms")
        assert here == there
    finally:
        mine.remove()
    assert not (tmp_path / "worker").exists()


def test_the_delivered_weights_are_the_ones_loaded(tmp_path):
    payload = collect([])
    assert "coop_transformer.pt" in payload.weights and "fixed_horizon.json" in payload.weights
    changed = dataclasses.replace(
        payload,
        weights=payload.weights | {"fixed_horizon.json": json.dumps({"horizon": 3}).encode()},
    )
    mine = Installed(changed, tmp_path / "worker")
    try:
        assert (
            paths.shipped(methods.FIXED_HORIZON_FILE)
            == tmp_path / "worker" / "weights" / "fixed_horizon.json"
        )
        assert methods.best_fixed_horizon() == 3  # the driver's choice, not this install's
    finally:
        mine.remove()
    assert paths.shipped(methods.FIXED_HORIZON_FILE) == methods.FIXED_HORIZON_FILE


def test_a_map_whose_image_lies_elsewhere_cannot_travel_and_says_so(tmp_path):
    img = np.full((10, 10), 254, np.uint8)
    yaml = write_map(tmp_path / "a", img, 0.1)
    (tmp_path / "b").mkdir()
    (tmp_path / "a" / "map.pgm").rename(tmp_path / "b" / "map.pgm")
    yaml.write_text(yaml.read_text().replace("map.pgm", "../b/map.pgm"))
    toml = tmp_path / "a" / "s.toml"
    toml.write_text('[map]\nfile = "map.yaml"\n')
    with pytest.raises(ConfigError, match="not beside it or below it"):
        collect([scenario_from_toml(toml)])


def test_a_sweep_variant_is_known_by_its_name_in_any_process():
    # No registry entry: a pool process or a cluster node builds it from the name alone.
    name = "mpc-h4-nocoop[foresight.kappa_sigma=0.3]"
    assert name not in methods.NAMED
    policy = methods.build(name, load_scenario("low"))
    assert policy.planner.foresight.cfg.kappa_sigma == 0.3
    with pytest.raises(Exception, match="no number 'nope'"):
        methods.factory("mpc-h4[mpc.nope=1]")


def small_bench(out, *extra: str, before: str = "", after: str = "") -> subprocess.CompletedProcess:
    """`ohsn bench` of two `stay` episodes in a fresh Python: `before` runs ahead of the
    import, `after` (given `rc`) once it returned."""
    args = ["bench", "--methods", "stay", "--scenarios", "low", "--episodes", "2", *extra,
            "--out", str(out)]  # fmt: skip
    code = f"import sys; {before}\nfrom ohsn_common.cli import main\nrc = main({args!r})\n{after}\nsys.exit(rc)"
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


def test_without_cluster_ray_is_never_imported(tmp_path):
    run = small_bench(tmp_path, after="assert 'ray' not in sys.modules, 'ray imported'")
    assert run.returncode == 0, run.stderr[-2000:]


def test_cluster_without_ray_installed_is_one_line(tmp_path):
    run = small_bench(tmp_path, "--cluster", "local", before="sys.modules['ray'] = None")
    assert run.returncode == 2
    assert "--cluster needs Ray: pip install 'ohsn[cluster]'" in run.stderr
    assert "Traceback" not in run.stderr


class FlakyRay:
    """ray.init failing `fails` times with `error`, then joining."""

    def __init__(self, fails: int, error: Exception) -> None:
        self.fails, self.error, self.inits, self.shutdowns = fails, error, 0, 0

    def init(self, **kwargs) -> None:
        self.inits += 1
        if self.inits <= self.fails:
            raise self.error

    def shutdown(self) -> None:
        self.shutdowns += 1


def test_a_ray_client_server_that_dies_at_start_is_tried_again_and_nothing_else_is(monkeypatch):
    from ohsn_common.cluster import ray_backend

    monkeypatch.setattr(ray_backend.time, "sleep", lambda s: None)
    died = ConnectionError(
        "Initialization failure from server:\nRuntimeError: Starting Ray client server failed."
    )
    once = FlakyRay(1, died)
    ray_backend._init(once, {"address": "ray://h:1"})
    assert (once.inits, once.shutdowns) == (2, 1)
    always = FlakyRay(99, died)
    with pytest.raises(ConnectionError):
        ray_backend._init(always, {"address": "ray://h:1"})
    assert always.inits == ray_backend.CLIENT_TRIES
    other = FlakyRay(1, ConnectionError("no cluster at h:1"))
    with pytest.raises(ConnectionError):
        ray_backend._init(other, {"address": "ray://h:1"})
    assert other.inits == 1  # any other failure is the user's to see, at once
