"""`run_jobs` on a Ray cluster: one Ray task per job, results in job order.

Imported only for `--cluster`. Each task runs `fn(job)` in a Ray worker process; the worker
keeps what it built (policies per method and scenario, the installed payload) for the next
task, as a pool worker does. A job whose worker or node dies is submitted again, by us
rather than by Ray's own `max_retries`, so that the run can say how many were: nothing is
lost, nothing counted twice (a job's result is taken once, from the attempt that returned).
Errors of the job itself (a bad scenario, missing data) are not retried: they stop the run
with their own message. Ctrl-C cancels every task still queued or running.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import socket
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ohsn_common.cluster import payload as payload_mod
from ohsn_common.errors import OhsnError

# A job is run again at most this often (a dead worker, a dead node); then the run fails.
MAX_RETRIES = 3
POLL_S = 0.2


def import_ray():
    try:
        import ray
    except ImportError:
        raise OhsnError(
            "--cluster needs Ray: pip install 'ohsn[cluster]' (or run without --cluster)"
        ) from None
    return ray


def connect(address: str) -> None:
    """`local`: a new single-node cluster in this process, as many CPUs as this host has;
    `auto`: the cluster `ray start` runs on this host; `ray://HOST:PORT` or `HOST:PORT`: that one."""
    ray = import_ray()
    if ray.is_initialized():
        return
    if address != "local":
        probe(address)  # Ray itself would wait minutes for a cluster that is not there
    kwargs: dict[str, Any] = {
        "logging_level": logging.WARNING,
        "log_to_driver": True,  # workers' warnings (e.g. about a recording) reach the user
        "include_dashboard": False,
    }
    if address == "local":  # Ray's "local" starts a new cluster even where one is running
        kwargs |= {"address": "local", "num_cpus": os.cpu_count()}
    else:
        kwargs["address"] = address
        kwargs.pop("include_dashboard")  # only for a cluster this process starts
    try:
        _init(ray, kwargs)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise OhsnError(f"--cluster {address}: cannot join the Ray cluster ({exc})") from None
    except Exception as exc:  # e.g. ray.exceptions.AuthenticationError: no token here
        if type(exc).__module__.startswith("ray"):
            raise OhsnError(f"--cluster {address}: {exc}") from None
        raise


# Ray Client's proxy forks a server per driver; now and then that server dies at once (gRPC
# threads were busy at the fork: "Other threads are currently calling into gRPC, skipping fork()
# handlers" in the proxy's log, seen once in CI) and the join fails with this message.
# The next try gets a fresh server.
CLIENT_SERVER_FAILED = "Starting Ray client server failed"
CLIENT_TRIES = 3


def _init(ray: Any, kwargs: dict[str, Any]) -> None:
    for attempt in range(CLIENT_TRIES):
        try:
            ray.init(**kwargs)
            return
        except (ConnectionError, RuntimeError) as exc:
            if CLIENT_SERVER_FAILED not in str(exc) or attempt == CLIENT_TRIES - 1:
                raise
            print(
                "note: Ray Client's server did not start; trying again", file=sys.stderr, flush=True
            )
            with contextlib.suppress(Exception):
                ray.shutdown()  # whatever the failed join left behind
            time.sleep(1.0)


def cluster_address(address: str) -> str:
    """HOST:PORT of the cluster `address` names; `auto` is what `ray start` left on this host
    (RAY_ADDRESS, else Ray's ray_current_cluster file)."""
    if address != "auto":
        return address.removeprefix("ray://")
    found = os.environ.get("RAY_ADDRESS", "").removeprefix("ray://")
    if not found:
        current = Path(tempfile.gettempdir()) / "ray" / "ray_current_cluster"
        found = current.read_text().strip() if current.is_file() else ""
    if not found:
        raise OhsnError("--cluster auto: no Ray cluster on this host: start one with "
                        "`ray start --head`, or run with --cluster local")  # fmt: skip
    return found


def probe(address: str, timeout_s: float = 3.0) -> None:
    """A clear error now if nothing listens where the cluster should be."""
    where = cluster_address(address)
    host, _, port = where.rpartition(":")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            pass
    except ValueError:
        raise OhsnError(f"--cluster {address}: expected HOST:PORT, got {where!r}") from None
    except OSError as exc:
        raise OhsnError(
            f"--cluster {address}: nothing answers at {where} ({exc.strerror or exc}); "
            "is the cluster up (`ray status`)?"
        ) from None


def alive_nodes() -> int:
    ray = import_ray()
    return sum(1 for n in ray.nodes() if n.get("Alive"))


# Per worker process: the payload installed, by the object's id (one per run).
_INSTALLED: dict[str, payload_mod.Installed] = {}


def run_in_worker(fn, job, boxed_payload: list) -> Any:
    """The Ray task: install the run's payload once per worker, then fn(job) on local paths.

    The payload comes boxed in a list so that Ray hands over its reference, not its bytes:
    a worker fetches it once, not once per task."""
    ray = import_ray()
    ref = boxed_payload[0]
    key = ref.hex()
    if key not in _INSTALLED:
        from ohsn_common.cluster.jobs import worker_init

        worker_init()
        for old in _INSTALLED.values():  # a worker of a long-lived cluster, a new run
            old.remove()
        _INSTALLED.clear()
        _INSTALLED[key] = payload_mod.Installed(ray.get(ref))
    return fn(_INSTALLED[key].localize(job))


# Ray's errors that say a task's worker or node went away, not that the job itself failed.
SYSTEM_FAILURES = ("WorkerCrashedError", "NodeDiedError", "ObjectLostError", "OwnerDiedError",
                   "LocalRaySystemError", "RaySystemError", "TaskUnschedulableError")  # fmt: skip


def _system_failures(ray) -> tuple[type[BaseException], ...]:
    return tuple(getattr(ray.exceptions, n) for n in SYSTEM_FAILURES if hasattr(ray.exceptions, n))


@contextlib.contextmanager
def ctrl_c_between_calls() -> Iterator[threading.Event]:
    """Ctrl-C as a flag that the driver's loop looks at between Ray calls, instead of a
    KeyboardInterrupt raised inside one (in the middle of a gRPC call to the cluster, after
    which cancelling the tasks could hang: seen once, the driver alive 60 s after Ctrl-C)."""
    pressed = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield pressed  # signals go to the main thread only: nothing to catch here
        return
    previous = signal.signal(signal.SIGINT, lambda *_: pressed.set())
    try:
        yield pressed
    finally:
        signal.signal(signal.SIGINT, previous)


def run_on_ray(fn, jobs, address: str, bar, size, describe, stats) -> list:
    ray = import_ray()
    connect(address)
    payload_ref = ray.put(payload_mod.collect(list(jobs)))
    task = ray.remote(num_cpus=1, max_retries=0)(run_in_worker)
    failures = _system_failures(ray)
    results: list[Any] = [None] * len(jobs)
    attempts = [0] * len(jobs)

    def submit(i: int):
        attempts[i] += 1
        return task.remote(fn, jobs[i], [payload_ref])

    pending = {submit(i): i for i in range(len(jobs))}
    nodes = alive_nodes()
    stats.nodes = nodes
    try:
        with ctrl_c_between_calls() as ctrl_c:
            while pending:
                if ctrl_c.is_set():
                    raise KeyboardInterrupt
                done, _ = ray.wait(list(pending), num_returns=len(pending), timeout=POLL_S)
                if done:
                    nodes = alive_nodes()
                    stats.nodes = max(stats.nodes, nodes)
                for ref in done:
                    i = pending.pop(ref)
                    if _take(ray, ref, i, results, attempts, failures, stats):
                        bar.advance(size(jobs[i]), describe(jobs[i]), nodes)
                    else:
                        pending[submit(i)] = i
    except BaseException:  # Ctrl-C or a failed job: nothing half-done stays queued
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    return results


def _take(ray, ref, i: int, results: list, attempts: list[int], failures, stats) -> bool:
    """Job i's result into `results`; False if its worker or node died (to run it again)."""
    try:
        results[i] = ray.get(ref)
        return True
    except failures as exc:
        if attempts[i] > MAX_RETRIES:
            raise OhsnError(
                f"a job failed {attempts[i]} times on the cluster ({type(exc).__name__}); "
                "is a node short of memory?"
            ) from None
        stats.retried += 1
        print(f"note: a worker died ({type(exc).__name__}); running its job again",
              file=sys.stderr, flush=True)  # fmt: skip
        return False
    except ray.exceptions.RayTaskError as exc:
        cause = getattr(exc, "cause", None)
        if isinstance(cause, OhsnError):  # a user mistake, said as it is said here
            raise cause from None
        raise
