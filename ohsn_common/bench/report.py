"""docs/results.md: Table I beside the paper's, and the real-crowd table, from `ohsn bench`.

`ohsn bench --methods all --scenarios low,mid,high,realcrowds` writes both:
the simulated scenarios go into Table I (both collision rules), recorded
scenes into the real-crowd table, each with paired differences.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ohsn_common.bench.paper import OURS_TO_PAPER, PUBLISHED_TABLE_I
from ohsn_common.sim.metrics import METRICS_FOOTNOTE, EpisodeRecord, markdown_table

SCENARIOS = ("low", "mid", "high")


def _cell(x: float | None, pct: bool = True) -> str:
    if x is None:
        return "—"
    return f"{100 * x:.1f}" if pct else f"{x:.2f}"


def pivot(rows: list[dict[str, Any]], scenarios: list[str], crowdnav: bool = False) -> str:
    """One row per method: SR | CR | OR | ANT | AIR per scenario (CrowdNav rule: SR | CR | OR)."""
    cols = ("SR", "CR", "OR") if crowdnav else ("SR", "CR", "OR", "ANT", "AIR")
    head = "| method | " + " | ".join(f"{s}: " + " | ".join(cols) for s in scenarios) + " |\n"
    head += "|---|" + "---|" * (len(cols) * len(scenarios)) + "\n"
    lines = []
    for m in dict.fromkeys(r["method"] for r in rows):
        cells = []
        for s in scenarios:
            r = next((r for r in rows if r["method"] == m and r["scenario"] == s), None)
            if r is None:
                cells += ["—"] * len(cols)
            elif crowdnav:
                cn = r["crowdnav"]
                cells += [_cell(cn["sr"]), _cell(cn["cr"]), _cell(cn["or"])]
            else:
                cells += [_cell(r["sr"]), _cell(r["cr"]), _cell(r["or"]),
                          _cell(r["ant_s"], False), _cell(r["air"])]  # fmt: skip
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return head + "\n".join(lines) + "\n"


def pivot_real(rows: list[dict[str, Any]], scenarios: list[str]) -> str:
    """Real crowds: SR | CR | AIR per recorded scene, and their mean."""
    head = "| method | " + " | ".join(f"{s}: SR | CR | AIR" for s in scenarios)
    head += " | mean: SR | CR | AIR |\n|---|" + "---|" * (3 * len(scenarios) + 3) + "\n"
    lines = []
    for m in dict.fromkeys(r["method"] for r in rows):
        mine = [r for s in scenarios for r in rows if r["method"] == m and r["scenario"] == s]
        cells = [c for r in mine for c in (_cell(r["sr"]), _cell(r["cr"]), _cell(r["air"]))]
        if len(mine) == len(scenarios):
            cells += [_cell(float(np.mean([r[k] for r in mine]))) for k in ("sr", "cr", "air")]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return head + "\n".join(lines) + "\n"


def pivot_paper() -> str:
    head = (
        "| method (paper) | "
        + " | ".join(f"{s}: SR | CR | OR | ANT | AIR" for s in SCENARIOS)
        + " |\n"
    )
    head += "|---|" + "---|" * (5 * len(SCENARIOS)) + "\n"
    lines = []
    for m, by in PUBLISHED_TABLE_I.items():
        cells = [
            f"{v:.2f}" if k == 3 else f"{v:.1f}" for s in SCENARIOS for k, v in enumerate(by[s])
        ]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return head + "\n".join(lines) + "\n"


# The comparisons the issues ask about: ours against its ablations and the strongest baselines
# (plus Stage I against no cooperation at the same fixed horizon, when an mpc-h<k>-nocoop ran).
PAIRS = (("ours", "ours-fixed-h"), ("ours", "ours-no-coop"), ("ours", "gstrl"), ("ours", "orca"))


def _paired_cell(d: np.ndarray) -> str:
    if d.size == 0:
        return "—"
    half = 1.96 * d.std(ddof=1) / math.sqrt(d.size) if d.size > 1 else float("nan")
    return (
        f"{100 * d.mean():+.1f} ({100 * (d.mean() - half):+.1f} to {100 * (d.mean() + half):+.1f})"
    )


def paired_differences(
    records: list[EpisodeRecord], scenarios: list[str], pooled: bool = False
) -> str:
    """SR(A) - SR(B) on the same episodes, with a 95 % CI of the mean paired difference.

    Every method meets the same crowds, so pairing removes the crowd-to-crowd
    variance that the separate Wilson intervals carry: a narrower, honest interval.
    `pooled` adds a column over all the scenarios' episodes together.
    """
    ok = {(r.method, r.scenario, r.index): r.outcome == "success" for r in records}
    methods = {r.method for r in records}
    cols = [*scenarios, *(["all"] if pooled else [])]
    lines = ["| A − B | " + " | ".join(f"{s}: ΔSR (95 % CI)" for s in cols) + " |",
             "|---|" + "---|" * len(cols)]  # fmt: skip
    nocoop = sorted(m for m in methods if re.fullmatch(r"mpc-h\d+-nocoop", m))
    for a, b in (*PAIRS, *(("ours-fixed-h", m) for m in nocoop)):
        if a not in methods or b not in methods:
            continue
        diffs = []
        for s in scenarios:
            idx = sorted(i for (m, sc, i) in ok if m == a and sc == s and (b, s, i) in ok)
            diffs.append(np.array([float(ok[(a, s, i)]) - float(ok[(b, s, i)]) for i in idx]))
        cells = [_paired_cell(d) for d in diffs]
        if pooled:
            cells.append(_paired_cell(np.concatenate(diffs)))
        lines.append(f"| {a} − {b} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def horizon_vs_noncoop(records: list[EpisodeRecord], path: Path) -> dict[str, Any]:
    """Mean chosen horizon against the true local share of non-cooperative people in view."""
    edges = np.linspace(0, 1, 6)
    out: dict[str, Any] = {}
    fig, ax = plt.subplots(figsize=(6, 3.6))
    by_method: dict[str, tuple[list[float], list[int]]] = {}
    for r in records:
        if r.horizons and r.noncoop_share:
            xs, hs = by_method.setdefault(r.method, ([], []))
            xs.extend(r.noncoop_share)
            hs.extend(r.horizons)
    for method, (xs, hs) in by_method.items():
        x, h = np.asarray(xs), np.asarray(hs, float)
        ok = np.isfinite(x)
        x, h = x[ok], h[ok]
        idx = np.clip(np.digitize(x, edges) - 1, 0, len(edges) - 2)
        centres, means, errs = [], [], []
        for b in range(len(edges) - 1):
            sel = idx == b
            if sel.sum() < 20:
                continue
            centres.append((edges[b] + edges[b + 1]) / 2)
            means.append(float(h[sel].mean()))
            errs.append(1.96 * float(h[sel].std()) / math.sqrt(sel.sum()))
        out[method] = {"share_bin_centre": centres, "mean_horizon": means, "steps": int(x.size)}
        if len(set(hs)) > 1 or method.startswith("ours"):
            ax.errorbar(centres, means, yerr=errs, marker="o", capsize=3, label=method)
    ax.set_xlabel("share of non-cooperative people in view (truth)")
    ax.set_ylabel("mean chosen horizon")
    ax.set_ylim(0.5, 10.5)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return out


def horizon_spread(records: list[EpisodeRecord], scenarios: list[str]) -> str:
    """How much the chosen horizon varies: its distribution per scenario, and within episodes."""
    lines = ["How the chosen horizon varies (methods that choose it):", "",
             "| method | scenario | mean h | h distribution (share of steps) | mean within-episode std |",
             "|---|---|---|---|---|"]  # fmt: skip
    by: dict[tuple[str, str], list[EpisodeRecord]] = {}
    for r in records:
        if r.horizons:
            by.setdefault((r.method, r.scenario), []).append(r)
    for (m, sc), recs in sorted(by.items(), key=lambda kv: (kv[0][0], scenarios.index(kv[0][1]))):
        hs = np.concatenate([r.horizons for r in recs])
        if len(set(hs.tolist())) == 1:
            continue  # a fixed horizon
        vals, counts = np.unique(hs, return_counts=True)
        dist = ", ".join(f"{v}: {c / hs.size:.2f}" for v, c in zip(vals, counts))
        spread = float(np.mean([np.std(r.horizons) for r in recs]))
        lines.append(f"| {m} | {sc} | {hs.mean():.2f} | {dist} | {spread:.2f} |")
    return "\n".join(lines) + "\n"


def write_results_md(result: dict[str, Any], records: list[EpisodeRecord], docs: Path) -> Path:
    docs.mkdir(parents=True, exist_ok=True)
    meta = result["meta"]
    rows = result["results"]
    names = list(dict.fromkeys(r["scenario"] for r in rows))
    sim = [s for s in names if s in SCENARIOS]
    real = [s for s in names if meta.get("scenarios", {}).get(s, {}).get("file")]
    sim_rows = [r for r in rows if r["scenario"] in sim]
    real_rows = [r for r in rows if r["scenario"] in real]
    sim_records = [r for r in records if r.scenario in sim]
    lines = _results_header(meta, rows)
    hv: dict[str, Any] = {}
    if sim_rows:
        lines += _simulated_tables(sim_rows, sim, records, docs)
        hv = horizon_vs_noncoop(sim_records, docs / "horizon_vs_noncoop.png")
    if real_rows:
        lines += _real_crowd_tables(real_rows, real, records, meta, docs)
    lines += ["## Full table", "", markdown_table(rows), METRICS_FOOTNOTE]
    lines += _method_sources(rows)
    if sim_rows:
        lines += _simulated_figures(hv, sim_records, sim)
    path = docs / "results.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def _results_header(meta: dict[str, Any], rows: list[dict[str, Any]]) -> list[str]:
    return [
        "# Results: Table I in our simulator, and real crowds",
        "",
        "Generated by the command below; do not edit by hand.",
        "",
        f"- command: `{meta['command']}`",
        f"- date: {meta['date']}; machine: {meta['machine']}; Python {meta['python']}; commit {meta['git_commit']}",
        f"- base seed {meta['seed']}: episode *i* of a scenario is the same crowd for every method "
        f"(seeded by the scenario's content); {rows[0]['episodes']} episodes per cell; "
        f"wall {meta['wall_s'] / 60:.1f} min on {meta.get('runner', str(meta['workers']) + ' workers')}",
        "- protocol: docs/design.md (CrowdNav-style circle crossing, 20 humans, ORCA; cooperative humans "
        "yield to the robot, non-cooperative ones ignore it; 5 m ray-cast sensing with occlusion; unicycle "
        "robot; fair starts).",
        "",
    ]


def _simulated_tables(
    sim_rows: list[dict[str, Any]], sim: list[str], records: list[EpisodeRecord], docs: Path
) -> list[str]:
    """Table I (swept and CrowdNav rules), the paper's, paired differences; writes results_sr.png."""
    from ohsn_common.bench.figures import plot_success_rates

    plot_success_rates(sim_rows, docs / "results_sr.png")
    return [
        "## Table I: ours (measured), swept collision rule (primary)",
        "",
        "Rates in %, ANT in s. SR confidence intervals and the other metrics are in the full "
        "table below.",
        "",
        pivot(sim_rows, sim),
        "## Table I on the CrowdNav collision rule",
        "",
        "The same episodes, scored as CrowdNav does (contact only at step instants, timeout at "
        "49 s), so that the rows can be set beside the paper's and CrowdNav's.",
        "",
        pivot(sim_rows, sim, crowdnav=True),
        "## The paper's Table I (published, for reference)",
        "",
        "Different simulator and implementation: compare orderings, not absolute numbers.",
        "",
        pivot_paper(),
        "## Paired differences in success rate",
        "",
        "Same episodes for both methods; percentage points. An interval that contains 0 is no "
        "evidence of a difference.",
        "",
        paired_differences(records, sim),
    ]


