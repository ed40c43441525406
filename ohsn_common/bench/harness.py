"""`ohsn bench`: methods × scenarios × episodes, in parallel workers, into results.json.

Episodes are split into small chunks so the progress bar moves and every
worker stays busy; each worker (a pool process on this host or a Ray worker,
ohsn_common/cluster) builds a policy once per (method, scenario) and keeps it
(model loading and solver set-up happen once).
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ohsn_common.bench import methods, paired
from ohsn_common.cluster import Runner, RunStats, run_jobs
from ohsn_common.interfaces.episode import run_episode
from ohsn_common.interfaces.policy import RobotPolicy
from ohsn_common.sim.buildings import is_building
from ohsn_common.sim.config import Scenario
from ohsn_common.sim.metrics import EpisodeRecord, markdown_table, summarize
from ohsn_common.sim.scenarios import make_episode, recording_of, scenario_fingerprint
from ohsn_common.sim.sensing import sensing_name, sensor_changes

CHUNK = 5


@dataclass(frozen=True)
class Task:
    method: str
    scenario: Scenario
    seed: int
    indices: tuple[int, ...]


_POLICIES: dict[tuple[str, str], RobotPolicy] = {}


def run_task(task: Task) -> list[EpisodeRecord]:
    key = (task.method, task.scenario.name)
    policy = _POLICIES.get(key)
    if policy is None:
        policy = _POLICIES[key] = methods.build(task.method, task.scenario)
    return [
        run_episode(policy, make_episode(task.scenario, task.seed, i), method=task.method)
        for i in task.indices
    ]


def make_tasks(
    method_names: list[str], scenarios: list[Scenario], episodes: int, seed: int, first: int = 0
) -> list[Task]:
    from ohsn_common.bench.methods import factory

    for m in method_names:
        factory(m)  # an unknown or out-of-range name stops the run here, not at its first episode
    tasks = []
    for m in method_names:
        for sc in scenarios:
            for start in range(first, first + episodes, CHUNK):
                idx = tuple(range(start, min(start + CHUNK, first + episodes)))
                tasks.append(Task(m, sc, seed, idx))
    return tasks


def run_tasks(
    tasks: list[Task], runner: Runner, label: str = "episodes"
) -> tuple[list[EpisodeRecord], RunStats]:
    """Every task's records, in task order, wherever `runner` runs them."""
    chunks, stats = run_jobs(
        run_task, tasks, runner, label,
        size=lambda t: len(t.indices), describe=lambda t: f"{t.method}/{t.scenario.name}",
    )  # fmt: skip
    return [r for chunk in chunks for r in chunk], stats


def group(records: list[EpisodeRecord]) -> dict[tuple[str, str], list[EpisodeRecord]]:
    cells: dict[tuple[str, str], list[EpisodeRecord]] = {}
    for r in records:
        cells.setdefault((r.method, r.scenario), []).append(r)
    for recs in cells.values():
        recs.sort(key=lambda r: r.index)
    return cells


def machine_info() -> dict[str, Any]:
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return {
        "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "command": " ".join(["ohsn", *sys.argv[1:]]),
        "machine": f"{platform.machine()} {platform.processor() or ''} {os.cpu_count()} cores".strip(),
        "python": platform.python_version(),
        "git_commit": commit,
    }


def bench(
    method_names: list[str],
    scenarios: list[Scenario],
    episodes: int,
    seed: int,
    runner: Runner,
    out: Path,
    docs: Path | None = None,
) -> dict[str, Any]:
    tasks = make_tasks(method_names, scenarios, episodes, seed)
    records, stats = run_tasks(tasks, runner)
    wall = stats.wall_s
    cells = group(records)
    rows = []
    for m in method_names:
        for sc in scenarios:
            row = summarize(cells[(m, sc.name)])
            row.update(method_info(m))
            row["sensing"] = sensing_name(sc.sensor)
            ref = cells.get((paired.REFERENCE, sc.name))
            if ref and m != paired.REFERENCE:
                row["vs_orca"] = paired.versus(cells[(m, sc.name)], ref)
            rows.append(row)
    meta = machine_info()
    meta.update(
        {
            "scenarios": {sc.name: scenario_info(sc) for sc in scenarios},
            "seed": seed,
            "workers": None if runner.cluster else runner.workers,
            "runner": runner.describe(),
            "nodes": stats.nodes,
            "retried": stats.retried,
            "wall_s": wall,
            "episodes_per_s": len(records) / wall if wall > 0 else None,
        }
    )
    result = {"meta": meta, "results": rows}
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(result, indent=2))
    with open(out / "episodes.jsonl", "w") as fh:
        for r in sorted(records, key=lambda r: (r.method, r.scenario, r.index)):
            fh.write(json.dumps(r.to_dict()) + "\n")
    table = markdown_table(rows)
    (out / "table.md").write_text(table)
    from ohsn_common.bench.figures import plot_success_rates

    plot_success_rates(rows, out / "success_rates.png")
    if any(is_building(sc) for sc in scenarios):
        from ohsn_common.bench.buildings_report import buildings_tables

        (out / "buildings.md").write_text(buildings_tables(rows))
    if docs is not None:
        from ohsn_common.bench.report import write_results_md

        result["docs"] = str(write_results_md(result, records, docs))
    return result


def scenario_info(sc: Scenario) -> dict[str, Any]:
    """What identifies a scenario in results.json: its content fingerprint, its sensing (the
    preset's name, or 'custom', and the sensor fields that differ from perfect), its data's
    warnings."""
    info: dict[str, Any] = {
        "fingerprint": scenario_fingerprint(sc)[:16],
        "sensing": sensing_name(sc.sensor),
        "sensor": sensor_changes(sc.sensor),
    }
    if sc.humans_source == "recorded":
        info |= {
            "file": Path(sc.recorded.file).name,
            "frame_period_s": sc.recorded.frame_period_s,
            "data_warnings": list(recording_of(sc).warnings),
        }
    return info


def method_info(name: str) -> dict[str, Any]:
    """Extra fields a method declares about itself for results.json (e.g. its coop source)."""
    info = getattr(methods.factory(name), "info", None)
    return dict(info) if info else {}
