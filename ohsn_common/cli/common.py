"""What the command groups share: JSON output, stderr notes, argument types, --scenarios."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ohsn_common.sim.config import Scenario


def finite_json(obj: Any) -> Any:
    """JSON that every parser reads: NaN and infinities (not JSON) become null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): finite_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_json(v) for v in obj]
    return obj


def print_json(obj: Any) -> None:
    print(json.dumps(finite_json(obj), indent=2, allow_nan=False))


def note(text: str) -> None:
    """Messages about the run go to stderr: stdout carries results (pure JSON with --json)."""
    print(text, file=sys.stderr, flush=True)


def positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
    return v


def scenarios_of(args: argparse.Namespace) -> list[Scenario]:
    """Every command's --scenarios: names, sets, .toml and .txt files (+ --frame-period)."""
    from ohsn_common.sim.scenarios import load_scenarios

    return load_scenarios(args.scenarios, getattr(args, "frame_period", None))


def add_scenarios_arg(p: argparse.ArgumentParser, default: str = "low,mid,high") -> None:
    p.add_argument(
        "--scenarios",
        default=default,
        help="comma list: low, mid, high, the set realcrowds, .toml scenarios, ETH/UCY .txt files",
    )
    p.add_argument(
        "--frame-period",
        type=positive_float,
        metavar="S",
        help="seconds per frame id of the .txt files given (default 0.04; ETH biwi_eth: 1/15)",
    )


def add_runner_args(p: argparse.ArgumentParser) -> None:
    """Where a batch command's episodes run (ohsn_common/cluster)."""
    p.add_argument("--workers", type=positive_int, default=2,
                   help="processes on this host (1: in this process); ignored with --cluster")  # fmt: skip
    p.add_argument("--cluster", metavar="ADDRESS",
                   help="run the episodes on Ray: local (start one here), auto (join the one "
                        "`ray start` runs), ray://HOST:10001; needs pip install 'ohsn[cluster]'")  # fmt: skip


def runner_of(args: argparse.Namespace):
    from ohsn_common.cluster import Runner

    return Runner(workers=args.workers, cluster=args.cluster or None)


if TYPE_CHECKING:
    Subparsers = argparse._SubParsersAction[argparse.ArgumentParser]
