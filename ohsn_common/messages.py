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
(`python -m services.protocol_doc`), so it cannot drift from the code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

from ohsn_common.sim.config import RobotConfig

MAX_PAYLOAD_BYTES = 1 << 20  # 1 MiB: the largest message any OHSN topic may carry
MAX_DEPTH = 4  # nested containers: message map > body > array map > shape list
MAX_OBJECTS = 1024  # msgpack objects in one message (a Heartbeat with 64 counters has ~150)
MAX_PEOPLE = 512  # n: tracked people per message
MAX_PLAN = 64  # h + 1: planned states per plan
MAX_STR = 128
MAX_MAP = 64

# Physically plausible ranges (a value outside is a bug or an attack, never data).
T_MAX_S = 4.0e9  # s: Unix times (ROS stamps) until 2096 and any simulated time; in ns it fits int64
POS_MAX_M = 1.0e5  # m: |x|, |y| of anything in the world frame (100 km)
SPEED_MAX = 20.0  # m/s: measured speeds of people and of the robot (a sprinter runs ~12 m/s)
TURN_MAX = 20.0  # rad/s: measured turn rates
ANGLE_MAX = 100.0  # rad: headings (any representation, wrapped or not)
SEQ_MAX = 2**63 - 1
GOAL_TTL_MAX_S = 600.0  # s: the longest a goal may stay valid after its stamp
GOAL_MAX_SKEW_S = 1.0  # s: a goal stamped further in the future than this is refused
_ROBOT = RobotConfig()  # the robot's physical limits bound every command on the wire

DTYPES = {"f8": "<f8", "i8": "<i8", "b1": "|b1"}


class DecodeError(ValueError):
    """A malformed, hostile or unknown message; the text says what was wrong.

    The text never quotes the offending value (it may be huge, deeply nested or
    full of control characters): it names the field and the rule instead.
    """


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


def _pos(name, doc) -> Field:
    return _f(name, "m", doc, -POS_MAX_M, POS_MAX_M)


T = _f("t", "s", "simulation or tracker time of the data this message is about", 0.0, T_MAX_S)
SEQ_OF = _i(
    "tracks_seq", "", "header.seq of the Tracks message this answers (-1: none)", -1, SEQ_MAX
)
MODES = ("nominal", "coop_stale", "horizon_stale", "coop_and_horizon_stale", "stopped", "fallback")

SCHEMAS: dict[str, Schema] = {}


def _register(s: Schema) -> Schema:
    SCHEMAS[s.id] = s
    return s


TRACKS = _register(Schema("Tracks", 1, "People the robot currently sees (world frame).", (
    T,
    _a("ids", "i8", ("n",), "", "stable track id per person"),
    _a("pos", "f8", ("n", 2), "m", "position x, y", -POS_MAX_M, POS_MAX_M),
    _a("vel", "f8", ("n", 2), "m/s", "velocity vx, vy", -SPEED_MAX, SPEED_MAX),
), {"n": MAX_PEOPLE}))  # fmt: skip

ODOMETRY = _register(Schema("Odometry", 1, "Robot pose and the velocity it is moving with.", (
    T,
    _pos("x", "position x"),
    _pos("y", "position y"),
    _f("theta", "rad", "heading, counter-clockwise from +x", -ANGLE_MAX, ANGLE_MAX),
    _f("v", "m/s", "forward speed", -SPEED_MAX, SPEED_MAX),
    _f("omega", "rad/s", "turn rate", -TURN_MAX, TURN_MAX),
)))  # fmt: skip

GOAL = _register(Schema("Goal", 2, "Where the robot should go (world frame), and for how long.", (
    _pos("x", "goal x"),
    _pos("y", "goal y"),
    _f("ttl_s", "s", "the goal expires ttl_s after header.stamp_ns (see Goals below)",
       0.05, GOAL_TTL_MAX_S),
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
    _f("v", "m/s", "forward speed (the robot's limits)", _ROBOT.v_min, _ROBOT.v_max),
    _f("omega", "rad/s", "turn rate (the robot's limits)", -_ROBOT.omega_max, _ROBOT.omega_max),
    Field("mode", "str", "", "which inputs the MPC trusted (see MpcPlan.mode)", choices=MODES),
)))  # fmt: skip

