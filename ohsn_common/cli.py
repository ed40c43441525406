"""The `ohsn` command line (DESIGN.md §5). Each subcommand imports its module lazily."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ohsn_common.errors import OhsnError


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def _scenarios(spec: str):
    from ohsn_common.sim.scenarios import load_scenario

    return [load_scenario(s.strip()) for s in spec.split(",") if s.strip()]


def cmd_bench(args: argparse.Namespace) -> int:
    from ohsn_common.bench import harness, methods
    from ohsn_common.sim.metrics import markdown_table

    names = methods.expand(args.methods)
    scenarios = _scenarios(args.scenarios)
    result = harness.bench(names, scenarios, args.episodes, args.seed, args.workers, args.out)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(markdown_table(result["results"]))
        meta = result["meta"]
        print(
            f"{sum(r['episodes'] for r in result['results'])} episodes in {meta['wall_s']:.1f} s "
            f"({meta['episodes_per_s']:.2f} episodes/s, {args.workers} workers); "
            f"wrote {args.out}/results.json, table.md, success_rates.png"
        )
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    from ohsn_common.bench import methods
    from ohsn_common.bench.figures import render_episode
    from ohsn_common.bench.runner import Trace, run_episode
    from ohsn_common.sim.scenarios import load_scenario, make_episode

    sc = load_scenario(args.scenario)
    policy = methods.build(args.method, sc)
    episode = make_episode(sc, args.seed, args.episode)
    coop = episode.crowd.cooperative.copy()
    trace = Trace()
    rec = run_episode(policy, episode, method=args.method, trace=trace)
    title = f"{args.method} · {sc.name} · seed {args.seed} ep {args.episode}: {rec.outcome} at {rec.time_s:.2f} s"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    render_episode(episode, trace, coop, title, args.out)
    print(f"{title}\nwrote {args.out}")
    return 0


def cmd_bench_sim(args: argparse.Namespace) -> int:
    from ohsn_common.sim.benchmark import bench_sim

    res = bench_sim(args.scenario, args.steps, args.seed)
    print(json.dumps(res, indent=2) if args.json else res["text"])
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ohsn", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    b = sub.add_parser("bench", help="benchmark methods on scenarios (Table I)")
    b.add_argument("--methods", default="orca,sf", help="comma list, or 'all' for the Table I rows")
    b.add_argument("--scenarios", default="low,mid,high", help="names, .toml or ETH/UCY .txt files")
    b.add_argument("--episodes", type=_positive_int, default=250)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--workers", type=_positive_int, default=2)
    b.add_argument("--out", type=Path, default=Path("out/bench"))
    b.add_argument("--json", action="store_true", help="print results.json instead of the table")
    b.set_defaults(func=cmd_bench)

    r = sub.add_parser("render", help="trajectory figure of one episode (PNG)")
    r.add_argument("--method", required=True)
    r.add_argument("--scenario", default="mid")
    r.add_argument("--episode", type=int, default=0)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--out", type=Path, default=Path("out/episode.png"))
    r.set_defaults(func=cmd_render)

    s = sub.add_parser("bench-sim", help="simulator step time (ORCA + ray-cast sensing)")
    s.add_argument("--scenario", default="low")
    s.add_argument("--steps", type=_positive_int, default=5000)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_bench_sim)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except OhsnError as exc:
        print(f"ohsn {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ohsn {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
