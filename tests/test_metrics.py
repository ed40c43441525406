"""Each Table I metric on hand-built episodes and records."""

import math

import numpy as np
import pytest

from ohsn_common.interfaces.episode import Trace, run_episode
from ohsn_common.interfaces.policy import RobotPolicy
from ohsn_common.sim.metrics import EpisodeRecord, markdown_table, summarize, wilson_interval
from ohsn_common.state import Command
from tests.helpers import hand_episode


class Script(RobotPolicy):
    """Drive at 1 m/s along +x, except stand still for steps in `pause`."""

    def __init__(self, pause=()):
        self.pause = set(pause)
        self.k = 0

    def act(self, robot, goal, obs):
        self.k += 1
        return Command(0.0 if self.k in self.pause else 1.0, 0.0)


def test_run_episode_metrics_on_a_scripted_trajectory():
    # Robot from x=0 to the goal at x=8 along y=0; a static person at (4, 0.8):
    # surface distance there = 0.8 - 0.6 = 0.2 < 0.25, so some steps intrude.
    ep = hand_episode((0.0, 0.0, 0.0), (8.0, 0.0), [(4.0, 0.8)], v_pref=1e-4)
    trace = Trace()
    rec = run_episode(Script(pause=range(10, 18)), ep, method="script", trace=trace)
    assert rec.outcome == "success"
    xs = np.array(trace.robot)[:, 0]
    assert rec.path_length_m == pytest.approx(xs[-1] - xs[0])
    assert rec.time_s == pytest.approx(0.25 * rec.steps)
    surf = np.hypot(xs[1:] - 4.0, 0.8) - 0.6
    assert rec.intrusion_steps == int((surf < 0.25).sum()) > 0
    # Frozen: the paused steps, once the acceleration bound has brought v below 0.05.
    assert rec.frozen_steps == 7  # 8 paused steps; the first only decelerates to 0.5 m/s
    assert rec.min_separation_m == pytest.approx(0.2, abs=1e-3)


def rec(outcome, t=10.0, length=9.0, steps=40, intr=0, frozen=0, min_sep=0.5):
    return EpisodeRecord("m", "s", 0, 0, outcome, t, length, steps, intr, frozen, min_sep, 0)


def test_summarize_rates_times_and_air():
    records = [
        rec("success", t=10.0, length=9.0, steps=40, intr=4),
        rec("success", t=12.0, length=11.0, steps=48, intr=0),
        rec("collision", t=3.0, length=2.0, steps=12, intr=6, min_sep=-0.1),
        rec("timeout", t=50.0, length=20.0, steps=200, intr=20, frozen=100),
    ]
    s = summarize(records)
    assert (s["sr"], s["cr"], s["or"]) == (0.5, 0.25, 0.25)
    assert s["ant_s"] == pytest.approx(11.0)  # successes only
    assert s["atl_m"] == pytest.approx(10.0)
    assert s["air"] == pytest.approx(np.mean([4 / 40, 0, 6 / 12, 20 / 200]))
    assert s["frozen"] == pytest.approx(100 / 300)
    assert s["min_separation_m"]["min"] == pytest.approx(-0.1)
    table = markdown_table([s])
    assert "| m | s | 4 | 50.0" in table


def test_no_success_gives_no_ant():
    s = summarize([rec("collision"), rec("timeout")])
    assert s["ant_s"] is None and s["atl_m"] is None
    assert "—" in markdown_table([s])


def test_wilson_interval():
    lo, hi = wilson_interval(0, 250)
    assert lo == 0.0 and hi == pytest.approx(0.0151, abs=1e-4)
    lo, hi = wilson_interval(125, 250)
    assert lo == pytest.approx(0.4383, abs=1e-3) and hi == pytest.approx(0.5617, abs=1e-3)
    assert math.isclose(sum(wilson_interval(250, 250)), 1.0 + wilson_interval(250, 250)[0])


def test_paired_differences_compare_the_same_episodes():
    from ohsn_common.bench.report import paired_differences

    def rec(method, i, outcome):
        return EpisodeRecord(method, "low", 0, i, outcome, 10.0, 9.0, 40, 0, 0, 0.2, 0)

    a = ["success"] * 8 + ["collision"] * 2  # 80 %
    b = ["success"] * 6 + ["collision"] * 4  # 60 %, failing on a superset of A's episodes
    records = [rec("ours", i, o) for i, o in enumerate(a)] + [
        rec("orca", i, o) for i, o in enumerate(b)
    ]
    records.append(rec("orca", 99, "success"))  # no partner episode: left out
    table = paired_differences(records, ["low", "mid", "high"])
    row = next(line for line in table.splitlines() if "ours − orca" in line)
    # d = (0,0,0,0,0,0,1,1,0,0): mean 0.2, sd 0.4216, half-width 1.96 * 0.4216 / sqrt(10) = 0.261
    assert "+20.0 (-6.1 to +46.1)" in row and row.count("—") == 2  # mid, high: no episodes


def test_efficiency_against_orca_uses_the_episodes_both_finish():
    from ohsn_common.bench.paired import versus

    def rec(method, i, outcome, t, path):
        return EpisodeRecord(method, "mid", 0, i, outcome, t, path, int(t / 0.25), 0, 0, None, 0)

    orca = [rec("orca", 0, "success", 10.0, 9.0), rec("orca", 1, "collision", 3.0, 2.0),
            rec("orca", 2, "success", 12.0, 11.0)]  # fmt: skip
    ours = [rec("ours", 0, "success", 12.0, 9.9), rec("ours", 1, "success", 30.0, 20.0),
            rec("ours", 2, "timeout", 50.0, 5.0)]  # fmt: skip
    v = versus(ours, orca)
    assert v is not None and v["episodes"] == 1  # only episode 0: 1 is ORCA's failure, 2 ours
    assert v["time_ratio"] == pytest.approx(1.2) and v["path_ratio"] == pytest.approx(1.1)
    assert v["time_ci95"] == pytest.approx([1.2, 1.2])
    assert versus(ours[1:], orca[1:]) is None