MPC_PLAN = _register(Schema("MpcPlan", 1, "Stage III: the planned trajectory and solver report.", (
    T, SEQ_OF,
    _a("plan", "f8", ("k", 3), "m, m, rad", "predicted x, y, theta; row 0 is now",
       -POS_MAX_M, POS_MAX_M),
    _i("h", "steps", "horizon used", lo=0, hi=MAX_PLAN - 1),
    _f("solve_ms", "ms", "build + solve time of this step", 0.0, 1.0e6),
    Field("ok", "bool", "", "the QP was solved (false: fallback plan)"),
    Field("fallback", "str", "", "'' | shifted_plan | brake | invalid_input | stale_inputs",
          choices=("", "shifted_plan", "brake", "invalid_input", "stale_inputs")),
    Field("mode", "str", "", "nominal | coop_stale (everyone non-cooperative) | horizon_stale "
          "(default horizon) | coop_and_horizon_stale | stopped (tracks, odometry or goal "
          "missing or stale) | fallback (solver failed, or a step error: braking)",
          choices=MODES),
), {"k": MAX_PLAN}))  # fmt: skip

HEARTBEAT = _register(Schema("Heartbeat", 1, "Service health, twice a second.", (
    Field("service", "str", "", "service name; equals the `*` of its key health/*"),
    Field("state", "str", "", "starting | running | degraded | stopping",
          choices=("starting", "running", "degraded", "stopping")),
    Field("counters", "map", "", "str -> int since the service started (see Counters below)"),
)))  # fmt: skip

EPISODE = _register(Schema("EpisodeEvent", 1, "Simulator episode start / end with its outcome.", (
    T,
    Field("event", "str", "", "start | end | done (no more episodes)", choices=("start", "end", "done")),
    Field("scenario", "str", "", "scenario name"),
    _i("seed", "", "base seed"),
    _i("index", "", "episode index", lo=0),
    Field("outcome", "str", "", "'' while running | success | collision | timeout",
          choices=("", "success", "collision", "timeout")),
    Field("metrics", "map", "", "str -> number: time_s, path_length_m, steps, ..."),
)))  # fmt: skip

SIM_TRUTH = _register(Schema("SimTruth", 1, "Hidden simulator state, for recording and evaluation only.", (
    T,
    _a("ids", "i8", ("n",), "", "every human's id"),
    _a("pos", "f8", ("n", 2), "m", "true positions", -POS_MAX_M, POS_MAX_M),
    _a("vel", "f8", ("n", 2), "m/s", "true velocities", -SPEED_MAX, SPEED_MAX),
    _a("cooperative", "b1", ("n",), "", "true cooperation flags"),
    _a("present", "b1", ("n",), "", "in the scene (recorded scenes)"),
), {"n": MAX_PEOPLE}))  # fmt: skip

