"""Which CPUs each service runs on: a profile's `cpus` keeps the control path to itself.

A service whose [[service]] entry says `cpus = [0]` runs on those CPUs only; every service
without `cpus` runs on the CPUs that no entry claimed. Why: when a Tracks message arrives,
the MPC, Stage I and Stage II all wake at once. On this 2-core machine, with everything free
to run anywhere, the command came back in 5.4 ms at the median (`ohsn bench-stack`). Pinning
the source of tracks and the MPC to CPU 0, and the inference and the router to CPU 1, cut
that to 2.7 ms (docs/latency.md): the MPC gets its core when it needs it, and its caches
and the source's stay warm on that core.

When a claim cannot be honoured (a CPU this machine lacks, or no CPU left for the others),
nothing is pinned, and the launcher's banner says so: a profile must run anywhere.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Iterable, Sequence

from ohsn_common.errors import ConfigError


def check_cpus(value: object, where: str) -> tuple[int, ...]:
    """A profile's `cpus`: a non-empty list of CPU numbers."""
    ok = (
        isinstance(value, list)
        and value
        and all(isinstance(c, int) and not isinstance(c, bool) and 0 <= c < 4096 for c in value)
    )
    if not ok:
        raise ConfigError(f"{where} must be a non-empty list of CPU numbers, e.g. [0]")
    assert isinstance(value, list)
    return tuple(sorted(set(value)))


def parse_cpu_flag(text: str) -> tuple[int, ...]:
    """`--cpus 0,2`: the argparse type of every service's flag."""
    try:
        cpus = tuple(sorted({int(c) for c in text.split(",")}))
    except ValueError:
        cpus = ()
    if not cpus or min(cpus) < 0:
        raise argparse.ArgumentTypeError(f"not a comma-separated list of CPU numbers: {text!r}")
    return cpus


def available_cpus() -> frozenset[int]:
    """The CPUs this process may run on (all of them where the OS cannot tell)."""
    if hasattr(os, "sched_getaffinity"):
        return frozenset(os.sched_getaffinity(0))
    return frozenset(range(os.cpu_count() or 1))


def place(
    claims: Sequence[tuple[str, tuple[int, ...] | None]], available: Iterable[int]
) -> tuple[dict[str, tuple[int, ...]], str]:
    """(service -> its CPUs, a line for the banner). `claims`: (service, cpus or None) pairs."""
    avail = frozenset(available)
    claimed = {c for _, cpus in claims if cpus for c in cpus}
    if not claimed:
        return {}, ""
    missing = sorted(claimed - avail)
    rest = tuple(sorted(avail - claimed))
    if missing:
        return {}, f"CPUs: not pinned (the profile claims CPU {missing[0]}, not one of " \
                   f"{_span(avail)} here)"  # fmt: skip
    unclaimed = [name for name, cpus in claims if not cpus]
    if unclaimed and not rest:
        return {}, f"CPUs: not pinned (the claims take all of {_span(avail)}, none is left for " \
                   f"{', '.join(unclaimed)})"  # fmt: skip
    out = {name: cpus or rest for name, cpus in claims}
    groups: dict[tuple[int, ...], list[str]] = {}
    for name, cpus in out.items():
        groups.setdefault(cpus, []).append(name)
    parts = [f"{', '.join(names)} on {_span(cpus)}" for cpus, names in groups.items()]
    return out, "CPUs: " + "; ".join(parts)


def pin_self(cpus: tuple[int, ...] | None) -> None:
    """Run this process (and the threads it starts from now on) on `cpus`."""
    if not cpus:
        return
    if not hasattr(os, "sched_setaffinity"):
        return  # not Linux: the placement is an optimisation, not a contract
    try:
        os.sched_setaffinity(0, cpus)
    except OSError:
        raise ConfigError(
            f"--cpus {','.join(map(str, cpus))}: this process may only use {_span(available_cpus())}"
        ) from None


def _span(cpus: Iterable[int]) -> str:
    cpus = sorted(cpus)
    if len(cpus) > 1 and cpus == list(range(cpus[0], cpus[-1] + 1)):
        return f"CPUs {cpus[0]}-{cpus[-1]}"
    return ("CPU " if len(cpus) == 1 else "CPUs ") + ",".join(map(str, cpus))
