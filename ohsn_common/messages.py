"""Every wire schema of OHSN, once, and the msgpack codec that validates them.

A message is a msgpack map: {"header": {...}, "body": {...}}.

    header = {schema: "ohsn.<Name>/<version>", seq: uint, stamp_ns: uint,
              frame: str, source: str}

Arrays travel as {"dtype": "<f8", "shape": [n, 2], "bytes": <raw little-endian>}.
Decoding checks, in order: payload size, msgpack well-formedness, header
types, schema name and version, every field's type, dtype, shape (shared
dimensions such as n must agree), finiteness, ranges and size caps. A bad
message raises `DecodeError` (the caller counts and drops it); nothing a peer
sends can crash a service. docs/protocol.md is generated from these tables
(`python -m ohsn_common.messages`), so it cannot drift from the code.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

MAX_PAYLOAD_BYTES = 1 << 20  # 1 MiB: the largest message any OHSN topic may carry
MAX_PEOPLE = 512  # n: tracked people per message
MAX_PLAN = 64  # h + 1: planned states per plan
MAX_STR = 128
MAX_MAP = 64

DTYPES = {"f8": "<f8", "i8": "<i8", "b1": "|b1"}


class DecodeError(ValueError):
    """A malformed, hostile or unknown message; the text says what was wrong."""


@dataclass(frozen=True)
class Field:
    name: str
    kind: str  # float | int | str | bool | array | map
    unit: str
    doc: str
    dtype: str = ""  # arrays: f8 | i8 | b1
    shape: tuple[str | int, ...] = ()  # arrays: symbolic ("n") or fixed sizes
    lo: float = -math.inf  # numbers (and float arrays): inclusive range
    hi: float = math.inf
    choices: tuple[str, ...] = ()  # str: allowed values (empty = any, up to MAX_STR)


@dataclass(frozen=True)
class Schema:
    name: str
    version: int
    doc: str
    fields: tuple[Field, ...]
    dims: dict[str, int] = field(default_factory=dict)  # symbolic dimension -> cap

    @property
    def id(self) -> str:
        return f"ohsn.{self.name}/{self.version}"


def _f(name, unit, doc, lo=-math.inf, hi=math.inf) -> Field:
    return Field(name, "float", unit, doc, lo=lo, hi=hi)


def _i(name, unit, doc, lo=-(2**62), hi=2**62) -> Field:
    return Field(name, "int", unit, doc, lo=lo, hi=hi)


def _a(name, dtype, shape, unit, doc, lo=-math.inf, hi=math.inf) -> Field:
    return Field(name, "array", unit, doc, dtype=dtype, shape=shape, lo=lo, hi=hi)


T = _f("t", "s", "simulation or tracker time of the data this message is about", lo=0.0)
SEQ_OF = _i(
    "tracks_seq", "", "header.seq of the Tracks message this answers (lockstep pairing)", lo=-1
)
MODES = ("nominal", "coop_stale", "horizon_stale", "coop_and_horizon_stale", "stopped", "fallback")

SCHEMAS: dict[str, Schema] = {}


def _register(s: Schema) -> Schema:
    SCHEMAS[s.id] = s
    return s


TRACKS = _register(Schema("Tracks", 1, "People the robot currently sees (world frame).", (
    T,
    _a("ids", "i8", ("n",), "", "stable track id per person"),
    _a("pos", "f8", ("n", 2), "m", "position x, y"),
    _a("vel", "f8", ("n", 2), "m/s", "velocity vx, vy"),
), {"n": MAX_PEOPLE}))  # fmt: skip

ODOMETRY = _register(Schema("Odometry", 1, "Robot pose and the velocity it is moving with.", (
    T,
    _f("x", "m", "position x"),
    _f("y", "m", "position y"),
    _f("theta", "rad", "heading, counter-clockwise from +x"),
    _f("v", "m/s", "forward speed"),
    _f("omega", "rad/s", "turn rate"),
)))  # fmt: skip

GOAL = _register(Schema("Goal", 1, "Where the robot should go (world frame).", (
    _f("x", "m", "goal x"),
    _f("y", "m", "goal y"),
)))  # fmt: skip

COOP_PROBS = _register(Schema("CoopProbs", 1, "Stage I: P(cooperative) per track.", (
    T, SEQ_OF,
    _a("ids", "i8", ("n",), "", "track ids, as in the Tracks message answered"),
    _a("p", "f8", ("n",), "", "probability that the person yields to the robot", lo=0.0, hi=1.0),
), {"n": MAX_PEOPLE}))  # fmt: skip

HORIZON = _register(Schema("Horizon", 1, "Stage II: the MPC prediction horizon to use.", (
    T, SEQ_OF,
    _i("h", "steps", "horizon in control steps (0.25 s each)", lo=1, hi=MAX_PLAN - 1),
)))  # fmt: skip

VELOCITY_CMD = _register(Schema("VelocityCmd", 1, "Unicycle command for the robot base.", (
    T, SEQ_OF,
    _f("v", "m/s", "forward speed", lo=-10.0, hi=10.0),
    _f("omega", "rad/s", "turn rate", lo=-20.0, hi=20.0),
    Field("mode", "str", "", "which inputs the MPC trusted (see MpcPlan.mode)", choices=MODES),
)))  # fmt: skip

MPC_PLAN = _register(Schema("MpcPlan", 1, "Stage III: the planned trajectory and solver report.", (
    T, SEQ_OF,
    _a("plan", "f8", ("k", 3), "m, m, rad", "predicted x, y, theta; row 0 is now"),
    _i("h", "steps", "horizon used", lo=0, hi=MAX_PLAN - 1),
    _f("solve_ms", "ms", "build + solve time of this step", lo=0.0),
    Field("ok", "bool", "", "the QP was solved (false: fallback plan)"),
    Field("fallback", "str", "", "'' | shifted_plan | brake | invalid_input | stale_inputs",
          choices=("", "shifted_plan", "brake", "invalid_input", "stale_inputs")),
    Field("mode", "str", "", "nominal | coop_stale (everyone non-cooperative) | horizon_stale "
          "(default horizon) | coop_and_horizon_stale | stopped (tracks or odometry stale) | fallback",
          choices=MODES),
), {"k": MAX_PLAN}))  # fmt: skip

HEARTBEAT = _register(Schema("Heartbeat", 1, "Service health, twice a second.", (
    Field("service", "str", "", "service name"),
    Field("state", "str", "", "starting | running | degraded | stopping",
          choices=("starting", "running", "degraded", "stopping")),
    Field("counters", "map", "", "str -> int: messages handled, rejected, fallbacks, ..."),
)))  # fmt: skip

EPISODE = _register(Schema("EpisodeEvent", 1, "Simulator episode start / end with its outcome.", (
    T,
    Field("event", "str", "", "start | end | done (no more episodes)", choices=("start", "end", "done")),
    Field("scenario", "str", "", "scenario name"),
    _i("seed", "", "base seed"),
    _i("index", "", "episode index"),
    Field("outcome", "str", "", "'' while running | success | collision | timeout",
          choices=("", "success", "collision", "timeout")),
    Field("metrics", "map", "", "str -> number: time_s, path_length_m, steps, ..."),
)))  # fmt: skip

SIM_TRUTH = _register(Schema("SimTruth", 1, "Hidden simulator state, for recording and evaluation only.", (
    T,
    _a("ids", "i8", ("n",), "", "every human's id"),
    _a("pos", "f8", ("n", 2), "m", "true positions"),
    _a("vel", "f8", ("n", 2), "m/s", "true velocities"),
    _a("cooperative", "b1", ("n",), "", "true cooperation flags"),
    _a("present", "b1", ("n",), "", "in the scene (recorded scenes)"),
), {"n": MAX_PEOPLE}))  # fmt: skip


@dataclass(frozen=True)
class Header:
    schema: str
    seq: int
    stamp_ns: int
    frame: str
    source: str


@dataclass(frozen=True)
class Message:
    header: Header
    body: dict[str, Any]

    def __getitem__(self, key: str) -> Any:
        return self.body[key]


# -- encoding ------------------------------------------------------------------


def _enc_array(a: np.ndarray, f: Field) -> dict[str, Any]:
    arr = np.ascontiguousarray(a, dtype=np.dtype(DTYPES[f.dtype]))
    return {"dtype": DTYPES[f.dtype], "shape": list(arr.shape), "bytes": arr.tobytes()}


def encode(
    schema: Schema, body: dict[str, Any], seq: int, stamp_ns: int, source: str, frame: str = "world"
) -> bytes:
    """Encode and *validate* (a service never sends what it would reject)."""
    wire: dict[str, Any] = {}
    for f in schema.fields:
        if f.name not in body:
            raise ValueError(f"{schema.id}: missing field {f.name!r}")
        v = body[f.name]
        if f.kind == "array":
            wire[f.name] = _enc_array(np.asarray(v), f)
        elif f.kind == "float":
            wire[f.name] = float(v)
        elif f.kind == "int":
            wire[f.name] = int(v)
        elif f.kind == "bool":
            wire[f.name] = bool(v)
        elif f.kind == "map":
            wire[f.name] = {
                str(k): (float(x) if isinstance(x, float) else x) for k, x in dict(v).items()
            }
        else:
            wire[f.name] = str(v)
    header = {
        "schema": schema.id,
        "seq": int(seq),
        "stamp_ns": int(stamp_ns),
        "frame": frame,
        "source": source,
    }
    payload = msgpack.packb({"header": header, "body": wire}, use_bin_type=True)
    decode(payload, schema)  # round-trip check: never put an invalid message on the wire
    return payload


# -- decoding ------------------------------------------------------------------


def _check_str(v: Any, what: str) -> str:
    if not isinstance(v, str) or len(v) > MAX_STR:
        raise DecodeError(f"{what}: expected a string of at most {MAX_STR} characters")
    return v


def _check_int(v: Any, what: str, lo: float, hi: float) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise DecodeError(f"{what}: expected an integer in [{lo}, {hi}], got {v!r:.40}")
    return v


def _dec_array(
    v: Any, f: Field, dims: dict[str, int], caps: dict[str, int], what: str
) -> np.ndarray:
    if not isinstance(v, dict) or set(v) != {"dtype", "shape", "bytes"}:
        raise DecodeError(f"{what}: expected an array map {{dtype, shape, bytes}}")
    if v["dtype"] != DTYPES[f.dtype]:
        raise DecodeError(f"{what}: dtype must be {DTYPES[f.dtype]!r}, got {v['dtype']!r:.20}")
    shape = v["shape"]
    if not isinstance(shape, list) or len(shape) != len(f.shape):
        raise DecodeError(f"{what}: expected {len(f.shape)} dimensions")
    for d, want in zip(shape, f.shape):
        if isinstance(d, bool) or not isinstance(d, int) or d < 0:
            raise DecodeError(f"{what}: bad dimension {d!r:.20}")
        if isinstance(want, int):
            if d != want:
                raise DecodeError(f"{what}: dimension must be {want}, got {d}")
        else:
            if d > caps.get(want, MAX_PEOPLE):
                raise DecodeError(
                    f"{what}: {want} = {d} exceeds the cap {caps.get(want, MAX_PEOPLE)}"
                )
            if dims.setdefault(want, d) != d:
                raise DecodeError(
                    f"{what}: {want} = {d} disagrees with {dims[want]} in an earlier field"
                )
    raw = v["bytes"]
    dt = np.dtype(DTYPES[f.dtype])
    if not isinstance(raw, bytes) or len(raw) != int(np.prod(shape)) * dt.itemsize:
        raise DecodeError(f"{what}: byte length does not match dtype and shape")
    arr = np.frombuffer(raw, dtype=dt).reshape(shape).copy()
    if f.dtype == "f8":
        if not np.all(np.isfinite(arr)):
            raise DecodeError(f"{what}: contains NaN or inf")
        if arr.size and (arr.min() < f.lo or arr.max() > f.hi):
            raise DecodeError(f"{what}: values outside [{f.lo}, {f.hi}]")
    return arr


def decode(payload: bytes | bytearray | memoryview, expect: Schema | None = None) -> Message:
    """Bytes -> Message, or DecodeError naming the first problem found."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise DecodeError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        obj = msgpack.unpackb(
            bytes(payload), raw=False, strict_map_key=True, max_bin_len=MAX_PAYLOAD_BYTES,
            max_str_len=MAX_PAYLOAD_BYTES, max_array_len=1024, max_map_len=1024,
        )  # fmt: skip
    except Exception as exc:  # msgpack raises several types for garbage; all mean "malformed"
        raise DecodeError(f"not msgpack ({type(exc).__name__})") from None
    if not isinstance(obj, dict) or set(obj) != {"header", "body"}:
        raise DecodeError("expected a map with exactly 'header' and 'body'")
    h, body = obj["header"], obj["body"]
    if not isinstance(h, dict) or set(h) != {"schema", "seq", "stamp_ns", "frame", "source"}:
        raise DecodeError("header must have exactly schema, seq, stamp_ns, frame, source")
    sid = _check_str(h["schema"], "header.schema")
    schema = SCHEMAS.get(sid)
    if schema is None:
        name = sid.rsplit("/", 1)[0]
        known = [s for s in SCHEMAS if s.rsplit("/", 1)[0] == name]
        hint = f" (this build speaks {', '.join(known)})" if known else ""
        raise DecodeError(f"unknown schema {sid!r:.60}{hint}")
    if expect is not None and schema is not expect:
        raise DecodeError(f"expected {expect.id} on this key, got {sid}")
    header = Header(
        sid,
        _check_int(h["seq"], "header.seq", 0, 2**63 - 1),
        _check_int(h["stamp_ns"], "header.stamp_ns", 0, 2**63 - 1),
        _check_str(h["frame"], "header.frame"),
        _check_str(h["source"], "header.source"),
    )
    if not isinstance(body, dict) or set(body) != {f.name for f in schema.fields}:
        raise DecodeError(
            f"{sid}: body must have exactly the fields {[f.name for f in schema.fields]}"
        )
    out: dict[str, Any] = {}
    dims: dict[str, int] = {}
    for f in schema.fields:
        v = body[f.name]
        what = f"{sid}.{f.name}"
        if f.kind == "array":
            out[f.name] = _dec_array(v, f, dims, schema.dims, what)
        elif f.kind == "float":
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise DecodeError(f"{what}: expected a finite number")
            if not f.lo <= v <= f.hi:
                raise DecodeError(f"{what}: {v} outside [{f.lo}, {f.hi}]")
            out[f.name] = float(v)
        elif f.kind == "int":
            out[f.name] = _check_int(v, what, f.lo, f.hi)
        elif f.kind == "bool":
            if not isinstance(v, bool):
                raise DecodeError(f"{what}: expected true or false")
            out[f.name] = v
        elif f.kind == "str":
            s = _check_str(v, what)
            if f.choices and s not in f.choices:
                raise DecodeError(f"{what}: {s!r:.40} is not one of {list(f.choices)}")
            out[f.name] = s
        else:  # map
            if not isinstance(v, dict) or len(v) > MAX_MAP:
                raise DecodeError(f"{what}: expected a map of at most {MAX_MAP} entries")
            for k, x in v.items():
                _check_str(k, f"{what} key")
                if isinstance(x, bool) or not isinstance(x, int | float | str):
                    raise DecodeError(f"{what}[{k!r:.20}]: values must be numbers or strings")
                if isinstance(x, float) and not math.isfinite(x):
                    raise DecodeError(f"{what}[{k!r:.20}]: must be finite")
                if isinstance(x, str):
                    _check_str(x, f"{what}[{k!r:.20}]")
            out[f.name] = dict(v)
    return Message(header, out)