# Heartbeat counters: one name, one meaning, for every service (a service sends those it uses).
COUNTERS: dict[str, str] = {
    "received": "messages decoded and accepted",
    "rejected": "messages dropped because they broke a rule of this document (malformed, "
    "unknown schema or version, wrong type, shape, range, size; a heartbeat whose `service` "
    "differs from its key)",
    "out_of_window": "well-formed messages dropped because they fit no window (see Pairing): a "
    "`tracks_seq` far from the Tracks this service has seen, Odometry that no Tracks paired "
    "with, an expired goal or one stamped in the future, a command or plan for a Tracks this "
    "service did not send (or, at the ROS 2 bridge, sent too long ago)",
    "inbox_dropped": "messages dropped unread because they came faster than the service reads "
    "(at most 256 per key and 16 MiB queued; the oldest goes)",
    "step_errors": "inputs whose processing failed; each was answered with the safe output "
    "(everyone non-cooperative, the default horizon, a braking command)",
    "nonfinite_outputs": "outputs that came out non-finite and were replaced by the safe output",
    "publish_errors": "outputs that failed their own validation and were not sent",
    "unpaired_tracks": "Tracks dropped because their Odometry (same `t`) did not come within 1 s",
    "tracks_skipped": "realtime: older Tracks skipped for the newest one",
    "lockstep_gave_up": "lockstep: answers given up on (their peer died, restarted, answered a "
    "later Tracks, or stayed silent for the longest lockstep wait); the fallback was used",
    "resets": "times `t` ran backwards (a new episode): histories and warm starts were reset",
    "published": "outputs published (coop_inference, horizon_policy)",
    "coop_stale": "horizon_policy: decisions made without a fresh CoopProbs",
    "commands": "mpc: commands published in answer to a Tracks message",
    "stops": "mpc: zero commands sent because tracks or odometry went stale",
    "cmd_timeouts": "sim_source (lockstep): steps taken with a zero command because none came",
    "tracks": "ros2_bridge: Tracks published with their Odometry",
    "tracks_without_odom": "ros2_bridge: Tracks published without fresh odometry",
    "twists": "ros2_bridge: Twists sent to the base (fresh commands, clamped)",
    "clamped": "commands clamped to the robot's limits before they went out",
    "zero_twists": "ros2_bridge: zero Twists sent because no fresh command came for 0.45 s",
    "recorded": "recorder: messages written to the recording",
    "not_recorded": "recorder: undecodable payloads over 4 KiB, counted but not kept",
    "view_errors": "recorder: messages kept raw whose viewer entities could not be drawn",
    "inbox_kb": "gauge: bytes waiting in the inbox, KiB (at most 16 MiB; the recorder's 64 MiB)",
    "rss_kb": "gauge: resident memory of the process, KiB (includes Zenoh's 16 MiB "
    "shared-memory pool once a message over 3 KiB went through on this host)",
    "uptime_s": "gauge: seconds since the service started",
}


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
    """Encode and *validate* (a service never sends what it would reject): raises DecodeError
    (a ValueError) for a body that breaks a rule, ValueError for a missing field."""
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
    try:
        payload = msgpack.packb({"header": header, "body": wire}, use_bin_type=True)
    except (OverflowError, ValueError, TypeError) as exc:  # e.g. an int beyond 64 bits
        raise DecodeError(f"{schema.id}: cannot encode ({type(exc).__name__})") from None
    decode(payload, schema)  # round-trip check: never put an invalid message on the wire
    return payload


# -- decoding ------------------------------------------------------------------

# msgpack lead bytes -> (length-prefix size, fixed payload size): skipped without building them.
_SKIP_FIXED = {0xCA: 4, 0xCB: 8, 0xCC: 1, 0xCD: 2, 0xCE: 4, 0xCF: 8,
               0xD0: 1, 0xD1: 2, 0xD2: 4, 0xD3: 8}  # fmt: skip
_SKIP_SIZED = {0xC4: 1, 0xC5: 2, 0xC6: 4, 0xD9: 1, 0xDA: 2, 0xDB: 4}  # bin8..32, str8..32


def _scan(buf: bytes) -> None:
    """Walk the msgpack structure without building it, iteratively: exactly one object, at
    most MAX_DEPTH nested containers and MAX_OBJECTS objects. So a hostile payload (a million
    nested lists, a map of a million entries) costs at most MAX_OBJECTS steps, and nothing later
    ever meets a structure deeper or larger than a real message."""
    n, i, objects = len(buf), 0, 0
    pending = [1]  # objects still to read in each open container (the bottom one: the message)
    while pending:
        if pending[-1] == 0:
            pending.pop()
            continue
        pending[-1] -= 1
        if i >= n:
            raise DecodeError("not msgpack (truncated)")
        objects += 1
        if objects > MAX_OBJECTS:
            raise DecodeError(f"more than {MAX_OBJECTS} msgpack objects")
        b = buf[i]
        i += 1
        count = -1  # >= 0: a container with this many objects
        if b <= 0x7F or b >= 0xE0 or b in (0xC0, 0xC2, 0xC3):
            continue  # fixint, nil, false, true
        if b <= 0x8F:
            count = 2 * (b & 0x0F)
        elif b <= 0x9F:
            count = b & 0x0F
        elif b <= 0xBF:
            i += b & 0x1F
        elif b in _SKIP_FIXED:
            i += _SKIP_FIXED[b]
        elif b in _SKIP_SIZED:
            w = _SKIP_SIZED[b]
            i += w + int.from_bytes(buf[i : i + w], "big")
        elif b in (0xDC, 0xDD, 0xDE, 0xDF):
            w = 2 if b in (0xDC, 0xDE) else 4
            count = int.from_bytes(buf[i : i + w], "big") * (2 if b >= 0xDE else 1)
            i += w
        else:
            raise DecodeError("not msgpack (extension types and byte 0xc1 are not used)")
        if count >= 0:
            _open_container(pending, count)
    if i != n:
        raise DecodeError("not msgpack (truncated or trailing bytes)")


