"""Rerun recordings of the bus: typed views for people and a bit-exact copy of every payload.

Layout of a recording (`recordings/<run>.rrd`):
  raw/<topic>               every message's key and exact bytes (what `ohsn replay` republishes)
  world/people              tracked people, coloured by P(cooperative) (green yields, red does not)
  world/truth/people        simulator truth (cooperation flags), when the simulator runs
  world/robot, world/goal   robot pose and heading, navigation goal
  world/mpc/plan            the MPC's planned path
  plots/horizon, plots/solve_ms, plots/latency_ms   Stage II horizon, MPC solve time
  log/mpc_mode, log/episodes, log/health           mode changes, episode outcomes, service states
Timelines: `wall_time` (arrival, ns) and `sim_time` (the messages' own t, s).

Crash safety: data reaches the file every 0.25 s, and a marker file
`<run>.rrd.open` exists while a recording is being written. A recording
whose marker survives (the recorder was killed) is repaired on the next start
by keeping every complete chunk (`rerun rrd filter`), so a crash loses at
most the last fraction of a second.
"""

from __future__ import annotations

import logging
import shutil
import subprocess
import sys
import time
import uuid
from collections.abc import Iterable
from datetime import timedelta
from pathlib import Path

import numpy as np

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.errors import OhsnError

PERCEPTION_TOPICS = (
    tp.ODOM.topic,
    tp.TRACKS.topic,
    tp.GOAL.topic,
    tp.TRUTH.topic,
    tp.EPISODE.topic,
)
FLUSH_S = 0.25
log = logging.getLogger("recording")


def rerun_cli() -> str:
    exe = Path(sys.executable).with_name("rerun")
    return str(exe) if exe.exists() else (shutil.which("rerun") or "rerun")


def _rr():
    import rerun as rr  # heavy import; only recorders and readers pay for it

    return rr


def _coop_colour(p: np.ndarray) -> np.ndarray:
    p = np.clip(p, 0.0, 1.0)[:, None]
    red, green = np.array([214, 39, 40]), np.array([44, 160, 44])
    return (red * (1 - p) + green * p).astype(np.uint8)


class Recorder:
    """Writes one recording; `log()` takes a bus payload as it arrived."""

    def __init__(self, path: Path, robot_id: str, application_id: str = "ohsn") -> None:
        rr = _rr()
        import pyarrow as pa

        self._pa = pa
        self.path = path
        self.robot_id = robot_id
        path.parent.mkdir(parents=True, exist_ok=True)
        self.marker = path.with_name(path.name + ".open")
        self.marker.write_text(str(time.time_ns()))
        batcher = rr.ChunkBatcherConfig(flush_tick=timedelta(seconds=FLUSH_S))
        self.rec = rr.RecordingStream(
            application_id, recording_id=str(uuid.uuid4()), batcher_config=batcher
        )
        self.rec.set_sinks(rr.FileSink(str(path)))
        self._key_desc = rr.ComponentDescriptor("RawMessage:key", archetype="RawMessage")
        self._data_desc = rr.ComponentDescriptor("RawMessage:data", archetype="RawMessage")
        self._coop: dict[int, float] = {}
        self._mode = ""
        self._health: dict[str, str] = {}
        self.count = 0
        self.rejected = 0

    def log(self, key: str, payload: bytes, wall_ns: int) -> None:
        rr, pa = _rr(), self._pa
        rec = self.rec
        rec.set_time("wall_time", timestamp=np.datetime64(wall_ns, "ns"))
        topic = tp.topic_of(self.robot_id, key)
        name = key.split("/", 2)[2] if key.count("/") >= 2 else key
        rec.log(
            f"raw/{name}",
            [rr.AnyBatchValue(self._key_desc, pa.array([key], type=pa.utf8())),
             rr.AnyBatchValue(self._data_desc, pa.array([payload], type=pa.binary()))],
        )  # fmt: skip
        self.count += 1
        if topic is None:
            return
        try:
            msg = m.decode(payload, topic.schema)
        except m.DecodeError:
            self.rejected += 1  # kept raw, not drawn
            return
        if "t" in msg.body:
            rec.set_time("sim_time", duration=float(msg["t"]))
        self._typed(topic, msg)

    def _typed(self, topic: tp.Topic, msg: m.Message) -> None:
        rr, rec = _rr(), self.rec
        if topic is tp.TRACKS:
            p = np.array([self._coop.get(int(i), 0.5) for i in msg["ids"]])
            rec.log("world/people", rr.Points2D(msg["pos"], radii=0.3, colors=_coop_colour(p),
                                                labels=[f"{int(i)}: {q:.2f}" for i, q in zip(msg["ids"], p)]))  # fmt: skip
        elif topic is tp.COOP:
            self._coop = dict(zip(msg["ids"].tolist(), msg["p"].tolist()))
        elif topic is tp.TRUTH:
            present = msg["present"]
            colours = np.where(
                msg["cooperative"][present, None], [[44, 160, 44, 90]], [[214, 39, 40, 90]]
            )
            rec.log(
                "world/truth/people",
                rr.Points2D(msg["pos"][present], radii=0.3, colors=colours.astype(np.uint8)),
            )
        elif topic is tp.ODOM:
            x, y, th = msg["x"], msg["y"], msg["theta"]
            rec.log("world/robot", rr.Points2D([[x, y]], radii=0.3, colors=[[31, 119, 180]]))
            rec.log(
                "world/robot/heading",
                rr.Arrows2D(origins=[[x, y]], vectors=[[0.6 * np.cos(th), 0.6 * np.sin(th)]]),
            )
        elif topic is tp.GOAL:
            rec.log(
                "world/goal", rr.Points2D([[msg["x"], msg["y"]]], radii=0.2, colors=[[255, 200, 0]])
            )
        elif topic is tp.PLAN:
            rec.log(
                "world/mpc/plan", rr.LineStrips2D([msg["plan"][:, :2]], colors=[[255, 127, 14]])
            )
            rec.log("plots/solve_ms", rr.Scalars(msg["solve_ms"]))
            if msg["mode"] != self._mode:
                self._mode = msg["mode"]
                rec.log("log/mpc_mode", rr.TextLog(f"MPC mode: {msg['mode']}"))
        elif topic is tp.HORIZON:
            rec.log("plots/horizon", rr.Scalars(float(msg["h"])))
        elif topic is tp.EPISODE:
            text = f"{msg['event']} {msg['scenario']} #{msg['index']} {msg['outcome']} {msg['metrics']}"
            rec.log("log/episodes", rr.TextLog(text))
        elif topic is tp.HEALTH and self._health.get(msg["service"]) != msg["state"]:
            self._health[msg["service"]] = msg["state"]
            rec.log("log/health", rr.TextLog(f"{msg['service']}: {msg['state']}"))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
        self.marker.unlink(missing_ok=True)


