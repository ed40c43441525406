"""`run_jobs`: one function over many jobs, with one progress bar, wherever they run.

The three places share the contract that makes results identical between them: a job is a
picklable value, `fn(job)` depends on nothing but it (and the shipped weights), and the
results are returned in the order of the jobs, not of their completion.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from multiprocessing import get_context
from typing import Any, TypeVar

from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn

from ohsn_common.progress import progress as progress_bar

J = TypeVar("J")
R = TypeVar("R")


@dataclass(frozen=True)
class Runner:
    """Where jobs run: `cluster` (a Ray address: `local`, `auto`, `ray://HOST:10001`), else a
    pool of `workers` processes on this host, else (`workers=1`) this process itself."""

    workers: int = 2
    cluster: str | None = None

    def describe(self) -> str:
        if self.cluster:
            return f"Ray cluster {self.cluster}"
        return "this process" if self.workers <= 1 else f"{self.workers} workers on this host"


# The default of every batch function: two processes here, as `--workers` defaults to.
ON_THIS_HOST = Runner()


@dataclass
class RunStats:
    """What a run says about itself beside its results (results.json's meta)."""

    wall_s: float = 0.0
    nodes: int = 1
    retried: int = 0  # jobs run again because their worker or node died

    def to_dict(self) -> dict[str, Any]:
        return {"wall_s": self.wall_s, "nodes": self.nodes, "retried": self.retried}


def worker_init() -> None:
    # One thread per worker: the workers are the parallelism, and torch's own pool would
    # fight them for the same cores.
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)


class Bar:
    """The driver's one progress bar: items done (episodes, by default jobs), items/s, nodes."""

    def __init__(self, progress, label: str, total: int, unit: str):
        self._progress, self._unit, self._t0 = progress, unit, time.perf_counter()
        self._done = 0
        self._task = progress.add_task(label, total=total, rate="", nodes="", last="")

    def advance(self, n: int, last: str = "", nodes: int | None = None) -> None:
        self._done += n
        rate = self._done / max(time.perf_counter() - self._t0, 1e-9)
        fields = {"rate": f"{rate:.2f} {self._unit}/s", "last": last}
        if nodes is not None:
            fields["nodes"] = f"{nodes} node{'s' * (nodes != 1)}"
        self._progress.update(self._task, advance=n, **fields)


def run_jobs(
    fn: Callable[[J], R],
    jobs: Sequence[J],
    runner: Runner,
    label: str,
    size: Callable[[J], int] = lambda job: 1,
    describe: Callable[[J], str] = lambda job: "",
    unit: str = "episodes",
) -> tuple[list[R], RunStats]:
    """[fn(job) for job in jobs], run where `runner` says, with a progress bar on stderr.

    `size(job)` is what a job counts for on the bar (a chunk of 5 episodes counts 5),
    `describe(job)` what the bar shows as just finished. fn must be a module-level function
    (the pool and Ray send it by name).
    """
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("{task.fields[rate]}"),
        TextColumn("{task.fields[nodes]}"),
        TextColumn("{task.fields[last]}"),
    )
    stats = RunStats()
    t0 = time.perf_counter()
    if runner.cluster:  # joined (or started) before the bar: a wrong address is one line
        from ohsn_common.cluster.ray_backend import connect

        connect(runner.cluster)
    with progress_bar(*columns, transient=False) as progress:
        bar = Bar(progress, label, sum(size(j) for j in jobs), unit)
        if runner.cluster:
            from ohsn_common.cluster.ray_backend import run_on_ray

            results = run_on_ray(fn, jobs, runner.cluster, bar, size, describe, stats)
        elif runner.workers <= 1 or len(jobs) <= 1:
            results = _run_here(fn, jobs, bar, size, describe)
        else:
            results = _run_in_pool(fn, jobs, runner.workers, bar, size, describe)
    stats.wall_s = time.perf_counter() - t0
    return results, stats


def _run_here(fn, jobs, bar: Bar, size, describe) -> list:
    worker_init()
    out = []
    for job in jobs:
        out.append(fn(job))
        bar.advance(size(job), describe(job))
    return out


def _run_in_pool(fn, jobs, workers: int, bar: Bar, size, describe) -> list:
    results: list[Any] = [None] * len(jobs)
    ctx = get_context("fork")
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=worker_init) as pool:
        pending: dict[Future[Any], int] = {pool.submit(fn, job): i for i, job in enumerate(jobs)}
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    i = pending.pop(fut)
                    results[i] = fut.result()
                    bar.advance(size(jobs[i]), describe(jobs[i]))
        except BaseException:  # Ctrl-C or a failed job: drop what has not started
            pool.shutdown(wait=False, cancel_futures=True)
            raise
    return results
