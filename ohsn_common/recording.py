"""Rerun recordings of the bus: typed views for people and a bit-exact copy of every payload.

Layout of a recording (`recordings/<run>.rrd`):
  raw/<topic>               every message's key and exact bytes (what `ohsn replay` republishes)
  world/people              tracked people, coloured by P(cooperative) (green yields, red does not)
  world/truth/people        simulator truth (cooperation flags), when the simulator runs
  world/robot, world/goal   robot pose, heading and sensing range (world/robot/sensing), goal
  world/mpc/plan            the MPC's planned path
  world/map/walls           the walls of the latest Map window (drawn when it changes, not on re-sends)
  plots/horizon, plots/solve_ms, plots/speed   Stage II horizon, MPC solve time, robot speed (odometry)
  log/mpc_mode, log/episodes, log/health           mode changes, episode outcomes, service states
Timelines: `wall_time` (arrival, ns) and `sim_time` (the messages' own t, s; a simulated
episode restarts t at 0, so each episode is put after the one before: `Recorder._sim_time`).
Each segment starts with the blueprint of `recording_view.py`: a viewer opens it laid out.

Segments: a recorder never truncates a file. Given `<run>.rrd` that already
exists (a restarted recorder of the same run), it writes the next free segment
`<run>.1.rrd`, ... (`next_segment`); it moves on to the next segment every 10 minutes,
200 000 messages or 8 MB of rerun's index (`SegmentedRecorder`); `segments()` lists them.

Crash safety: data reaches the file every 0.25 s, and a marker file
`<segment>.rrd.open` exists while a segment is being written. A segment
whose marker survives (its recorder was killed) is repaired when the next
recorder starts, after that one already records, by keeping every complete
chunk (`rerun rrd filter`): a crash loses at most the last second.

What is kept raw: every payload that decodes, and undecodable ones up to
UNDECODABLE_KEEP bytes (evidence of what was sent); larger garbage is only
counted. A peer that invents keys gets at most MAX_ENTITIES raw entities; the
rest share `raw/_other` (the key of each row is still recorded).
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
from ohsn_common import recording_view
from ohsn_common import topics as tp

FLUSH_S = 0.25
FLUSH_BYTES = 1 << 20  # rerun's batcher cuts a chunk at this size (its default: 2 MiB)
FLUSH_WAIT_S = 30.0  # a blocking flush longer than this raises (a stuck disk)
SEGMENT_S = 600.0  # a new segment every 10 minutes ...
SEGMENT_ROWS = 200_000  # ... or every 200 000 messages ...
# ... or rerun's index of the file (in memory until it closes) reaches this, by costs measured
# with rerun-sdk 0.46 (a typed row ~2.6 KiB, a raw chunk ~450 B, a raw row ~64 B)
SEGMENT_INDEX_BYTES = 8 << 20
VIEW_ROW_BYTES, RAW_CHUNK_BYTES, RAW_ROW_BYTES = 2600, 450, 64
UNDECODABLE_KEEP = 4096  # bytes: undecodable payloads up to this size are kept raw
MAX_ENTITIES = 64  # distinct raw/<topic> entities; further keys share raw/_other
# s: sim_time stays inside int64 nanoseconds (a robot's t is Unix time, ~1.8e9 s)
SIM_TIME_MAX_S = 8e9
MAX_SERVICES = 64  # services whose health states are drawn
VIEW_MAX_HZ = 20.0  # behind: drawings per topic and second of arrival time, at most
VIEW_MIN_NS = int(1e9 / VIEW_MAX_HZ)
ROBOT_RGB = [31, 119, 180]  # the robot and its sensing range share one colour
WALL_RGB = [200, 200, 200]
WALL_RADIUS_M = 0.05  # drawn half-width of a wall line
log = logging.getLogger("recording")
# Topics drawn once per message (the others only keep state or log a rare change), and so
# thinned when the recorder is behind. Not the map: a window is drawn once (its re-sends are
# not redrawn), and thinning skipped an episode's first window (walls a second late).
DRAWN = (tp.TRACKS, tp.TRUTH, tp.ODOM, tp.GOAL, tp.PLAN, tp.HORIZON)


def next_segment(path: Path) -> Path:
    """`path` if it is free, else the first free `<stem>.<i>.rrd`: never an existing file."""
    if not path.exists() and not path.with_name(path.name + ".open").exists():
        return path
    i = 1
    while (p := path.with_name(f"{path.stem}.{i}{path.suffix}")).exists() or p.with_name(
        p.name + ".open"
    ).exists():
        i += 1
    return p


def segments(path: Path) -> list[Path]:
    """The files of a run recorded at `path`, in the order they were written."""
    found = [(0, path)] if path.exists() else []
    for p in path.parent.glob(f"{path.stem}.*{path.suffix}"):
        idx = p.name[len(path.stem) + 1 : -len(path.suffix)]
        if idx.isdigit():
            found.append((int(idx), p))
    return [p for _, p in sorted(found)]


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

    def __init__(
        self, path: Path | None, robot_id: str, application_id: str = "ohsn", sinks: tuple = ()
    ) -> None:
        """`path`: the .rrd file (None: none); `sinks`: more rerun sinks (`ohsn view`'s viewer)."""
        rr = _rr()
        import pyarrow as pa

        self._pa = pa
        self.path = path
        self.robot_id = robot_id
        self.marker: Path | None = None
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.marker = path.with_name(path.name + ".open")
            self.marker.write_text(str(time.time_ns()))
        # flush_num_bytes: the typed entities' rows are cut into chunks of at most this much
        batcher = rr.ChunkBatcherConfig(
            flush_tick=timedelta(seconds=FLUSH_S), flush_num_bytes=FLUSH_BYTES
        )
        self.rec = rr.RecordingStream(
            application_id, recording_id=str(uuid.uuid4()), batcher_config=batcher
        )
        self.rec.set_sinks(*sinks, *([rr.FileSink(str(path))] if path is not None else []))
        recording_view.send(self.rec)  # every segment opens laid out, not just the first
        self._key_desc = rr.ComponentDescriptor("RawMessage:key", archetype="RawMessage")
        self._data_desc = rr.ComponentDescriptor("RawMessage:data", archetype="RawMessage")
        self._coop: dict[int, float] = {}
        self._mode = ""
        self._map: tuple | None = None  # the Map window drawn last (a re-send is not redrawn)
        self._walls_this_episode = False  # drawn at the episode's start (`_walls`)
        self._health: dict[str, str] = {}
        self._t0 = self._t_end = 0.0  # sim_time: the current episode's start, the latest time
        self._entities: set[str] = set()
        self.count = 0
        self._views = _RowCounter(self.rec)
        self._raw_chunks = 0
        self.view_errors = 0  # messages recorded raw whose viewer entities could not be logged
        self.views_skipped = 0  # drawings left out while behind (VIEW_MAX_HZ)
        self._drawn: dict[str, int] = {}  # topic -> wall_ns of its latest drawing

    def log(self, key: str, payload: bytes, wall_ns: int) -> tuple[int, int, int]:
        return self.log_many([(key, payload, wall_ns)])

    def log_many(
        self, items: Iterable[tuple[str, bytes, int]], behind: bool = False
    ) -> tuple[int, int, int]:
        """Record bus messages as they arrived (key, payload, arrival wall clock ns); returns
        (recorded, undecodable, not recorded). The raw rows go in one column batch per
        entity: ~10x cheaper than a log call each, so a flood does not outrun the recorder.
        Each payload is decoded first: one that does not decode never reaches a viewer
        entity. `behind` (an overloaded recorder): undecodable payloads are not kept raw, and
        the drawn entities of a topic at most VIEW_MAX_HZ (a drawing costs ~1 ms, 10x the raw
        row: a flood of well-formed messages would otherwise outrun the recorder)."""
        limit = -1 if behind else UNDECODABLE_KEEP
        raw: dict[str, list[tuple[str, bytes, int]]] = {}
        bad = dropped = 0
        for key, payload, wall_ns in items:
            topic = tp.topic_of(self.robot_id, key)
            msg = None
            if topic is not None:
                try:
                    msg = m.decode(payload, topic.schema)
                except m.DecodeError:
                    bad += 1
            if msg is None and len(payload) > limit:
                dropped += 1
                continue
            raw.setdefault(self._entity(key), []).append((key, payload, wall_ns))
            if msg is not None and topic is not None:
                try:
                    self._view(topic, msg, wall_ns, behind)
                except Exception:  # the viewer's entities are a convenience; the raw row above
                    self.view_errors += 1  # is the record, and it must not be lost with them
        rr, pa = _rr(), self._pa
        for entity, rows in raw.items():
            keys, payloads, walls = zip(*rows)
            self.rec.send_columns(
                entity,
                indexes=[rr.TimeColumn("wall_time", timestamp=np.array(walls, "datetime64[ns]"))],
                columns=[rr.AnyBatchValue.column(self._key_desc, pa.array(keys, pa.utf8())),
                         rr.AnyBatchValue.column(self._data_desc, pa.array(payloads, pa.binary()))],
            )  # fmt: skip
        n = sum(len(r) for r in raw.values())
        self.count += n
        self._raw_chunks += len(raw)
        return n, bad, dropped

    def _view(self, topic: tp.Topic, msg: m.Message, wall_ns: int, behind: bool = False) -> None:
        """The typed entities the blueprint shows, on both timelines."""
        if topic in DRAWN:
            if behind and wall_ns - self._drawn.get(topic.topic, -(1 << 62)) < VIEW_MIN_NS:
                self.views_skipped += 1
                return
            self._drawn[topic.topic] = wall_ns
        self.rec.set_time("wall_time", timestamp=np.datetime64(wall_ns, "ns"))
        if "t" in msg.body:
            self.rec.set_time("sim_time", duration=self._sim_time(topic, msg))
        self._typed(topic, msg)

    def _sim_time(self, topic: tp.Topic, msg: m.Message) -> float:
        """The run's simulated time, s: a simulated episode restarts t at 0, so each one is put
        after the one before (overlapping on one timeline, episodes would zigzag through the
        plots and mix in the world view). Without episode events (a robot) it is t itself."""
        if topic is tp.EPISODE and msg["event"] == "start":
            self._t0 = self._t_end
            self._walls_this_episode = False
        elif topic is tp.EPISODE and msg["event"] == "done":
            return self._t_end  # sent after the last episode, with t = 0
        # t <= T_MAX_S, but a peer may send any number of episode starts: stay within what
        # the timeline can hold (int64 nanoseconds).
        now = min(self._t0 + float(msg["t"]), SIM_TIME_MAX_S)
        self._t_end = max(self._t_end, now)
        return now

    def _entity(self, key: str) -> str:
        name = key.split("/", 2)[2] if key.count("/") >= 2 else key
        if name not in self._entities:
            if len(self._entities) >= MAX_ENTITIES:
                return "raw/_other"
            self._entities.add(name)
        return f"raw/{name}"

    def _typed(self, topic: tp.Topic, msg: m.Message) -> None:
        rr, rec = _rr(), self._views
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
            rec.log("world/robot", rr.Points2D([[x, y]], radii=0.3, colors=ROBOT_RGB))
            rec.log("world/robot/heading", rr.Arrows2D(origins=[[x, y]], colors=[[230, 230, 230]],
                                                       vectors=[[0.6 * np.cos(th), 0.6 * np.sin(th)]]))  # fmt: skip
            rec.log("world/robot/sensing", rr.LineStrips2D([recording_view.sensing_circle(x, y)], colors=[[*ROBOT_RGB, 110]]))  # fmt: skip
            rec.log("plots/speed", rr.Scalars(float(msg["v"])))
        elif topic is tp.GOAL:
            rec.log(
                "world/goal", rr.Points2D([[msg["x"], msg["y"]]], radii=0.2, colors=[[255, 200, 0]])
            )
        elif topic is tp.PLAN:
            rec.log(
                "world/mpc/plan",
                rr.LineStrips2D([msg["plan"][:, :2]], radii=0.06, colors=[[255, 127, 14]]),
            )
            rec.log("plots/solve_ms", rr.Scalars(msg["solve_ms"]))
            if msg["mode"] != self._mode:
                self._mode = msg["mode"]
                rec.log("log/mpc_mode", rr.TextLog(f"MPC mode: {msg['mode']}"))
        elif topic is tp.HORIZON:
            rec.log("plots/horizon", rr.Scalars(float(msg["h"])))
        elif topic is tp.MAP:
            self._walls(msg)
        elif topic is tp.EPISODE:
            text = f"{msg['event']} {msg['scenario']} #{msg['index']} {msg['outcome']} {msg['metrics']}"
            rec.log("log/episodes", rr.TextLog(text))
        elif topic is tp.HEALTH and self._health.get(msg["service"]) != msg["state"]:
            if msg["service"] not in self._health and len(self._health) >= MAX_SERVICES:
                return
            self._health[msg["service"]] = msg["state"]
            rec.log("log/health", rr.TextLog(f"{msg['service']}: {msg['state']}"))

    def _walls(self, msg: m.Message) -> None:
        """The walls, on both timelines (not rerun-static: random rooms change them every
        episode, and scrubbing back must show the walls of that episode). A window is drawn
        once: its re-sends (once a second) add no rows."""
        segs = msg["segments"]  # compared by content: the id is only the sender's word
        window = (
            msg["map_id"],
            msg["cx"],
            msg["cy"],
            msg["radius"],
            msg["complete"],
            segs.tobytes(),
        )
        if window == self._map:
            return
        self._map = window
        if not self._walls_this_episode:
            # Walls stand from the episode's start: its first window is drawn there, even when
            # it came late (the recorder joins after the simulator's first window, which goes
            # out before the first step; the re-send a second later is what it sees).
            self.rec.set_time("sim_time", duration=self._t0)
            self._walls_this_episode = True
        strips = segs.reshape(-1, 2, 2)  # an empty map clears the walls drawn before
        self._views.log(
            "world/map/walls", _rr().LineStrips2D(strips, radii=WALL_RADIUS_M, colors=WALL_RGB)
        )

    def move_to(self, path: Path) -> None:
        """Go on in a new file: the same stream with a new file sink, the layout sent again. A
        new stream per segment would leave ~0.7 MB behind in rerun each time (measured)."""
        self.rec.flush()
        if self.marker is not None:
            self.marker.unlink(missing_ok=True)
        self.path = path
        self.marker = path.with_name(path.name + ".open")
        self.marker.write_text(str(time.time_ns()))
        self.rec.set_sinks(_rr().FileSink(str(path)))
        recording_view.send(self.rec)
        self._map = None  # each segment draws its walls again when the next window comes
        self.count = self._raw_chunks = self._views.rows = 0

    @property
    def index_bytes(self) -> int:
        """What rerun holds in memory for this file until it is closed (an estimate from
        measured costs: its rows and chunks are indexed for the file's footer)."""
        return (self._views.rows * VIEW_ROW_BYTES + self._raw_chunks * RAW_CHUNK_BYTES
                + self.count * RAW_ROW_BYTES)  # fmt: skip

    def flush(self) -> None:
        """Wait until everything logged so far is in the file: rerun's queues then hold nothing
        (they are unbounded in rerun-sdk 0.46's Python API, so the caller's pace bounds them)."""
        self.rec.flush(timeout_sec=FLUSH_WAIT_S)

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
        if self.marker is not None:
            self.marker.unlink(missing_ok=True)


class _RowCounter:
    """rec.log, counting the rows: each costs rerun ~2.6 KiB until the file is closed."""

    def __init__(self, rec) -> None:
        self.rec = rec
        self.rows = 0

    def log(self, *args, **kwargs) -> None:
        self.rows += 1
        self.rec.log(*args, **kwargs)


class SegmentedRecorder:
    """A Recorder that starts the next segment every `segment_s`, `segment_rows` messages or
    `segment_index_bytes` of rerun's in-memory index (`Recorder.index_bytes`), whichever first:
    rerun keeps state per row and per chunk until its file is closed, so one endless file
    would grow the recorder without bound. Segments share one stream (`Recorder.move_to`): a
    stream per segment leaked ~2 MB per segment under `ohsn fuzz --count 100000`."""

    def __init__(
        self,
        base: Path,
        robot_id: str,
        segment_s: float = SEGMENT_S,
        segment_rows: int = SEGMENT_ROWS,
        segment_index_bytes: int = SEGMENT_INDEX_BYTES,
    ) -> None:
        self.base, self.robot_id = base, robot_id
        self.segment_index_bytes = segment_index_bytes
        self.segment_s, self.segment_rows = segment_s, segment_rows
        self.count = 0
        self.paths: list[Path] = [next_segment(self.base)]
        self.current = Recorder(self.paths[0], self.robot_id)
        self._until = time.monotonic() + self.segment_s

    def log_many(
        self, items: Iterable[tuple[str, bytes, int]], behind: bool = False
    ) -> tuple[int, int, int]:
        if (
            time.monotonic() >= self._until
            or self.current.count >= self.segment_rows
            or self.current.index_bytes >= self.segment_index_bytes
        ):
            self.paths.append(next_segment(self.base))
            self.current.move_to(self.paths[-1])
            self._until = time.monotonic() + self.segment_s
        out = self.current.log_many(items, behind)
        self.count += out[0]
        return out

    @property
    def view_errors(self) -> int:
        return self.current.view_errors

    @property
    def views_skipped(self) -> int:
        return self.current.views_skipped

    def flush(self) -> None:
        self.current.flush()

    def close(self) -> None:
        self.current.close()


def repair_unfinished(directory: Path, skip: Iterable[Path] = ()) -> list[Path]:
    """Repair recordings whose writer died (their `.open` marker remains; `skip`: the segments
    this recorder writes); returns them."""
    repaired = []
    mine = {p.with_name(p.name + ".open") for p in skip}
    for marker in sorted(directory.glob("*.rrd.open")):
        if marker in mine:
            continue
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