def _open_container(pending: list[int], count: int) -> None:
    """_scan meets a container of `count` objects: within the depth and size limits?"""
    if len(pending) > MAX_DEPTH:
        raise DecodeError(f"nested deeper than {MAX_DEPTH} containers")
    if count > MAX_OBJECTS:
        raise DecodeError(f"a container of more than {MAX_OBJECTS} objects")
    pending.append(count)


def _kind_of(v: Any) -> str:
    """What a wrong value is, without looking inside it."""
    return "a boolean" if isinstance(v, bool) else f"a {type(v).__name__}"


def _printable(s: str, limit: int = 40) -> str:
    """A checked string, safe for a log line: printable ASCII only, shortened."""
    out = "".join(c if " " <= c <= "~" else "?" for c in s[:limit])
    return out + ("..." if len(s) > limit else "")


def _check_str(v: Any, what: str) -> str:
    if not isinstance(v, str) or len(v) > MAX_STR:
        raise DecodeError(f"{what}: expected a string of at most {MAX_STR} characters")
    return v


def _check_int(v: Any, what: str, lo: float, hi: float) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise DecodeError(f"{what}: expected an integer, got {_kind_of(v)}")
    if not lo <= v <= hi:  # msgpack ints have at most 64 bits, so this and float(v) are cheap
        raise DecodeError(f"{what}: {float(v):.6g} outside [{lo:.6g}, {hi:.6g}]")
    return v


def _dec_array(
    v: Any, f: Field, dims: dict[str, int], caps: dict[str, int], what: str
) -> np.ndarray:
    if not isinstance(v, dict) or set(v) != {"dtype", "shape", "bytes"}:
        raise DecodeError(f"{what}: expected an array map {{dtype, shape, bytes}}")
    if v["dtype"] != DTYPES[f.dtype]:
        raise DecodeError(f"{what}: dtype must be {DTYPES[f.dtype]!r}")
    shape = v["shape"]
    if not isinstance(shape, list) or len(shape) != len(f.shape):
        raise DecodeError(f"{what}: expected {len(f.shape)} dimensions")
    for d, want in zip(shape, f.shape):
        if isinstance(d, bool) or not isinstance(d, int) or d < 0:
            raise DecodeError(f"{what}: a dimension must be a non-negative integer")
        if isinstance(want, int):
            if d != want:
                raise DecodeError(f"{what}: dimension must be {want}")
        else:
            cap = caps.get(want, MAX_PEOPLE)
            if d > cap:
                raise DecodeError(f"{what}: {want} exceeds the cap {cap}")
            if dims.setdefault(want, d) != d:
                raise DecodeError(
                    f"{what}: {want} = {d} disagrees with {dims[want]} in an earlier field"
                )
    raw = v["bytes"]
    dt = np.dtype(DTYPES[f.dtype])
    if not isinstance(raw, bytes) or len(raw) != math.prod(shape) * dt.itemsize:
        raise DecodeError(f"{what}: byte length does not match dtype and shape")
    if f.dtype == "b1" and raw.translate(None, b"\x00\x01"):
        raise DecodeError(f"{what}: booleans must be bytes 0 or 1")
    arr = np.frombuffer(raw, dtype=dt).reshape(shape).copy()
    if f.dtype == "f8":
        if not np.all(np.isfinite(arr)):
            raise DecodeError(f"{what}: contains NaN or inf")
        if arr.size and (arr.min() < f.lo or arr.max() > f.hi):
            raise DecodeError(f"{what}: values outside [{f.lo:.6g}, {f.hi:.6g}]")
    return arr


