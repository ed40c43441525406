"""`ohsn bench`, `render`, the sweeps and the timing benchmarks (simulator, MPC, inference)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import TYPE_CHECKING

from ohsn_common import paths
from ohsn_common.cli.common import (
    add_runner_args,
    add_scenarios_arg,
    note,
    positive_float,
    positive_int,
    print_json,
    runner_of,
    scenarios_of,
)
from ohsn_common.errors import OhsnError

if TYPE_CHECKING:
    from ohsn_common.cli.common import Subparsers


def cmd_bench(args: argparse.Namespace) -> int:
    from ohsn_common.bench import harness, methods
    from ohsn_common.sim.metrics import markdown_table
    from ohsn_common.sim.sensing import with_sensing

    names = methods.expand(args.methods)
    scenarios = with_sensing(scenarios_of(args), args.sensing)
    # `--methods all` is Table I: it also regenerates docs/results.md and its figures.
    docs = args.docs or (Path("docs") if "all" in args.methods.split(",") else None)
    result = harness.bench(
        names, scenarios, args.episodes, args.seed, runner_of(args), args.out, docs
    )
    if args.json:
        print_json(result)
    else:
        print(markdown_table(result["results"]))
        meta = result["meta"]
        print(
            f"{sum(r['episodes'] for r in result['results'])} episodes in {meta['wall_s']:.1f} s "
            f"({meta['episodes_per_s']:.2f} episodes/s, {meta['runner']}"
            + (
                f", {meta['nodes']} nodes, {meta['retried']} tasks run again"
                if args.cluster
                else ""
            )
            + "); "
            f"wrote {args.out}/results.json, table.md, success_rates.png"
            + (f"; {result['docs']}" if "docs" in result else "")
        )
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    from ohsn_common.bench import methods
    from ohsn_common.bench.figures import render_episode
    from ohsn_common.interfaces.episode import Trace, run_episode
    from ohsn_common.sim.scenarios import load_scenarios, make_episode

    scenarios = load_scenarios(args.scenario, args.frame_period)
    if len(scenarios) != 1:
        raise OhsnError("render draws one scenario; --scenario names a set of several")
    sc = scenarios[0]
    policy = methods.build(args.method, sc)
    episode = make_episode(sc, args.seed, args.episode)
    coop = episode.crowd.cooperative.copy()
    trace = Trace()
    rec = run_episode(policy, episode, method=args.method, trace=trace)
    title = f"{args.method} · {sc.name} · seed {args.seed} ep {args.episode}: {rec.outcome} at {rec.time_s:.2f} s"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    render_episode(episode, trace.until(rec.time_s), coop, title, args.out)
    print(f"{title}\nwrote {args.out}")
    return 0


def cmd_bench_sim(args: argparse.Namespace) -> int:
    from ohsn_common.sim.benchmark import bench_orca_walls, bench_sim
    from ohsn_common.sim.scenarios import SUITE_DIR

    res = bench_sim(args.scenario, args.steps, args.seed)
    res["orca_walls"] = bench_orca_walls(args.scenario, args.steps, args.seed)
    # The whole step among walls (routes, wall contacts, occluded sensing, walls observed):
    # the suite's room with pillars and tables, 20 people like the open plane's.
    room = bench_sim(str(SUITE_DIR / "pillars_room.toml"), args.steps, args.seed)
    room["ratio_to_open"] = room["median_ms"] / res["median_ms"]
    room["text"] += f"; {room['ratio_to_open']:.2f} x the open plane's (target <= 2)"
    res["room"] = room
    texts = (res["text"], res["room"]["text"], res["orca_walls"]["text"])
    print_json(res) if args.json else print("\n".join(texts))
    return 0


def cmd_bench_map(args: argparse.Namespace) -> int:
    from ohsn_common.maps.bench import bench_map

    res = bench_map(args.size, args.resolution, args.seed)
    print_json(res) if args.json else print(res["text"])
    return 0


def cmd_bench_mpc(args: argparse.Namespace) -> int:
    from ohsn_common.mpc.benchmark import bench_mpc, format_rows
    from ohsn_common.sim.scenarios import load_scenario

    horizons = [int(h) for h in args.horizons.split(",")]
    scenario = load_scenario(args.scenario) if args.scenario else None
    res = bench_mpc(
        horizons, args.states, args.ipopt_states, args.seed, args.no_filter, args.figure, scenario
    )
    if args.json:
        print_json(res)
    else:
        print(format_rows(res))
        print("targets at h = 10 (docs/design.md §6): whole step median <= 2 ms, p99 <= 5 ms; "
              f"QP alone median <= 1 ms, p99 <= 3 ms; figure: {res.get('figure')}")  # fmt: skip
    return 0


def cmd_sweep_horizon(args: argparse.Namespace) -> int:
    from ohsn_common.bench.sweep import format_sweep, sweep_horizon

    horizons = list(range(1, args.h_max + 1))
    res = sweep_horizon(
        horizons, scenarios_of(args), args.episodes, args.seed, runner_of(args), args.out,
        "-nocoop" if args.nocoop else "",
    )  # fmt: skip
    print_json(res) if args.json else print(format_sweep(res))
    note(f"wrote {args.out}/sweep.json and sweep.png")
    if args.docs:
        from ohsn_common.bench.sweep import write_sweep_md

        note(f"wrote {write_sweep_md(res, args.out, args.docs)}")
    if args.ship:
        from ohsn_common.bench.methods import ship_fixed_horizon

        one = res["best_single_horizon"] | {
            "seed": args.seed,
            "episodes": args.episodes,
            "command": res["meta"]["command"],
        }
        note(ship_fixed_horizon(one))
    return 0


def cmd_sweep_mpc(args: argparse.Namespace) -> int:
    from ohsn_common.bench.tune import format_sweep_mpc, parse_settings, sweep_mpc

    settings = parse_settings(args.set or [])
    res = sweep_mpc(args.base, settings, scenarios_of(args), args.episodes, args.seed, runner_of(args),
                    args.out)  # fmt: skip
    print_json(res) if args.json else print(format_sweep_mpc(res))
    note(f"wrote {args.out}/sweep_mpc.json")
    return 0


def cmd_reachable(args: argparse.Namespace) -> int:
    from ohsn_common.bench.reachable import format_reachable, reachable

    try:
        margins = [float(m) for m in args.margins.split(",") if m.strip()]
    except ValueError:
        margins = []
    if not margins or not all(math.isfinite(m) and m >= 0 for m in margins):
        raise OhsnError(f"--margins: metres >= 0, comma-separated (got {args.margins!r})")
    res = reachable(scenarios_of(args), args.episodes, args.seed, margins)
    print_json(res) if args.json else print(format_reachable(res))
    return 0


def cmd_bench_cluster(args: argparse.Namespace) -> int:
    from ohsn_common.cluster.overhead import bench_cluster

    res = bench_cluster(args.cluster, args.jobs, args.workers)
    print_json(res) if args.json else print(res["text"])
    return 0


def cmd_bench_inference(args: argparse.Namespace) -> int:
    from ohsn_common.bench import inference

    fn = inference.bench_coop if args.command == "bench-coop" else inference.bench_horizon
    res = fn(args.people, args.steps, args.seed)
    print_json(res) if args.json else print(res["text"])
    return 0


def add_bench(sub: Subparsers) -> None:
    b = sub.add_parser("bench", help="benchmark methods on scenarios (Table I)")
    b.add_argument("--methods", default="orca,sf", help="comma list, or 'all' for the Table I rows")
    add_scenarios_arg(b)
    b.add_argument(
        "--sensing",
        metavar="PRESETS",
        help="comma list of sensing presets (perfect, lidar-tracker, camera-tracker): every "
        "scenario runs once per preset, as SCENARIO@PRESET, on the same crowds (docs/sensing.md)",
    )
    b.add_argument("--episodes", type=positive_int, default=250)
    b.add_argument("--seed", type=int, default=0)
    add_runner_args(b)
    b.add_argument("--out", type=Path, default=paths.out("bench"))
    b.add_argument("--json", action="store_true", help="print results.json instead of the table")
    b.add_argument(
        "--docs", type=Path, help="also write results.md + figures here (default with 'all': docs/)"
    )
    b.set_defaults(func=cmd_bench)


def add_render(sub: Subparsers) -> None:
    r = sub.add_parser("render", help="trajectory figure of one episode (PNG)")
    r.add_argument("--method", required=True)
    r.add_argument("--scenario", default="mid", help="a name, .toml or ETH/UCY .txt file")
    r.add_argument("--frame-period", type=positive_float, metavar="S", help="for a .txt file")
    r.add_argument("--episode", type=int, default=0)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--out", type=Path, default=paths.out("episode.png"))
    r.set_defaults(func=cmd_render)


def add_bench_sim(sub: Subparsers) -> None:
    s = sub.add_parser(
        "bench-sim", help="simulator step time (ORCA + ray-cast sensing; ORCA among walls)"
    )
    s.add_argument("--scenario", default="low")
    s.add_argument("--steps", type=positive_int, default=5000)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_bench_sim)


def add_bench_map(sub: Subparsers) -> None:
    s = sub.add_parser("bench-map", help="load time and memory of a big map_server map")
    s.add_argument("--size", type=positive_float, default=200.0, help="side of the square map, m")
    s.add_argument("--resolution", type=positive_float, default=0.05, help="m per cell")
    s.add_argument("--seed", type=int, default=0, help="of the synthetic building")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_bench_map)


def add_bench_mpc(sub: Subparsers) -> None:
    m = sub.add_parser("bench-mpc", help="MPC solve time per horizon; PIQP vs CasADi + IPOPT")
    m.add_argument("--horizons", default="1,2,3,4,5,6,7,8,9,10")
    m.add_argument("--states", type=positive_int, default=600, help="states sampled from episodes")
    m.add_argument(
        "--ipopt-states", type=int, default=40, help="states also solved by IPOPT (0: skip)"
    )
    m.add_argument("--seed", type=int, default=0)
    m.add_argument(
        "--no-filter", action="store_true", help="every human gets CBF rows (stress test)"
    )
    m.add_argument("--scenario", help="states from this scenario's episodes, e.g. pillars_room "
                   "(walls: the MPC gets them as in operation); default: low, mid, high")  # fmt: skip
    m.add_argument("--figure", type=Path, default=paths.out("bench_mpc.png"))
    m.add_argument("--json", action="store_true")
    m.set_defaults(func=cmd_bench_mpc)


def add_sweep_horizon(sub: Subparsers) -> None:
    w = sub.add_parser("sweep-horizon", help="success vs fixed MPC horizon (the paper's Fig. 1)")
    add_scenarios_arg(w)
    w.add_argument("--episodes", type=positive_int, default=250)
    w.add_argument("--h-max", type=positive_int, default=10)
    w.add_argument("--seed", type=int, default=0)
    add_runner_args(w)
    w.add_argument("--nocoop", action="store_true", help="sweep the -nocoop variant")
    w.add_argument("--docs", type=Path, help="also write DOCS/horizon_sweep.md + figure")
    w.add_argument("--out", type=Path, default=paths.out("sweep"))
    w.add_argument("--json", action="store_true")
    w.add_argument(
        "--ship", action="store_true", help="record the best single horizon for ours-fixed-h"
    )
    w.set_defaults(func=cmd_sweep_horizon)


def add_sweep_mpc(sub: Subparsers) -> None:
    sm = sub.add_parser("sweep-mpc", help="success against Stage III settings (dev seeds)")
    sm.add_argument("--base", default="mpc-h8", help="the MPC method whose settings vary")
    sm.add_argument("--set", action="append", metavar="SECTION.NAME=V1,V2",
                    help="mpc.* or foresight.* number, values to try (repeatable)")  # fmt: skip
    add_scenarios_arg(sm)
    sm.add_argument("--episodes", type=positive_int, default=40)
    sm.add_argument("--seed", type=int, default=4000)
    add_runner_args(sm)
    sm.add_argument("--out", type=Path, default=paths.out("sweep_mpc"))
    sm.add_argument("--json", action="store_true")
    sm.set_defaults(func=cmd_sweep_mpc)


def add_reachable(sub: Subparsers) -> None:
    r = sub.add_parser(
        "reachable",
        help="success's upper bound where nobody sees the robot (any robot, any planner)",
    )
    add_scenarios_arg(r, default="pedestrian_overtaking,robot_overtaking,low")
    r.add_argument("--episodes", type=positive_int, default=30)
    r.add_argument("--seed", type=int, default=4100)
    r.add_argument("--margins", default="0,0.05,0.1,0.3",
                   help="surface distances (m) the robot must keep from everyone, comma list")  # fmt: skip
    r.add_argument("--json", action="store_true")
    r.set_defaults(func=cmd_reachable)


def add_bench_cluster(sub: Subparsers) -> None:
    c = sub.add_parser("bench-cluster", help="what Ray adds per job, against the process pool")
    c.add_argument("--cluster", default="local", metavar="ADDRESS",
                   help="local (default), auto, ray://HOST:10001")  # fmt: skip
    c.add_argument("--jobs", type=positive_int, default=2000)
    c.add_argument("--workers", type=positive_int, default=2, help="the pool it is compared with")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_bench_cluster)


def add_bench_inference(sub: Subparsers) -> None:
    for name, what in (("bench-coop", "Stage I"), ("bench-horizon", "Stage II")):
        bi = sub.add_parser(name, help=f"{what} inference time per step (one thread)")
        bi.add_argument("--people", type=positive_int, default=20)
        bi.add_argument("--steps", type=positive_int, default=2000)
        bi.add_argument("--seed", type=int, default=0)
        bi.add_argument("--json", action="store_true")
        bi.set_defaults(func=cmd_bench_inference)
