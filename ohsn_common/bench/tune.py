"""`ohsn sweep-mpc`: success against Stage III settings, one at a time, on development seeds.

    ohsn sweep-mpc --set foresight.kappa_sigma=0,0.3,1 --set mpc.d_noncoop=0.1,0.25 \\
                   --base mpc-h8 --seed 4000 --episodes 40

Each value of each setting is one variant of the base method (the others at
their defaults); every variant meets the same episodes. This is how the
margins, CBF and foresight settings in `mpc/config.py` and `mpc/foresight.py`
were chosen (docs/results.md): never on the benchmark seed 0.
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path
from typing import Any

from ohsn_common.bench import methods
from ohsn_common.bench.harness import group, machine_info, make_tasks, run_tasks
from ohsn_common.cluster import Runner
from ohsn_common.errors import OhsnError
from ohsn_common.interfaces.policy import RobotPolicy
from ohsn_common.sim.config import Scenario
from ohsn_common.sim.metrics import summarize

SECTIONS = ("mpc", "foresight", "tracking")


def parse_settings(specs: list[str]) -> list[tuple[str, str, float]]:
    """['foresight.kappa_sigma=0,0.3'] -> [('foresight', 'kappa_sigma', 0.0), (..., 0.3)]."""
    from ohsn_common.mpc.config import MpcConfig
    from ohsn_common.mpc.foresight import ForesightConfig
    from ohsn_common.tracking.config import TrackFilterConfig

    fields = {"mpc": MpcConfig, "foresight": ForesightConfig, "tracking": TrackFilterConfig}
    out = []
    for spec in specs:
        m = re.fullmatch(r"(\w+)\.(\w+)=([-+0-9.eE,]+)", spec.strip())
        if not m or m.group(1) not in SECTIONS:
            raise OhsnError(
                f"--set {spec!r}: expected mpc.NAME=V1,V2, foresight.NAME=V1,V2 or tracking.NAME=V1,V2"
            )
        section, name = m.group(1), m.group(2)
        known = {f.name: f for f in dataclasses.fields(fields[section])}
        if name not in known or known[name].type not in ("float", "int", float, int):
            numeric = sorted(k for k, f in known.items() if f.type in ("float", "int"))
            raise OhsnError(f"--set {spec!r}: {section} has no number {name!r} (known: "
                            f"{', '.join(numeric)})")  # fmt: skip
        cast = int if known[name].type in ("int", int) else float
        try:
            values = [cast(v) for v in m.group(3).split(",") if v]
        except ValueError:
            raise OhsnError(f"--set {spec!r}: {name} takes {cast.__name__} values") from None
        out += [(section, name, v) for v in values]
    return out


def exact(value: float) -> str:
    """The shortest text that reads back as `value` (a variant's name must build that value)."""
    short = f"{value:g}"
    return short if float(short) == value else repr(value)


def variant_factory(base: str, section: str, name: str, value: float) -> methods.Factory:
    """The base MPC method with one setting changed."""
    m = methods._PARAMETRISED[0][0].match(base)
    if not m:
        raise OhsnError(f"--base {base!r}: an mpc-h<k>[...] method")
    from ohsn_common.mpc.config import MpcConfig
    from ohsn_common.mpc.foresight import ForesightConfig
    from ohsn_common.mpc.policy import FixedHorizon

    h = int(m.group(1))
    coop = {"": "stage1", "-nocoop": "none", "-oracle": "oracle"}[m.group(2) or ""]
    predictor, foresight = methods._variant(m, 3)

    # The field is named at run time (parse_settings checked it is a number of `section`).
    change: dict[str, Any] = {name: value}

    def build(sc: Scenario) -> RobotPolicy:
        mpc_cfg, fs_cfg = MpcConfig(dt=sc.dt), ForesightConfig()
        if section == "mpc":
            mpc_cfg = dataclasses.replace(mpc_cfg, **change)
        elif section == "foresight":
            fs_cfg = dataclasses.replace(fs_cfg, **change)
        policy = methods.mpc_policy(
            sc, FixedHorizon(h), coop, predictor, foresight, mpc_cfg, fs_cfg
        )
        if section == "tracking":
            policy.tracking = dataclasses.replace(policy.tracking, **change)
        return policy

    return build


def sweep_mpc(
    base: str,
    settings: list[tuple[str, str, float]],
    scenarios: list[Scenario],
    episodes: int,
    seed: int,
    runner: Runner,
    out: Path,
) -> dict[str, Any]:
    if seed == 0:
        raise OhsnError("seed 0 is the benchmark seed: tune on development seeds")
    names = [base]
    for section, name, value in settings:
        names.append(f"{base}[{section}.{name}={exact(value)}]")  # methods.factory parses it
    records, _ = run_tasks(make_tasks(names, scenarios, episodes, seed), runner, label="sweep-mpc")
    cells = group(records)
    rows = []
    for m in names:
        for sc in scenarios:
            s = summarize(cells[(m, sc.name)])
            rows.append({k: s[k] for k in ("method", "scenario", "episodes", "sr", "cr", "or",
                                           "sr_ci95", "air", "ant_s")})  # fmt: skip
    result = {"meta": machine_info() | {"seed": seed, "base": base}, "results": rows}
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep_mpc.json").write_text(json.dumps(result, indent=2))
    return result


def format_sweep_mpc(result: dict[str, Any]) -> str:
    scen = list(dict.fromkeys(r["scenario"] for r in result["results"]))
    head = "| variant | " + " | ".join(f"{s}: SR | CR | OR | AIR" for s in scen) + " | mean SR |"
    lines = [head, "|---|" + "---|" * (4 * len(scen) + 1)]
    for m in dict.fromkeys(r["method"] for r in result["results"]):
        mine = [r for r in result["results"] if r["method"] == m]
        cells = [f"{100 * r[k]:.1f}" for r in mine for k in ("sr", "cr", "or", "air")]
        mean = 100 * sum(r["sr"] for r in mine) / len(mine)
        lines.append(f"| {m} | " + " | ".join(cells) + f" | {mean:.1f} |")
    return "\n".join(lines) + "\n"
