"""The `ohsn` command line (docs/design.md §5). Each subcommand imports its module lazily."""

# One module per command group (bench, train, eval, stack); each adds its commands' parsers,
# build_parser puts them together in the order of `ohsn --help`.

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from ohsn_common.cli import bench, stack, train, view
from ohsn_common.cli import eval as eval_
from ohsn_common.errors import OhsnError

if TYPE_CHECKING:
    from ohsn_common.cli.common import Subparsers


def cmd_imports(args: argparse.Namespace) -> int:
    from ohsn_common.import_graph import report

    root = Path(__file__).resolve().parents[2]
    text, clean = report(root)
    print(text, end="")
    return 0 if clean else 1


def add_imports(sub: Subparsers) -> None:
    im = sub.add_parser("imports", help="the package import graph and its cycles (must be none)")
    im.set_defaults(func=cmd_imports)


# The order of `ohsn --help`.
ADDERS: tuple[Callable[[Subparsers], None], ...] = (
    bench.add_bench,
    bench.add_render,
    bench.add_bench_sim,
    bench.add_bench_map,
    bench.add_bench_mpc,
    bench.add_sweep_horizon,
    bench.add_sweep_mpc,
    bench.add_reachable,
    add_imports,
    train.add_train,
    eval_.add_eval,
    stack.add_up,
    stack.add_certs,
    stack.add_goal,
    bench.add_bench_inference,
    bench.add_bench_cluster,
    stack.add_bench_stack,
    stack.add_fuzz,
    stack.add_replay,
    view.add_view,
)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ohsn", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in ADDERS:
        add(sub)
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
