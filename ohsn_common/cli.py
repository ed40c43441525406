"""The `ohsn` command line (docs/design.md §5). Each subcommand imports its module lazily."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from ohsn_common import paths
from ohsn_common.errors import OhsnError


def finite_json(obj):
    """JSON that every parser reads: NaN and infinities (not JSON) become null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): finite_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_json(v) for v in obj]
    return obj


def print_json(obj) -> None:
    print(json.dumps(finite_json(obj), indent=2, allow_nan=False))


def note(text: str) -> None:
    """Messages about the run go to stderr: stdout carries results (pure JSON with --json)."""
    print(text, file=sys.stderr, flush=True)


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def _scenarios(args: argparse.Namespace):
    """Every command's --scenarios: names, sets, .toml and .txt files (+ --frame-period)."""
    from ohsn_common.sim.scenarios import load_scenarios

    return load_scenarios(args.scenarios, getattr(args, "frame_period", None))


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
    return v


def _goal_ttl(text: str) -> float:
    from ohsn_common.messages import GOAL_TTL_MAX_S

    v = _positive_float(text)
    if not 0.05 <= v <= GOAL_TTL_MAX_S:
        raise argparse.ArgumentTypeError(
            f"a goal's ttl is 0.05 to {GOAL_TTL_MAX_S:g} s, got {text}"
        )
    return v


def add_scenarios_arg(p: argparse.ArgumentParser, default: str = "low,mid,high") -> None:
    p.add_argument(
        "--scenarios",
        default=default,
        help="comma list: low, mid, high, the set realcrowds, .toml scenarios, ETH/UCY .txt files",
    )
    p.add_argument(
        "--frame-period",
        type=_positive_float,
        metavar="S",
        help="seconds per frame id of the .txt files given (default 0.04; ETH biwi_eth: 1/15)",
    )