def _real_crowd_tables(
    real_rows: list[dict[str, Any]],
    real: list[str],
    records: list[EpisodeRecord],
    meta: dict[str, Any],
    docs: Path,
) -> list[str]:
    """The recorded-crowd table, its paired differences; writes results_real_sr.png."""
    from ohsn_common.bench.figures import plot_success_rates

    plot_success_rates(real_rows, docs / "results_real_sr.png")
    warn = [w for s in real for w in meta["scenarios"][s].get("data_warnings", [])]
    return [
        "## Real crowds: recorded ETH/UCY people (all non-cooperative: they ignore the robot)",
        "",
        "Swept rule, rates in %. Each scene is replayed at its frame period: "
        + ", ".join(
            f"`{meta['scenarios'][s]['file']}` {meta['scenarios'][s]['frame_period_s']:g} s/frame"
            for s in real
        )
        + ". The robot starts and ends in the occupied part of the scene.",
        "",
        pivot_real(real_rows, real),
        "Paired differences on the same recorded episodes (percentage points; `all` pools the "
        "scenes):",
        "",
        paired_differences(records, real, pooled=True),
        "Data warnings: " + ("; ".join(warn) if warn else "none") + ".",
        "",
        "![real-crowd success rates](results_real_sr.png)",
        "",
    ]


