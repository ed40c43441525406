"""Busy processes beside a stack: `ohsn fuzz --load N` measures on a slow host.

Each one spins on a core (Python's own loop, no I/O). None may outlive the run: they ignore
Ctrl-C (the run stops them itself, after the stack), they are stopped on exit, whatever the
run raised, and on Linux the kernel kills them if the process that started them dies
(PR_SET_PDEATHSIG), so even a killed `ohsn fuzz` leaves no orphan.
"""

from __future__ import annotations

import os
import subprocess
import sys
from types import TracebackType

# The child asks the kernel for SIGKILL when its parent dies (Linux), then checks that the
# parent did not die before it asked; set in the child, not via preexec_fn (a fork of a
# process with threads may only exec).
SPIN = """import ctypes, ctypes.util, os, signal, sys
signal.signal(signal.SIGINT, signal.SIG_IGN)
libc = ctypes.util.find_library("c")
if libc and sys.platform.startswith("linux"):
    ctypes.CDLL(libc).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
if os.getppid() != int(sys.argv[1]):
    sys.exit(0)
while True:
    pass
"""


def default_count() -> int:
    """One per core this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


class BusyLoad:
    """`with BusyLoad(n):` n spinning processes for the block's duration."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.procs: list[subprocess.Popen[bytes]] = []

    def __enter__(self) -> BusyLoad:
        try:
            for _ in range(self.n):
                self.procs.append(
                    subprocess.Popen(
                        [sys.executable, "-c", SPIN, str(os.getpid())], stdin=subprocess.DEVNULL
                    )
                )
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def alive(self) -> int:
        return sum(1 for p in self.procs if p.poll() is None)

    def stop(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()  # a spinning loop holds nothing worth a graceful stop
        for p in self.procs:
            p.wait()