# -- the protocol document ---------------------------------------------------------


def protocol_markdown() -> str:
    from ohsn_common import topics

    lines = [
        "# OHSN wire protocol",
        "",
        "Generated from `ohsn_common/messages.py` and `ohsn_common/topics.py` "
        "(`python -m ohsn_common.messages > docs/protocol.md`). Everything a client in another "
        "language needs: keys, encoding, every schema with units, and the validation rules.",
        "",
        "## Transport and keys",
        "",
        "Eclipse Zenoh, put/subscribe. Every key is `ohsn/<robot_id>/<topic>`; `robot_id` matches "
        "`[A-Za-z0-9_-]{1,32}`. Liveliness tokens: `ohsn/<robot_id>/alive/<service>`.",
        "",
        "| topic | schema | published by | meaning |",
        "|---|---|---|---|",
    ]
    for t in topics.TOPICS:
        lines.append(f"| `{t.topic}` | `{t.schema.id}` | {t.publisher} | {t.doc} |")
    lines += [
        "",
        "## Encoding",
        "",
        "Each payload is one [msgpack](https://msgpack.org) map with exactly two keys:",
        "",
        "```",
        '{"header": {"schema": "ohsn.Tracks/1", "seq": 42, "stamp_ns": 1733990400000000000,',
        '            "frame": "world", "source": "perception"},',
        ' "body":   {...fields of the schema...}}',
        "```",
        "",
        "- `schema`: `ohsn.<Name>/<version>`; a receiver rejects unknown names and versions.",
        "- `seq`: per publisher and key, increasing from 0. `stamp_ns`: sender wall clock, ns since the Unix epoch.",
        "- `frame`: `world` (metres, x/y in the plane, angles counter-clockwise from +x). `source`: the sender's name.",
        "- numbers: floats as msgpack float64 (integers are accepted for floats), integers as msgpack ints; "
        "strings UTF-8, at most 128 characters.",
        '- arrays: a map `{"dtype": "<f8" | "<i8" | "|b1", "shape": [..], "bytes": <bin>}` with the raw '
        "little-endian, C-order data; a shared dimension (`n`, `k`) must agree across a message's arrays.",
        "- maps: string keys, number or string values, at most 64 entries.",
        f"- size: a payload is at most {MAX_PAYLOAD_BYTES} bytes; `n` is at most {MAX_PEOPLE}, `k` at most {MAX_PLAN}.",
        "- every float must be finite; ranges below are inclusive. A message that breaks any rule is dropped "
        "and counted by the receiver (see `Heartbeat.counters.rejected`).",
        "",
        "## Schemas",
    ]
    for s in SCHEMAS.values():
        lines += [
            "",
            f"### `{s.id}`",
            "",
            s.doc,
            "",
            "| field | type | unit | range / values | meaning |",
            "|---|---|---|---|---|",
        ]
        for f in s.fields:
            if f.kind == "array":
                typ = f"array {DTYPES[f.dtype]} [{', '.join(map(str, f.shape))}]"
            else:
                typ = f.kind
            rng = ""
            if f.choices:
                rng = " \\| ".join(f"`{c}`" if c else "`''`" for c in f.choices)
            elif math.isfinite(f.lo) or math.isfinite(f.hi):
                rng = f"[{f.lo:g}, {f.hi:g}]"
            lines.append(f"| `{f.name}` | {typ} | {f.unit} | {rng} | {f.doc} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.stdout.write(protocol_markdown())
