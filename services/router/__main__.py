"""A Zenoh router that the services of a host meet at (peers then link directly)."""

from __future__ import annotations

import argparse

from services.common import Runtime, add_common_args, run_main

NAME = "router"


def main(args: argparse.Namespace) -> int:
    rt = Runtime(NAME, args)
    rt.state = "running"
    rt.bus.announce()
    # The session is open, so every listener is bound: `ohsn up` waits for this very line
    # (ohsn_common/launch/links.py, wait_router) before it starts the services that connect to us.
    rt.log.info("listening on %s", args.listen or "the config's endpoints")
    while not rt.stop.wait(0.5):
        rt.beat()
    rt.close()
    return 0


def parser() -> argparse.ArgumentParser:
    p = add_common_args(
        argparse.ArgumentParser(prog="python -m services.router", description=__doc__)
    )
    p.set_defaults(zenoh="router")
    return p


if __name__ == "__main__":
    run_main(NAME, parser(), main)
