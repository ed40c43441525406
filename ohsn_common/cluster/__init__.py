"""Where episodes run: in this process, in a process pool on this host, or on a Ray cluster.

Every batch command (`ohsn bench`, the sweeps, `ohsn eval`, the training data steps) hands
its jobs to `run_jobs` with a `Runner`; the results come back in job order whatever ran
them, so a run's output is a function of its jobs alone (docs/cluster.md). Ray is imported
only when a `--cluster` is given (the optional extra `pip install .[cluster]`).
"""

from ohsn_common.cluster.jobs import ON_THIS_HOST, Runner, RunStats, run_jobs, worker_init

__all__ = ["ON_THIS_HOST", "RunStats", "Runner", "run_jobs", "worker_init"]
