"""The benchmark harness: fair starts, both collision rules, metrics that mean what they say,
pure-JSON output, and the same numbers for the same seed whatever the worker count."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from ohsn_common.baselines.stay import StayRobot
from ohsn_common.cli import main
from ohsn_common.interfaces.episode import run_episode
from ohsn_common.sim.config import Scenario
from ohsn_common.sim.scenarios import BUILTIN, load_scenario, make_episode
from ohsn_common.sim.world import World
from ohsn_common.state import Command
from tests.helpers import hand_episode
from tests.integration.stack import free_port
from tests.test_scenarios import DATA

ETHUCY = ["biwi_hotel.txt", "crowds_zara01.txt", "students001.txt", "uni_examples.txt"]


def scenarios_to_check():
    out = [BUILTIN[n] for n in ("low", "mid", "high")]
    if DATA.exists():
        out += [load_scenario(str(DATA / f)) for f in ETHUCY]
    return out


@pytest.mark.parametrize("seed", [0, 987_654])
def test_stay_is_never_hit_in_the_first_two_seconds(seed):
    """The yardstick of fair starts: nobody reaches an unmoving robot within 2 s."""
    for sc in scenarios_to_check():
        early = 0
        for i in range(25):
            rec = run_episode(StayRobot(), make_episode(sc, seed, i), method="stay")
            early += rec.outcome == "collision" and rec.time_s <= 2.0
        assert early == 0, f"{sc.name}: {early} of 25 stay episodes hit within 2 s"


def test_without_the_fair_start_rule_stay_would_be_hit_early():
    """The rule is what makes starts fair: switched off, the unmoving robot is hit early."""
    sc = dataclasses.replace(
        BUILTIN["low"], fair_start=dataclasses.replace(Scenario().fair_start, window_s=0.0)
    )
    sc = dataclasses.replace(sc, fair_start=dataclasses.replace(sc.fair_start, goal_window_s=-99))
    early = sum(
        (r := run_episode(StayRobot(), make_episode(sc, 0, i))).outcome == "collision"
        and r.time_s <= 2.0
        for i in range(60)
    )
    assert early >= 3


def test_swept_only_contact_ends_the_primary_rule_and_crowdnav_runs_on():
    # The robot passes through a standing person within one 2 s step: the swept rule sees it,
    # no step instant does, so the CrowdNav rule continues until the goal is reached.
    sc = dataclasses.replace(Scenario(name="hand"), dt=2.0, time_limit=20.0)
    ep = hand_episode((-1.0, 0.0, 0.0), (3.0, 0.0), [(0.05, 0.0)], scenario=sc, v_pref=1e-3)
    rec = run_episode(_Forward(), ep, method="fwd")
    assert rec.outcome == "collision" and rec.steps == 1
    assert rec.crowdnav_outcome == "success" and rec.crowdnav_time_s > rec.time_s


def test_crowdnav_times_out_one_second_earlier():
    sc = dataclasses.replace(Scenario(name="hand"), time_limit=3.0)
    world = World(hand_episode((0.0, 0.0, 0.0), (5.0, 0.0), [(5, 5)], scenario=sc, v_pref=1e-3))
    while not world.finished:
        world.step(Command(0.0, 0.0))
    assert world.outcome == "timeout" and world.crowdnav_outcome == "timeout"
    assert world.t == pytest.approx(3.0)


def test_min_separation_only_over_episodes_with_someone_in_view():
    far = hand_episode((0.0, 0.0, 0.0), (0.5, 0.0), [(30.0, 30.0)], v_pref=1e-3)
    rec = run_episode(_Forward(), far, method="fwd")
    assert rec.outcome == "success" and rec.min_separation_m is None


class _Forward(StayRobot):
    name = "fwd"

    def act(self, robot, goal, obs):
        return Command(1.0, 0.0)


def _strip_timing(obj):
    if isinstance(obj, dict):
        return {
            k: _strip_timing(v)
            for k, v in obj.items()
            if k
            not in ("solve_ms", "wall_s", "episodes_per_s", "date", "command", "workers", "runner")
        }
    if isinstance(obj, list):
        return [_strip_timing(v) for v in obj]
    return obj


def test_same_seed_same_results_whatever_the_worker_count(tmp_path):
    runs = []
    for name, workers in (("a", 1), ("b", 2), ("c", 2)):
        out = tmp_path / name
        args = ["bench", "--methods", "orca,mpc-h4-nocoop", "--scenarios", "mid",
                "--episodes", "6", "--workers", str(workers), "--out", str(out)]  # fmt: skip
        assert main(args) == 0
        res = json.loads((out / "results.json").read_text())
        eps = [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines()]
        runs.append((_strip_timing(res), _strip_timing(eps)))
    assert runs[0] == runs[1] == runs[2]


def _ohsn(*args, timeout=240):
    return subprocess.run(
        [sys.executable, "-m", "ohsn_common.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.mark.parametrize(
    "args",
    [
        ["bench", "--methods", "stay", "--scenarios", "low", "--episodes", "2", "--out", "{tmp}"],
        ["bench-sim", "--steps", "50"],
        [
            "bench-mpc",
            "--horizons",
            "2",
            "--states",
            "5",
            "--ipopt-states",
            "0",
            "--figure",
            "{tmp}/m.png",
        ],
        [
            "sweep-horizon",
            "--h-max",
            "1",
            "--episodes",
            "1",
            "--scenarios",
            "low",
            "--out",
            "{tmp}",
        ],
        ["eval", "coop", "--episodes", "1", "--scenarios", "low", "--figure", "{tmp}/r.png"],
        ["bench-coop", "--steps", "20"],
        ["bench-horizon", "--steps", "20"],
        ["bench-stack", "--episodes", "1", "--scenario", "high", "--port", "{port}"],
    ],
    ids=lambda a: a[0] if a[0] != "eval" else "eval-coop",
)
def test_json_commands_print_pure_json(tmp_path, args):
    port = str(free_port())
    proc = _ohsn(
        *[a.replace("{tmp}", str(tmp_path)).replace("{port}", port) for a in args], "--json"
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    json.loads(proc.stdout)  # the whole of stdout, nothing else


def test_eval_coop_takes_every_scenario_form(tmp_path):
    rows = [(10 * k, j + 1, 0.5 * k, 1.5 * j) for k in range(80) for j in range(4)]
    f = tmp_path / "walk.txt"
    f.write_text("\n".join(f"{a}\t{b}\t{c}\t{d}" for a, b, c, d in rows) + "\n")
    proc = _ohsn("eval", "coop", "--episodes", "1", "--scenarios", f"low,{f}", "--json",
                 "--figure", str(tmp_path / "r.png"))  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    res = json.loads(proc.stdout)
    assert set(res["by_scenario"]) == {"low", "walk"}
    assert np.isfinite(res["overall"]["ece"])