def cmd_bench(args: argparse.Namespace) -> int:
    from ohsn_common.bench import harness, methods
    from ohsn_common.sim.metrics import markdown_table

    names = methods.expand(args.methods)
    scenarios = _scenarios(args)
    # `--methods all` is Table I: it also regenerates docs/results.md and its figures.
    docs = args.docs or (Path("docs") if "all" in args.methods.split(",") else None)
    result = harness.bench(names, scenarios, args.episodes, args.seed, args.workers, args.out, docs)
    if args.json:
        print_json(result)
    else:
        print(markdown_table(result["results"]))
        meta = result["meta"]
        print(
            f"{sum(r['episodes'] for r in result['results'])} episodes in {meta['wall_s']:.1f} s "
            f"({meta['episodes_per_s']:.2f} episodes/s, {args.workers} workers); "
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
    from ohsn_common.sim.benchmark import bench_sim

    res = bench_sim(args.scenario, args.steps, args.seed)
    print_json(res) if args.json else print(res["text"])
    return 0


def cmd_bench_mpc(args: argparse.Namespace) -> int:
    from ohsn_common.mpc.benchmark import bench_mpc, format_rows

    horizons = [int(h) for h in args.horizons.split(",")]
    res = bench_mpc(
        horizons, args.states, args.ipopt_states, args.seed, args.no_filter, args.figure
    )
    if args.json:
        print_json(res)
    else:
        print(format_rows(res))
        print(f"targets at h = 10: median <= 1 ms, p99 <= 3 ms; figure: {res.get('figure')}")
    return 0


def cmd_sweep_horizon(args: argparse.Namespace) -> int:
    from ohsn_common.bench.sweep import format_sweep, sweep_horizon

    horizons = list(range(1, args.h_max + 1))
    res = sweep_horizon(
        horizons, _scenarios(args), args.episodes, args.seed, args.workers, args.out,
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
    res = sweep_mpc(args.base, settings, _scenarios(args), args.episodes, args.seed, args.workers,
                    args.out)  # fmt: skip
    print_json(res) if args.json else print(format_sweep_mpc(res))
    note(f"wrote {args.out}/sweep_mpc.json")
    return 0


def cmd_imports(args: argparse.Namespace) -> int:
    from ohsn_common.import_graph import report

    root = Path(__file__).resolve().parents[1]
    text, clean = report(root)
    print(text, end="")
    return 0 if clean else 1


def cmd_train(args: argparse.Namespace) -> int:
    import dataclasses

    command = (
        " ".join(["ohsn", *sys.argv[1:]])
        if sys.argv[0].endswith("ohsn")
        else f"ohsn train {args.what}"
    )
    if args.resume and args.what not in ("dsrnn", "gstrl"):
        raise OhsnError("--resume is for dsrnn and gstrl (the horizon policy has --finish)")
    if args.what == "coop":
        from ohsn_common.coop import model as coop_model
        from ohsn_common.coop.config import CoopDataConfig, CoopModelConfig, CoopTrainConfig
        from ohsn_common.coop.train import train

        dcfg = CoopDataConfig()
        if args.episodes:
            dcfg = dataclasses.replace(dcfg, episodes_per_scenario=args.episodes)
        tcfg = CoopTrainConfig(seed=args.seed)
        if args.epochs:
            tcfg = dataclasses.replace(tcfg, epochs=args.epochs)
        out = args.out or paths.ship_path(coop_model.DEFAULT_WEIGHTS)
        info = train(dcfg, CoopModelConfig(), tcfg, out, command)
        near = info["test"]["by_distance"]["near (< 1.5 m)"]
        print(
            f"wrote {out} and {out.with_suffix('.md')} in {info['wall_s'] / 60:.1f} min; test near: "
            f"balanced acc {near['balanced_accuracy']:.3f}, ROC-AUC {near['roc_auc']:.3f}"
        )
        return 0
    if args.what == "horizon":
        from ohsn_common.horizon.config import HorizonEnvConfig, HorizonTrainConfig
        from ohsn_common.horizon.network import WEIGHTS
        from ohsn_common.horizon.train import train as train_horizon

        out = args.out or paths.ship_path(WEIGHTS)
        if args.finish:
            from ohsn_common.horizon.train import finish_run

            info = finish_run(args.finish, out, command)
            print(f"wrote {out} and {out.with_suffix('.md')}: checkpoint {info['best']['steps']}, "
                  f"mean validation SR {info['best']['sr_mean']:.3f}")  # fmt: skip
            return 0
        tcfg = HorizonTrainConfig(seed=args.seed)
        if args.steps:
            tcfg = dataclasses.replace(
                tcfg, total_steps=args.steps, eval_every=min(tcfg.eval_every, args.steps)
            )
        info = train_horizon(HorizonEnvConfig(), tcfg, out, command)
        b = info["best"]
        print(
            f"wrote {out} and {out.with_suffix('.md')} in {info['wall_s'] / 60:.1f} min; best validation "
            f"mean SR {b['sr_mean']:.3f} at step {b['steps']}"
        )
        return 0
    if args.what == "predict":
        from ohsn_common.predict.learned import WEIGHTS as PRED_WEIGHTS
        from ohsn_common.predict.train import PredictTrainConfig
        from ohsn_common.predict.train import train as train_predict

        pcfg = PredictTrainConfig(seed=args.seed)
        if args.episodes:
            pcfg = dataclasses.replace(pcfg, sim_episodes=args.episodes)
        if args.epochs:
            pcfg = dataclasses.replace(pcfg, epochs=args.epochs)
        out = args.out or paths.ship_path(PRED_WEIGHTS)
        info = train_predict(pcfg, out, command)
        print(f"wrote {out} and {out.with_suffix('.md')} in {info['wall_s'] / 60:.1f} min; "
              f"validation ADE {info['val_ade_m']:.3f} m (constant velocity "
              f"{info['val_cv_ade_m']:.3f} m)")  # fmt: skip
        return 0
    if args.what in ("dsrnn", "gstrl"):
        from ohsn_common.baselines.learned.config import NavTrainConfig, env_config
        from ohsn_common.baselines.learned.network import weights_path
        from ohsn_common.baselines.learned.train import train as train_nav

        ncfg = NavTrainConfig(seed=args.seed)
        if args.steps:
            ncfg = dataclasses.replace(
                ncfg, total_steps=args.steps, eval_every=min(ncfg.eval_every, args.steps)
            )
        if args.budget_min:
            ncfg = dataclasses.replace(ncfg, time_budget_s=60 * args.budget_min)
        out = args.out or paths.ship_path(weights_path(args.what))
        info = train_nav(args.what, env_config(args.what), ncfg, out, command, resume=args.resume)
        b = info["best"]
        print(
            f"wrote {out} and {out.with_suffix('.md')} in {info['wall_s'] / 60:.1f} min "
            f"({info['steps_done']} steps); best validation mean SR {b['sr_mean']:.3f} at step {b['steps']}"
        )
        return 0
    raise OhsnError(f"unknown training target {args.what!r}")


def cmd_eval(args: argparse.Namespace) -> int:
    if args.what == "predict":
        return cmd_eval_predict(args)
    args.scenarios = args.scenarios or "low,mid,high"
    from ohsn_common.coop.evaluate import eval_coop, format_eval

    fig = args.figure or paths.out("coop_reliability.png")
    res = eval_coop(args.seed, args.episodes, _scenarios(args), args.weights, fig,
                    detector=args.detector)  # fmt: skip
    if args.json:
        print_json(res)
    else:
        print(format_eval(res))
        print(f"reliability diagram: {res.get('figure')}")
    return 0


def cmd_eval_predict(args: argparse.Namespace) -> int:
    from ohsn_common.predict.evaluate import eval_predict, format_predict
    from ohsn_common.predict.registry import make_predictor

    if not args.scenarios:
        from ohsn_common.errors import ConfigError
        from ohsn_common.sim.scenarios import ethucy_dir

        try:
            ethucy_dir()
            args.scenarios = "low,mid,high,realcrowds"
        except ConfigError:
            note("no ETH/UCY data found: simulator scenes only")
            args.scenarios = "low,mid,high"
    scenarios = _scenarios(args)
    sim = [sc for sc in scenarios if sc.humans_source != "recorded"]
    real = [sc for sc in scenarios if sc.humans_source == "recorded"]
    names = [p.strip() for p in (args.predictors or "cv,social,learned").split(",") if p.strip()]
    from ohsn_common.predict.learned import WEIGHTS as PRED_WEIGHTS

    if not args.predictors and not PRED_WEIGHTS.exists():
        note(f"no {PRED_WEIGHTS.name} (train it with `ohsn train predict`): cv and social only")
        names.remove("learned")
    if "future" in names:
        raise OhsnError("the `future` oracle is the truth itself; evaluate cv, social, learned")
    ref = sim[0] if sim else real[0]
    makers = {n: (lambda n=n: make_predictor(n, ref)) for n in names}
    fig = args.figure or paths.out("predict.png")
    res = eval_predict(sim, real, makers, args.seed, args.episodes, args.test_share, fig)
    if args.docs:
        from ohsn_common.bench.harness import machine_info
        from ohsn_common.predict.evaluate import write_prediction_md

        note(f"wrote {write_prediction_md(res, machine_info()['command'], args.docs)}")
    if args.json:
        print_json(res)
    else:
        print(format_predict(res))
        note(f"figure: {res.get('figure')}")
    return 0


def cmd_up(args: argparse.Namespace) -> int:
    from ohsn_common.launch.launcher import up

    opts = {
        "robot_id": args.robot_id, "port": args.port, "connect": args.connect, "clock": args.clock,
        "episodes": args.episodes, "forever": args.forever, "scenario": args.scenario, "seed": args.seed,
        "first": args.first, "fixed_horizon": args.fixed_horizon, "secure": args.secure,
        "offboard_listen": args.offboard_listen, "frame_period": args.frame_period,
    }  # fmt: skip
    return up(args.profile, opts)


def cmd_bench_stack(args: argparse.Namespace) -> int:
    import statistics
    import tempfile

    from ohsn_common import security
    from ohsn_common.launch.launcher import bench_stack

    opts = {
        "robot_id": "bench", "port": args.port, "connect": None, "episodes": args.episodes, "forever": False,
        "scenario": args.scenario, "seed": args.seed, "first": None, "fixed_horizon": args.fixed_horizon,
        "clock": args.clock,
    }  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="ohsn-bench-certs-") as tmp:
        secure = args.secure
        if secure == "generate" or args.compare:  # throwaway certificates, gone with the directory
            security.init_certs(Path(tmp), "bench", [])
            secure = tmp if secure in (None, "generate") else secure
        if not args.compare:
            res = bench_stack(opts | {"secure": secure if args.secure else None})
            _print_bench_stack(res, args)
            return 0
        # A shared machine's load drifts: alternate the two links, compare medians of medians.
        runs: dict[str, list[float]] = {"plain": [], "mtls": []}
        every = []
        for _ in range(args.compare):
            for link in runs:
                res = bench_stack(opts | {"secure": secure if link == "mtls" else None})
                if not args.json:
                    _print_bench_stack(res, args)
                every.append(res)
                runs[link].append(res["latency"]["p50_ms"])
    plain, mtls = (statistics.median(runs[k]) for k in ("plain", "mtls"))
    if args.json:
        print_json({"runs": every, "median_p50_ms": {"plain": plain, "mtls": mtls}})
    note(f"{args.compare} alternating runs ({args.clock}): median p50 plain text {plain:.2f} ms, "
          f"mTLS {mtls:.2f} ms, difference {mtls - plain:+.2f} ms")  # fmt: skip
    return 0


def _print_bench_stack(res: dict, args: argparse.Namespace) -> None:
    lat = res["latency"]
    if args.json:
        print_json(res)
        return
    link = (
        "mTLS, inference as workstation clients"
        if res["link"] == "mtls"
        else "plain text, loopback"
    )
    print(
        f"tracks -> cmd_vel over Zenoh ({link}), 4 processes, {args.clock}: p50 {lat['p50_ms']:.2f} ms, "
        f"p99 {lat['p99_ms']:.2f} ms, max {lat['max_ms']:.2f} ms; {lat['answered']} of "
        f"{lat['tracks_sent']} tracks answered (loss {100 * lat['loss']:.2f} %); "
        "targets p50 <= 5 ms, p99 <= 15 ms"
    )


def cmd_certs(args: argparse.Namespace) -> int:
    from ohsn_common import security

    written = security.init_certs(args.dir, args.robot_id, args.host, args.days, args.force)
    hosts = ", ".join(dict.fromkeys([*security.DEFAULT_HOSTS, *args.host]))
    print(f"wrote {len(written)} files to {args.dir}: a CA and certificates for robot "
          f"{args.robot_id!r}, valid {args.days} days; the robot's names: {hosts}")  # fmt: skip
    d, tls = args.dir, "--connect tls/ROBOT:7448"
    for role, use in (
        ("robot", f"ohsn up robot --secure {d}"),
        ("workstation", f"ohsn up workstation --secure {d} {tls}"),
        ("operator", f"ohsn goal X Y --secure {d} {tls}"),
    ):
        print(f"  {role:<11}  copy ca.pem {role}.pem {role}.key  ->  {use}")
    print("  ca.key signs certificates: keep it off the robot and the workstation")
    return 0


def cmd_goal(args: argparse.Namespace) -> int:
    """The operator's goal: a client of the robot's router (with --secure: the operator's
    certificate, the only off-board identity the router accepts goals from)."""
    import time

    from ohsn_common import messages as m
    from ohsn_common import security
    from ohsn_common import topics as tp
    from ohsn_common.bus import Bus, zenoh_config
    from ohsn_common.launch.links import plan

    link = plan(False, True, None, {"connect": args.connect, "secure": args.secure, "port": 1})
    settings = None
    if args.secure:
        certs = security.CertDir(args.secure)
        settings = security.zenoh_settings(certs, "operator", args.robot_id, listener=False)
    bus = Bus("operator", args.robot_id, zenoh_config("workstation", [args.connect], [], settings))
    try:
        for i in range(args.count):  # a few times: a put before the route exists is lost
            bus.publish(tp.GOAL, m.GOAL, {"x": args.x, "y": args.y, "ttl_s": args.ttl})
            if i + 1 < args.count:
                time.sleep(1.0 / args.rate)
    finally:
        bus.close()
    print(f"sent goal ({args.x}, {args.y}) to robot {args.robot_id} {args.count} times via "
          f"{link.offboard}; it holds for {args.ttl:g} s")  # fmt: skip
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    import threading

    from ohsn_common.bus import Bus, zenoh_config
    from ohsn_common.recording import read_raw, replay

    topics = args.topics.split(",") if args.topics else None
    n_rows = len(read_raw(args.file, topics))  # a bad file fails here, with its reason
    conf = zenoh_config(args.zenoh, [args.connect] if args.connect else None)
    bus = Bus("replay", args.robot_id, conf)
    stop = threading.Event()
    try:
        print(
            f"replaying up to {n_rows} messages from {args.file} at {args.speed}x onto "
            f"ohsn/{args.robot_id}/..." + ("" if args.control else " (control topics left out)")
        )
        n = replay(args.file, bus, args.robot_id, topics, args.speed, stop, args.control)
    except KeyboardInterrupt:
        n = -1
    finally:
        bus.close()
    print(f"replayed {n if n >= 0 else 'part of the'} messages")
    return 0


def cmd_fuzz(args: argparse.Namespace) -> int:
    from ohsn_common import fuzz

    if args.connect and not args.robot_id:
        raise OhsnError("--connect needs --robot-id (the stack to attach to)")
    opts = {"count": args.count, "rate": args.rate, "seed": args.seed, "settle_s": args.settle,
            "connect": args.connect, "robot_id": args.robot_id,
            "services": args.services.split(",") if args.services else None}  # fmt: skip
    res = fuzz.run(opts)
    print(json.dumps(res, indent=2) if args.json else fuzz.format_report(res), flush=True)
    return 0 if res["ok"] else 1


def cmd_bench_inference(args: argparse.Namespace) -> int:
    from ohsn_common.bench import inference

    fn = inference.bench_coop if args.command == "bench-coop" else inference.bench_horizon
    res = fn(args.people, args.steps, args.seed)
    print_json(res) if args.json else print(res["text"])
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ohsn", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    b = sub.add_parser("bench", help="benchmark methods on scenarios (Table I)")
    b.add_argument("--methods", default="orca,sf", help="comma list, or 'all' for the Table I rows")
    add_scenarios_arg(b)
    b.add_argument("--episodes", type=_positive_int, default=250)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--workers", type=_positive_int, default=2)
    b.add_argument("--out", type=Path, default=paths.out("bench"))
    b.add_argument("--json", action="store_true", help="print results.json instead of the table")
    b.add_argument(
        "--docs", type=Path, help="also write results.md + figures here (default with 'all': docs/)"
    )
    b.set_defaults(func=cmd_bench)

    r = sub.add_parser("render", help="trajectory figure of one episode (PNG)")
    r.add_argument("--method", required=True)
    r.add_argument("--scenario", default="mid", help="a name, .toml or ETH/UCY .txt file")
    r.add_argument("--frame-period", type=_positive_float, metavar="S", help="for a .txt file")
    r.add_argument("--episode", type=int, default=0)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--out", type=Path, default=paths.out("episode.png"))
    r.set_defaults(func=cmd_render)

    s = sub.add_parser("bench-sim", help="simulator step time (ORCA + ray-cast sensing)")
    s.add_argument("--scenario", default="low")
    s.add_argument("--steps", type=_positive_int, default=5000)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_bench_sim)

    m = sub.add_parser("bench-mpc", help="MPC solve time per horizon; PIQP vs CasADi + IPOPT")
    m.add_argument("--horizons", default="1,2,3,4,5,6,7,8,9,10")
    m.add_argument("--states", type=_positive_int, default=600, help="states sampled from episodes")
    m.add_argument(
        "--ipopt-states", type=int, default=40, help="states also solved by IPOPT (0: skip)"
    )
    m.add_argument("--seed", type=int, default=0)
    m.add_argument(
        "--no-filter", action="store_true", help="every human gets CBF rows (stress test)"
    )
    m.add_argument("--figure", type=Path, default=paths.out("bench_mpc.png"))
    m.add_argument("--json", action="store_true")
    m.set_defaults(func=cmd_bench_mpc)

    w = sub.add_parser("sweep-horizon", help="success vs fixed MPC horizon (the paper's Fig. 1)")
    add_scenarios_arg(w)
    w.add_argument("--episodes", type=_positive_int, default=250)
    w.add_argument("--h-max", type=_positive_int, default=10)
    w.add_argument("--seed", type=int, default=0)
    w.add_argument("--workers", type=_positive_int, default=2)
    w.add_argument("--nocoop", action="store_true", help="sweep the -nocoop variant")
    w.add_argument("--docs", type=Path, help="also write DOCS/horizon_sweep.md + figure")
    w.add_argument("--out", type=Path, default=paths.out("sweep"))
    w.add_argument("--json", action="store_true")
    w.add_argument(
        "--ship", action="store_true", help="record the best single horizon for ours-fixed-h"
    )
    w.set_defaults(func=cmd_sweep_horizon)

    sm = sub.add_parser("sweep-mpc", help="success against Stage III settings (dev seeds)")
    sm.add_argument("--base", default="mpc-h8", help="the MPC method whose settings vary")
    sm.add_argument("--set", action="append", metavar="SECTION.NAME=V1,V2",
                    help="mpc.* or foresight.* number, values to try (repeatable)")  # fmt: skip
    add_scenarios_arg(sm)
    sm.add_argument("--episodes", type=_positive_int, default=40)
    sm.add_argument("--seed", type=int, default=4000)
    sm.add_argument("--workers", type=_positive_int, default=2)
    sm.add_argument("--out", type=Path, default=paths.out("sweep_mpc"))
    sm.add_argument("--json", action="store_true")
    sm.set_defaults(func=cmd_sweep_mpc)

    im = sub.add_parser("imports", help="the package import graph and its cycles (must be none)")
    im.set_defaults(func=cmd_imports)

    t = sub.add_parser("train", help="train a model and write its weights + model card")
    t.add_argument("what", choices=["coop", "horizon", "dsrnn", "gstrl", "predict"])
    t.add_argument("--budget-min", type=float, help="wall-clock budget in minutes (dsrnn, gstrl)")
    t.add_argument(
        "--finish",
        type=Path,
        metavar="RUN_DIR",
        help="horizon: redo the final checkpoint selection of a run",
    )
    t.add_argument(
        "--resume",
        type=Path,
        metavar="RUN_DIR",
        help="dsrnn, gstrl: continue an interrupted run from its last checkpoint",
    )
    t.add_argument("--steps", type=_positive_int, help="environment steps (horizon)")
    t.add_argument("--episodes", type=_positive_int, help="episodes per scenario (data)")
    t.add_argument("--epochs", type=_positive_int)
    t.add_argument("--seed", type=int, default=0, help="training seed")
    t.add_argument("--out", type=Path, help="weights path (default: the shipped weights)")
    t.set_defaults(func=cmd_train)

    e = sub.add_parser("eval", help="evaluate a trained model on fresh episodes")
    e.add_argument("what", choices=["coop", "predict"])
    e.add_argument("--seed", type=int, default=2000, help="episode seed (not the training seed)")
    e.add_argument("--episodes", type=_positive_int, default=100, help="per scenario")
    add_scenarios_arg(e, default="")
    e.add_argument("--predictors", help="predict: comma list (default cv,social,learned)")
    e.add_argument("--docs", type=Path, help="predict: also write DOCS/prediction.md + figure")
    e.add_argument("--detector", action="store_true",
                   help="coop: also score the model-based detector on the same windows")  # fmt: skip
    e.add_argument(
        "--test-share", type=float, default=0.2, help="predict: recorded scenes' held-out last part"
    )
    e.add_argument("--weights", type=Path)
    e.add_argument(
        "--figure", type=Path, help="coop: out/coop_reliability.png; predict: out/predict.png"
    )
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=cmd_eval)

    u = sub.add_parser(
        "up", help="start a deploy profile's services (local: the whole stack + simulator)"
    )
    u.add_argument("profile", help="local | robot | workstation | path/to/profile.toml")
    u.add_argument("--robot-id", default="robot1")
    u.add_argument("--port", type=int, default=7447, help="the local router's port")
    u.add_argument("--connect", help="Zenoh endpoint of a remote router (workstation -> robot)")
    u.add_argument("--clock", choices=["lockstep", "realtime"], help="override the profile's clock")
    u.add_argument("--episodes", type=_positive_int, default=3)
    u.add_argument("--forever", action="store_true", help="keep serving episodes until Ctrl-C")
    u.add_argument("--scenario")
    u.add_argument("--frame-period", type=_positive_float, metavar="S", help="for a .txt scenario")
    u.add_argument("--seed", type=int)
    u.add_argument("--first", type=int, help="index of the first episode")
    u.add_argument("--fixed-horizon", type=int, help="run the horizon service with a fixed horizon")
    u.add_argument(
        "--secure",
        type=Path,
        metavar="DIR",
        help="mTLS + ACL with the certificates of `ohsn certs init`",
    )
    u.add_argument(
        "--offboard-listen",
        metavar="ENDPOINT",
        help="with --secure: the router's mTLS endpoint (default: the profile's, tls/0.0.0.0:7448)",
    )
    u.set_defaults(func=cmd_up)

    c = sub.add_parser("certs", help="certificates for the authenticated off-board link")
    c.add_argument("action", choices=["init"])
    c.add_argument("dir", type=Path, help="where to write ca.pem, robot.pem, workstation.pem, ...")
    c.add_argument("--robot-id", required=True, help="the robot these certificates are for")
    c.add_argument(
        "--host",
        action="append",
        default=[],
        help="an address or DNS name the workstation dials the robot by (repeatable)",
    )
    c.add_argument("--days", type=_positive_int, default=825, help="validity")
    c.add_argument("--force", action="store_true", help="overwrite certificates in DIR")
    c.set_defaults(func=cmd_certs)

    g = sub.add_parser("goal", help="send a navigation goal as the operator")
    g.add_argument("x", type=float)
    g.add_argument("y", type=float)
    g.add_argument("--robot-id", default="robot1")
    g.add_argument(
        "--connect", default="tcp/127.0.0.1:7447", help="the robot's router (tls/ROBOT:7448)"
    )
    g.add_argument("--secure", type=Path, metavar="DIR", help="the operator's certificates")
    g.add_argument("--count", type=_positive_int, default=4, help="how many times to send it")
    g.add_argument("--rate", type=float, default=2.0, help="sends per second")
    g.add_argument(
        "--ttl",
        type=_goal_ttl,
        default=300.0,
        metavar="S",
        help="seconds the goal stays valid after it is sent (the robot stops when it expires; "
        "at most 600)",
    )
    g.set_defaults(func=cmd_goal)

    for name, what in (("bench-coop", "Stage I"), ("bench-horizon", "Stage II")):
        bi = sub.add_parser(name, help=f"{what} inference time per step (one thread)")
        bi.add_argument("--people", type=_positive_int, default=20)
        bi.add_argument("--steps", type=_positive_int, default=2000)
        bi.add_argument("--seed", type=int, default=0)
        bi.add_argument("--json", action="store_true")
        bi.set_defaults(func=cmd_bench_inference)

    bs = sub.add_parser(
        "bench-stack", help="tracks -> cmd_vel latency across the service processes"
    )
    bs.add_argument("--episodes", type=_positive_int, default=4)
    bs.add_argument("--scenario", default="high")
    bs.add_argument("--seed", type=int, default=0)
    bs.add_argument("--port", type=int, default=7457)
    bs.add_argument("--fixed-horizon", type=int, help="fixed horizon instead of the learned policy")
    bs.add_argument(
        "--clock",
        choices=["realtime", "lockstep"],
        default="realtime",
        help="lockstep: each command waits for the stage outputs of its own Tracks message",
    )
    bs.add_argument(
        "--secure",
        nargs="?",
        const="generate",
        metavar="DIR",
        help="inference as workstation clients over mTLS + ACL (no DIR: throwaway certificates)",
    )
    bs.add_argument(
        "--compare",
        type=_positive_int,
        metavar="N",
        help="N rounds alternating plain text and mTLS; prints both medians",
    )
    bs.add_argument("--json", action="store_true")
    bs.set_defaults(func=cmd_bench_stack)

    fz = sub.add_parser(
        "fuzz", help="hostile traffic on every subscribed key; crashes, counts, RSS, command rate"
    )
    fz.add_argument("--count", type=_positive_int, default=1000, help="hostile messages per key")
    fz.add_argument(
        "--rate", type=_positive_float, default=4000.0, help="messages per second, all keys"
    )
    fz.add_argument("--seed", type=int, default=0)
    fz.add_argument(
        "--settle", type=float, default=10.0, help="s of normal running before the flood"
    )
    fz.add_argument("--robot-id", help="attach to this robot id (with --connect) instead of "
                    "starting `ohsn up local --clock realtime`")  # fmt: skip
    fz.add_argument("--connect", help="Zenoh endpoint of the stack to attach to")
    fz.add_argument("--services", help="attach: the services expected (default: all six)")
    fz.add_argument("--json", action="store_true", help="the report as JSON on stdout")
    fz.set_defaults(func=cmd_fuzz)

    rp = sub.add_parser("replay", help="republish a recording's payloads onto Zenoh")
    rp.add_argument("file", type=Path)
    rp.add_argument("--speed", type=float, default=1.0)
    rp.add_argument("--topics", help="comma list, e.g. perception/tracks,state/odom (default: all)")
    rp.add_argument("--robot-id", default="robot1")
    rp.add_argument("--zenoh", default="local")
    rp.add_argument("--connect", help="Zenoh endpoint (default: the local router)")
    rp.add_argument(
        "--control",
        action="store_true",
        help="also republish control/cmd_vel, goal and mpc/plan (refused while an MPC is alive "
        "on the robot id; recorded goals have expired and move nothing)",
    )
    rp.set_defaults(func=cmd_replay)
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