def repair_unfinished(directory: Path) -> list[Path]:
    """Repair recordings whose writer died (their `.open` marker remains); returns them."""
    repaired = []
    for marker in sorted(directory.glob("*.rrd.open")):
        rrd = marker.with_name(marker.name[: -len(".open")])
        if rrd.exists():
            fixed = rrd.with_name(rrd.stem + ".repairing.rrd")
            proc = subprocess.run([rerun_cli(), "rrd", "filter", str(rrd), "-o", str(fixed)],
                                  capture_output=True, text=True, timeout=120)  # fmt: skip
            if proc.returncode == 0 and fixed.exists():
                fixed.replace(rrd)
                repaired.append(rrd)
                log.warning("repaired %s (its recorder did not close it)", rrd)
            else:
                fixed.unlink(missing_ok=True)
                log.error("could not repair %s: %s", rrd, proc.stderr.strip()[:200])
                continue
        marker.unlink()
    return repaired


def read_raw(path: Path, topics: Iterable[str] | None = None) -> list[tuple[int, str, bytes]]:
    """Every recorded payload as (wall_ns, key, bytes), in the order it was recorded."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    if not path.exists():
        raise OhsnError(f"{path}: no such recording")
    wanted = None if topics is None else set(topics)
    rows = []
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
    rows.sort(key=lambda r: r[0])
    return [(w, k, d) for _, w, k, d in rows]


def replay(path: Path, bus, robot_id: str, topics: list[str] | None, speed: float, stop) -> int:
    """Republish recorded payloads in recorded order and timing (scaled by `speed`)."""
    if speed <= 0:
        raise OhsnError("--speed must be positive")
    rows = read_raw(path, topics)
    if not rows:
        return 0
    t0_rec = rows[0][0]
    t0 = time.monotonic()
    for n, (wall_ns, key, payload) in enumerate(rows):
        due = t0 + (wall_ns - t0_rec) / 1e9 / speed
        while (delay := due - time.monotonic()) > 0:
            if stop.wait(min(delay, 0.1)):
                return n
        # Re-key onto this robot id: the topic part of the key is kept as recorded.
        rest = key.split("/", 2)[2] if key.startswith("ohsn/") else key
        bus.put_raw(tp.key(robot_id, rest), payload)
    return len(rows)
