"""Reading a recording back: every raw payload in arrival order (`read_raw`), and
republishing it at the recorded pace (`replay`, the one replay path: `ohsn replay`).

Control topics (`control/cmd_vel`, `goal`, `mpc/plan`) drive a robot: they are left out
unless asked for, and never sent while an MPC is alive on the robot id.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from ohsn_common import topics as tp
from ohsn_common.errors import OhsnError

CONTROL_NAMES = {t.topic for t in tp.CONTROL}


def read_raw(path: Path, topics: Iterable[str] | None = None) -> list[tuple[int, str, bytes]]:
    """Every recorded payload as (wall_ns, key, bytes), in the order it was recorded."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    if not path.exists():
        raise OhsnError(f"{path}: no such recording")
    wanted = None if topics is None else set(topics)
    rows: list[tuple[Any, int, str, bytes]] = []
    try:
        for chunk in RrdReader(str(path)).stream():
            entity = chunk.entity_path
            if not entity.startswith("/raw/"):
                continue
            if wanted is not None and entity[len("/raw/") :] not in wanted:
                continue
            rb = chunk.to_record_batch()
            ids = rb.column("rerun.controls.RowId").to_pylist()
            wall = rb.column("wall_time").cast(pa.int64()).to_pylist()
            keys = rb.column("RawMessage:key").flatten().to_pylist()
            data = rb.column("RawMessage:data").flatten().to_pylist()
            rows.extend(zip(ids, wall, keys, data))
    except RuntimeError as exc:
        raise OhsnError(f"{path}: unreadable recording ({str(exc)[:160]}); if it was cut by a crash, "
                        f"repair it with `rerun rrd filter {path} -o fixed.rrd`") from None  # fmt: skip
    rows.sort(key=lambda r: (r[1], r[0]))  # arrival time; rows of one batch keep their order
    return [(w, k, d) for _, w, k, d in rows]


def replay(
    path: Path,
    bus,
    robot_id: str,
    topics: list[str] | None,
    speed: float,
    stop,
    control: bool = False,
) -> int:
    """Republish recorded payloads in recorded order and timing (scaled by `speed`).

    Control topics (cmd_vel, goal, mpc/plan: what moves a robot) are left out unless `control`,
    and even then refused while an MPC is alive on `robot_id` (checked before and during).
    """
    if speed <= 0:
        raise OhsnError("--speed must be positive")
    asked = sorted(CONTROL_NAMES & set(topics or ()))
    if asked and not control:
        raise OhsnError(f"{', '.join(asked)}: control topics are replayed only when asked "
                        "(`ohsn replay --control`)")  # fmt: skip
    rows = read_raw(path, topics)
    if not control:
        rows = [r for r in rows if _topic_name(r[1]) not in CONTROL_NAMES]
    has_control = any(_topic_name(k) in CONTROL_NAMES for _, k, _ in rows)
    mpc_alive = {"mpc": bool(has_control and bus.is_alive("mpc"))}
    if mpc_alive["mpc"]:
        raise OhsnError(f"an MPC is alive on robot id {robot_id!r}: refusing to replay control "
                        "topics onto it (stop it, or replay without --control)")  # fmt: skip
    if has_control:
        bus.watch_alive(["mpc"], lambda svc, up: mpc_alive.__setitem__(svc, up))
    if not rows:
        return 0
    t0_rec = rows[0][0]
    t0 = time.monotonic()
    for n, (wall_ns, key, payload) in enumerate(rows):
        due = t0 + (wall_ns - t0_rec) / 1e9 / speed
        while (delay := due - time.monotonic()) > 0:
            if stop.wait(min(delay, 0.1)):
                return n
        rest = _topic_name(key)
        if rest in CONTROL_NAMES and mpc_alive["mpc"]:
            raise OhsnError(f"an MPC came up on robot id {robot_id!r}: stopped replaying control "
                            f"topics after {n} messages")  # fmt: skip
        # Re-key onto this robot id: the topic part of the key is kept as recorded.
        bus.put_raw(tp.key(robot_id, rest), payload)
    return len(rows)


def _topic_name(key: str) -> str:
    """ohsn/<id>/<topic> -> <topic> (a foreign key is kept whole)."""
    return key.split("/", 2)[2] if key.startswith("ohsn/") and key.count("/") >= 2 else key
