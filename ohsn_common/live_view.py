"""`ohsn view`: a robot's topics, live, in a rerun viewer laid out like the recordings.

It subscribes to every key under ohsn/<robot-id>/ and feeds them through the recorder's own
path (recording.Recorder, same entities, same blueprint; recording_load.Pump, same bounded
inbox, control path first) into a rerun viewer on this machine: one it spawns, or one that
already runs (`--viewer URL`). `--rrd FILE` also writes what it saw. Over the network it is
a client of the robot's router with the `viewer` certificate (`--secure DIR`): the ACL lets
it receive every topic and publish nothing, so no new port opens on the robot. It declares
no liveliness token and sends no heartbeat: the robot's services never see it.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

from ohsn_common import topics as tp

DEFAULT_PORT = 9876  # rerun's own default viewer port
VIEWER_MEMORY = "25%"  # of this machine's memory: the viewer drops the oldest data beyond it
STATUS_EVERY_S = 5.0


def viewer_url(port: int) -> str:
    return f"rerun+http://127.0.0.1:{port}/proxy"


def _sinks(opts: dict[str, Any]) -> tuple:
    from ohsn_common.recording import _rr

    rr = _rr()
    if opts.get("no_viewer"):
        return ()
    url = opts.get("viewer")
    if not url:
        port = opts.get("port") or DEFAULT_PORT
        rr.spawn(port=port, connect=False, memory_limit=VIEWER_MEMORY)
        url = viewer_url(port)
    return (rr.GrpcSink(url),)


def _bus(opts: dict[str, Any]):
    from ohsn_common import security
    from ohsn_common.bus import Bus, zenoh_config

    settings = None
    if opts.get("secure"):
        certs = security.CertDir(Path(opts["secure"]))
        settings = security.zenoh_settings(certs, "viewer", opts["robot_id"], listener=False)
    conf = zenoh_config("workstation", [opts["connect"]], [], settings)
    return Bus("viewer", opts["robot_id"], conf)


def run(opts: dict[str, Any], stop=None) -> dict[str, int]:
    """View until Ctrl-C, SIGTERM, `stop` (an Event), `opts["seconds"]` or the viewer going
    away (its window closed, its host gone); the counts of what it saw. `--rrd` is a valid
    file in every one of these cases."""
    from ohsn_common.bus import Inbox
    from ohsn_common.recording import Recorder
    from ohsn_common.recording_load import INBOX_BYTES, Pump, priority

    rid = opts["robot_id"]
    bus = _bus(opts)
    rec = None
    try:
        rrd = Path(opts["rrd"]) if opts.get("rrd") else None
        rec = Recorder(rrd, rid, sinks=_sinks(opts))
        inbox = Inbox(4096, max_bytes=INBOX_BYTES, priority=priority(rid))
        bus.subscribe([tp.all_keys(rid)], inbox)
        pump = Pump(inbox, rec)
        return _loop(opts, pump, stop)
    except KeyboardInterrupt:
        return {}
    finally:
        if rec is not None:
            _close(rec, rrd)
        bus.close()


def _loop(opts: dict[str, Any], pump, stop) -> dict[str, int]:
    import signal
    import threading

    from ohsn_common.recording import FLUSH_S
    from ohsn_common.recording_load import SWITCH_INTERVAL_S

    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: stop.set())  # as every service: a clean stop
    seconds = opts.get("seconds")
    until = time.monotonic() + seconds if seconds else float("inf")
    next_note = time.monotonic() + STATUS_EVERY_S
    counts = lambda: dict(pump.counts) | {"dropped": pump.inbox.dropped}  # noqa: E731
    try:
        sys.setswitchinterval(SWITCH_INTERVAL_S)  # as the recorder: callbacks queue promptly
        while time.monotonic() < until and not stop.is_set():
            try:
                step = pump.step()
            except RuntimeError as exc:  # rerun's sink: only a lost viewer raises here
                _note(pump)
                print(f"[ohsn view] the viewer went away ({str(exc).splitlines()[0][:120]}): "
                      "stopping", file=sys.stderr, flush=True)  # fmt: skip
                return counts() | {"viewer_gone": 1}
            time.sleep(pump.pause_s(step, FLUSH_S))
            if time.monotonic() >= next_note:
                next_note = time.monotonic() + STATUS_EVERY_S
                _note(pump)
    except KeyboardInterrupt:
        pass
    return counts()


def _close(rec, rrd: Path | None) -> None:
    """Close the stream; a viewer that is gone must not keep `--rrd` from being finished."""
    try:
        rec.close()
    except RuntimeError:  # the viewer's sink failed again: the file's sink is closed all the same
        rec.rec.disconnect()


def _note(pump) -> None:
    c = pump.counts
    state = "behind: drawing less" if pump.degraded else "live"
    print(f"[ohsn view] {c['recorded']} messages shown ({state}); rejected {c['rejected']}, "
          f"dropped {pump.inbox.dropped}", file=sys.stderr, flush=True)  # fmt: skip
