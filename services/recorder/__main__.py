"""The recorder: every message under ohsn/<robot-id>/** into a rerun recording."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ohsn_common import topics as tp
from ohsn_common.recording import Recorder, repair_unfinished
from services.common import Runtime, add_common_args, run_main

NAME = "recorder"


def main(args: argparse.Namespace) -> int:
    out = args.out or Path("recordings") / f"{time.strftime('%Y%m%d-%H%M%S')}-{args.robot_id}.rrd"
    for fixed in repair_unfinished(out.parent if out.parent.exists() else Path(".")):
        print(f"{NAME}: repaired {fixed}")
    rt = Runtime(NAME, args, inbox_depth=4096)
    recorder = Recorder(out, args.robot_id)
    rt.bus.subscribe([tp.all_keys(args.robot_id)], rt.inbox)
    rt.state = "running"
    rt.bus.announce()
    rt.log.info("recording to %s", out)
    try:
        while not rt.stop.is_set():
            rt.inbox.wait(0.1)
            for r in rt.inbox.pop_all():
                recorder.log(r.key, r.payload, r.wall_ns)
            rt.counters["recorded"] = recorder.count
            rt.counters["undecodable"] = recorder.rejected
            rt.beat()
        for r in rt.inbox.pop_all():  # what arrived while stopping
            recorder.log(r.key, r.payload, r.wall_ns)
    finally:
        recorder.close()
        rt.log.info("wrote %d messages to %s", recorder.count, out)
        rt.close()
    return 0


def parser() -> argparse.ArgumentParser:
    p = add_common_args(
        argparse.ArgumentParser(prog="python -m services.recorder", description=__doc__)
    )
    p.add_argument(
        "--out", type=Path, help="the .rrd file (default: recordings/<time>-<robot-id>.rrd)"
    )
    return p


if __name__ == "__main__":
    run_main(NAME, parser(), main)
