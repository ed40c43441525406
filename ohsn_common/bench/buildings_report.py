"""The worlds-with-walls table (docs/buildings.md): one table per scenario, from `ohsn bench`.

`ohsn bench` writes it to OUT/buildings.md whenever a scenario has walls;
`python -m ohsn_common.bench.buildings_report OUT docs/buildings.md` puts it into the
page between its BEGIN/END markers, so the page's numbers always come from a run.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from ohsn_common.sim.metrics import EpisodeRecord

BEGIN, END = "<!-- BEGIN buildings table -->", "<!-- END buildings table -->"
OPEN_PLANE_TRAINED = ("dsrnn", "gstrl")  # learned baselines: trained in the open plane


def _pct(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.1f}"


def _ci(ci: list[float], scale: float = 100.0) -> str:
    return f"({scale * ci[0]:.1f}–{scale * ci[1]:.1f})"


def _row(r: dict[str, Any]) -> str:
    note = " (trained in the open plane)" if r["method"] in OPEN_PLANE_TRAINED else ""
    ratio = r.get("time_ratio")
    return (
        f"| {r['method']}{note} | {r['episodes']} | {_pct(r['sr'])} {_ci(r['sr_ci95'])} "
        f"| {_pct(r['cr'])} | {_pct(r['wall_cr'])} {_ci(r['wall_cr_ci95'])} | {_pct(r['or'])} "
        f"| {r['spl']:.2f} ({r['spl_ci95'][0]:.2f}–{r['spl_ci95'][1]:.2f}) "
        f"| {'—' if ratio is None else f'{ratio:.2f}'} | {_pct(r['air'])} "
        f"| {_pct(r['personal_space'])} {_ci(r['personal_space_ci95'])} "
        f"| {r['stalled_s']:.1f} | {_pct(r['cr_first_2s'])} "
        f"| {r['human_wall_contacts_per_episode']:.2f} |"
    )


HEAD = (
    "| method | episodes | SR % (95 % CI) | CR % | wall CR % (95 % CI) | OR % | SPL (95 % CI) "
    "| time ratio | AIR % | personal space % (95 % CI) | stalled s | CR ≤ 2 s % "
    "| person–wall contacts / episode |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|\n"
)


def buildings_tables(rows: list[dict[str, Any]]) -> str:
    """One table per scenario, in the order the rows came (the run's scenario order)."""
    scenarios: list[str] = []
    for r in rows:
        if r["scenario"] not in scenarios:
            scenarios.append(r["scenario"])
    parts = []
    for sc in scenarios:
        lines = [_row(r) for r in rows if r["scenario"] == sc]
        parts.append(f"### {sc}\n\n" + HEAD + "\n".join(lines) + "\n")
    return "\n".join(parts)


def first_2s_hits(records: list[EpisodeRecord], method: str = "stay") -> dict[str, float]:
    """Per scenario: share of `method`'s episodes hit (person or wall) within the first 2 s."""
    by: dict[str, list[bool]] = {}
    for r in records:
        if r.method == method:
            hit = r.outcome in ("collision", "wall_collision") and r.time_s <= 2.0 + 1e-9
            by.setdefault(r.scenario, []).append(hit)
    return {sc: sum(v) / len(v) for sc, v in by.items()}


def put_into(page: Path, table: str) -> None:
    text = page.read_text()
    if BEGIN not in text or END not in text:
        raise SystemExit(f"{page}: no {BEGIN} ... {END} markers")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    page.write_text(f"{head}{BEGIN}\n{table}{END}{tail}")


def main(argv: list[str]) -> int:
    out, page = Path(argv[0]), Path(argv[1])
    rows = json.loads((out / "results.json").read_text())["results"]
    put_into(page, buildings_tables(rows))
    print(f"wrote the table of {out / 'results.json'} into {page}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
