"""Rehearsing the MPC's step just before the next Tracks is due (realtime): same commands, sooner.

Between two Tracks messages (0.25 s at 4 Hz) the MPC sleeps, and meanwhile the CPU's caches
lose its code and data (this host runs other work on the core). The next step then took about
twice as long as the same step run back to back: 1.6-2.7 ms against 0.9-1.1 ms in-process
on this 2-core machine, and the step is most of `ohsn bench-stack`'s latency. So, once
Tracks come at a steady rate, the loop runs the last step again `LEAD_S` before the next one
is due, on a twin planner (Planner.twin: the same solvers and kernels, none of the state),
encodes what it would have sent, and throws it all away. Nothing is published and nothing the
real planner holds changes, so every command is what it would have been; it only comes
sooner (docs/latency.md has the figures).

Not in lockstep: there the next Tracks follows our own command at once, with nothing to
predict and no time to fill.
"""

from __future__ import annotations

import itertools
import statistics
from collections import deque
from collections.abc import Callable
from typing import Any

# How long before the next Tracks is due. The source computes its step on the same CPU just
# before it publishes: a rehearsal 4 ms ahead met that work and delayed the Tracks; 8-12 ms
# ahead did not, and the caches were still warm.
LEAD_S = 0.010
MIN_PERIOD_S = 0.05  # faster, the caches stay warm anyway, and a rehearsal would eat the period
# The recent gaps between Tracks must agree with their median this well: a Tracks that comes
# early by less than half the lead still finds the rehearsal done. (The simulator's gaps vary by
# about +-2 ms: its step takes longer in a denser crowd.)
JITTER_S = LEAD_S / 2
GAPS = 8  # how many recent gaps the period is judged from


class Rehearsal:
    """When to rehearse: `saw` each answered Tracks, then `run_if_due` whenever the loop wakes
    (and wait no longer than `due_at`). `rehearse(inputs)` does the work."""

    def __init__(self, rehearse: Callable[[Any], None]) -> None:
        self.rehearse = rehearse
        self.arrivals: deque[float] = deque(maxlen=GAPS + 1)
        self.inputs: Any = None
        self.at: float | None = None  # when to rehearse for the next Tracks; None: not this time

    def saw(self, arrived: float, inputs: Any) -> None:
        """A Tracks that arrived at `arrived` was answered from `inputs` (None: nothing to
        rehearse this time; the arrival still counts for the rate)."""
        if self.arrivals and arrived <= self.arrivals[-1]:
            self.arrivals.clear()  # the clock or the source started over
        self.arrivals.append(arrived)
        self.inputs = inputs
        period = self.period()
        self.at = arrived + period - LEAD_S if period is not None and inputs is not None else None

    def period(self) -> float | None:
        """The Tracks period, if the recent arrivals are steady enough to predict the next."""
        if len(self.arrivals) <= GAPS:
            return None
        gaps = [y - x for x, y in itertools.pairwise(self.arrivals)]
        period = statistics.median(gaps)
        if period < MIN_PERIOD_S or max(abs(g - period) for g in gaps) > JITTER_S:
            return None
        return period

    def due_at(self) -> float | None:
        """When to rehearse for the next Tracks (None: not this time)."""
        return self.at

    def run_if_due(self, now: float) -> bool:
        """Rehearse if it is time; whether it did. Too late (the loop was busy past half the
        lead) it skips this Tracks rather than run into its arrival."""
        at = self.at
        if at is None or now < at:
            return False
        self.at = None  # once per Tracks, run or skipped
        if now > at + LEAD_S / 2:
            return False
        self.rehearse(self.inputs)
        return True