def _method_sources(rows: list[dict[str, Any]]) -> list[str]:
    """One line per method: its paper row and the fields it declares (coop source, ...)."""
    lines = ["## Where the methods come from", ""]
    for m in dict.fromkeys(r["method"] for r in rows):
        r = next(r for r in rows if r["method"] == m)
        extra = {
            k: v for k, v in r.items() if k in ("coop_source", "horizon", "network", "predictor")
        }
        paper = OURS_TO_PAPER.get(m, "—")
        hist = r.get("horizon_hist")
        lines.append(
            f"- `{m}` (paper row: {paper}) {extra if extra else ''}"
            + (f"; horizons chosen: {hist}" if hist else "")
        )
    return lines


def _simulated_figures(
    hv: dict[str, Any], sim_records: list[EpisodeRecord], sim: list[str]
) -> list[str]:
    lines = [
        "",
        "## Figures",
        "",
        "![success rates](results_sr.png)",
        "",
        "Chosen horizon against the share of non-cooperative people in view (the paper "
        "argues for shorter horizons among non-cooperative people; with foresight we measured "
        "the opposite, docs/stage3.md):",
        "",
        "![horizon vs non-cooperative share](horizon_vs_noncoop.png)",
        "",
    ]
    for m, d in hv.items():
        pairs = ", ".join(
            f"{c:.1f}: {h:.2f}" for c, h in zip(d["share_bin_centre"], d["mean_horizon"])
        )
        lines.append(
            f"- `{m}`: mean horizon by non-cooperative share {{{pairs}}} over {d['steps']} steps"
        )
    lines += ["", horizon_spread(sim_records, sim)]
    return lines
