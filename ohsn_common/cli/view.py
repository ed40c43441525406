"""`ohsn view`: watch a robot live in a rerun viewer (ohsn_common/live_view.py)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING

from ohsn_common.cli.common import note, positive_float, positive_int

if TYPE_CHECKING:
    from ohsn_common.cli.common import Subparsers


def cmd_view(args: argparse.Namespace) -> int:
    from ohsn_common import live_view

    opts = {"robot_id": args.robot_id, "connect": args.connect, "secure": args.secure,
            "rrd": args.rrd, "viewer": args.viewer, "port": args.port,
            "no_viewer": args.no_viewer, "seconds": args.seconds}  # fmt: skip
    where = "no viewer" if args.no_viewer else (args.viewer or f"a viewer on port {args.port}")
    note(f"[ohsn view] robot {args.robot_id} via {args.connect} -> {where}"
         + (f" and {args.rrd}" if args.rrd else "") + " (Ctrl-C stops)")  # fmt: skip
    counts = live_view.run(opts)
    print(json.dumps(counts))
    return 0


def add_view(sub: Subparsers) -> None:
    v = sub.add_parser("view", help="watch a robot live in a rerun viewer (as the recordings)")
    v.add_argument("--robot-id", default="robot1")
    v.add_argument("--connect", default="tcp/127.0.0.1:7447",
                   help="the robot's router (from a workstation: tls/ROBOT:7448 with --secure)")  # fmt: skip
    v.add_argument("--secure", type=Path, metavar="DIR", help="the viewer's certificates "
                   "(`ohsn certs init`): receives every topic, may publish nothing")  # fmt: skip
    v.add_argument("--rrd", type=Path, metavar="FILE", help="also write what it saw to FILE")
    v.add_argument("--viewer", metavar="URL", help="stream to this running viewer instead of "
                   "spawning one, e.g. rerun+http://127.0.0.1:9876/proxy")  # fmt: skip
    v.add_argument("--port", type=positive_int, default=9876, help="port of the spawned viewer")
    v.add_argument("--no-viewer", action="store_true", help="no viewer (with --rrd: a recorder)")
    v.add_argument("--seconds", type=positive_float, help="stop after this long")
    v.set_defaults(func=cmd_view)