def decode(payload: bytes | bytearray | memoryview, expect: Schema | None = None) -> Message:
    """Bytes -> Message, or DecodeError naming the first problem found; never anything else."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise DecodeError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        return _decode(bytes(payload), expect)
    except DecodeError:
        raise
    except Exception as exc:  # a rule this decoder forgot: still a rejection, never a crash
        raise DecodeError(f"malformed message ({type(exc).__name__})") from None


def _decode(payload: bytes, expect: Schema | None) -> Message:
    _scan(payload)
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=True, max_bin_len=MAX_PAYLOAD_BYTES,
                              max_str_len=MAX_PAYLOAD_BYTES, max_array_len=MAX_OBJECTS,
                              max_map_len=MAX_OBJECTS)  # fmt: skip
    except Exception as exc:  # msgpack raises several types for garbage; all mean "malformed"
        raise DecodeError(f"not msgpack ({type(exc).__name__})") from None
    if not isinstance(obj, dict) or set(obj) != {"header", "body"}:
        raise DecodeError("expected a map with exactly 'header' and 'body'")
    header, schema = _dec_header(obj["header"], expect)
    body, sid = obj["body"], schema.id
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
        elif f.kind == "map":
            out[f.name] = _dec_map(v, what)
        else:
            out[f.name] = _dec_scalar(v, f, what)
    return Message(header, out)


def _dec_header(h: Any, expect: Schema | None) -> tuple[Header, Schema]:
    """The header, and the schema it names (known to this build, the one `expect`ed)."""
    if not isinstance(h, dict) or set(h) != {"schema", "seq", "stamp_ns", "frame", "source"}:
        raise DecodeError("header must have exactly schema, seq, stamp_ns, frame, source")
    sid = _check_str(h["schema"], "header.schema")
    schema = SCHEMAS.get(sid)
    if schema is None:
        name = sid.rsplit("/", 1)[0]
        known = [s for s in SCHEMAS if s.rsplit("/", 1)[0] == name]
        hint = f" (this build speaks {', '.join(known)})" if known else ""
        raise DecodeError(f"unknown schema '{_printable(sid)}'{hint}")
    if expect is not None and schema is not expect:
        raise DecodeError(f"expected {expect.id} on this key, got {sid}")
    header = Header(
        sid,
        _check_int(h["seq"], "header.seq", 0, SEQ_MAX),
        _check_int(h["stamp_ns"], "header.stamp_ns", 0, SEQ_MAX),
        _check_str(h["frame"], "header.frame"),
        _check_str(h["source"], "header.source"),
    )
    return header, schema


def _dec_scalar(v: Any, f: Field, what: str) -> float | int | bool | str:
    """A float, int, bool or str field, checked against its range or choices."""
    if f.kind == "float":
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise DecodeError(f"{what}: expected a finite number, got {_kind_of(v)}")
        if not f.lo <= v <= f.hi:
            raise DecodeError(f"{what}: {float(v):.6g} outside [{f.lo:.6g}, {f.hi:.6g}]")
        return float(v)
    if f.kind == "int":
        return _check_int(v, what, f.lo, f.hi)
    if f.kind == "bool":
        if not isinstance(v, bool):
            raise DecodeError(f"{what}: expected true or false, got {_kind_of(v)}")
        return v
    s = _check_str(v, what)
    if f.choices and s not in f.choices:
        raise DecodeError(f"{what}: '{_printable(s)}' is not one of {list(f.choices)}")
    return s


def _dec_map(v: Any, what: str) -> dict[str, Any]:
    if not isinstance(v, dict) or len(v) > MAX_MAP:
        raise DecodeError(f"{what}: expected a map of at most {MAX_MAP} entries")
    for k, x in v.items():
        _check_str(k, f"{what} key")
        if isinstance(x, bool) or not isinstance(x, int | float | str):
            raise DecodeError(f"{what}['{_printable(k, 20)}']: values must be numbers or strings")
        if isinstance(x, float) and not math.isfinite(x):
            raise DecodeError(f"{what}['{_printable(k, 20)}']: must be finite")
        if isinstance(x, str):
            _check_str(x, f"{what}['{_printable(k, 20)}']")
    return dict(v)


# -- the protocol document ---------------------------------------------------------
