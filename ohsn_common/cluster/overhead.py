"""`ohsn bench-cluster`: what it costs to run a job on Ray rather than in a pool, per job.

Empty jobs (each returns at once) measure only the machinery: scheduling, sending the job
and its result, the worker's bookkeeping. With `cpus` workers busy, a job's overhead is
`cpus * wall / jobs`; a bench task (a chunk of 5 episodes, 0.1-1 s each) pays it once.
"""

from __future__ import annotations

import time
from typing import Any

from ohsn_common.cluster.jobs import Runner, run_jobs


def nothing(job: int) -> int:
    return job


def _overhead(runner: Runner, jobs: int, cpus: int) -> dict[str, Any]:
    run_jobs(nothing, list(range(cpus * 4)), runner, "warm-up", unit="jobs")  # workers up
    t0 = time.perf_counter()
    _, stats = run_jobs(nothing, list(range(jobs)), runner, "empty jobs", unit="jobs")
    wall = time.perf_counter() - t0
    return {
        "runner": runner.describe(),
        "jobs": jobs,
        "wall_s": wall,
        "jobs_per_s": jobs / wall,
        "ms_per_job": 1000.0 * cpus * wall / jobs,
        "nodes": stats.nodes,
    }


def bench_cluster(cluster: str, jobs: int, workers: int) -> dict[str, Any]:
    from ohsn_common.cluster.ray_backend import connect, import_ray

    t0 = time.perf_counter()
    connect(cluster)
    connect_s = time.perf_counter() - t0
    cpus = int(import_ray().cluster_resources().get("CPU", 1))
    ray = _overhead(Runner(cluster=cluster), jobs, cpus)
    pool = _overhead(Runner(workers=workers), jobs, workers)
    text = (
        f"Ray ({cluster}, {ray['nodes']} node{'s' * (ray['nodes'] != 1)}, {cpus} CPUs): joined in {connect_s:.2f} s; "
        f"{ray['jobs_per_s']:.0f} empty jobs/s = {ray['ms_per_job']:.2f} ms per job per CPU\n"
        f"pool ({workers} workers, this host): {pool['jobs_per_s']:.0f} empty jobs/s = "
        f"{pool['ms_per_job']:.2f} ms per job per worker"
    )
    return {"connect_s": connect_s, "cpus": cpus, "ray": ray, "pool": pool, "text": text}
