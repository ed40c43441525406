"""The msgpack codec of every OHSN message, which validates what it reads and what it writes.

A message is a msgpack map: {"header": {...}, "body": {...}}.

    header = {schema: "ohsn.<Name>/<version>", seq: uint, stamp_ns: uint,
              frame: str, source: str}

Arrays travel as {"dtype": "<f8", "shape": [n, 2], "bytes": <raw little-endian>}.
Decoding checks, in order: payload size, msgpack well-formedness, header
types, schema name and version, every field's type, dtype, shape (shared
dimensions such as n must agree), finiteness, ranges and size caps. A bad
message raises `DecodeError` (the caller counts and drops it); nothing a peer
sends can crash a service. The schemas themselves are in ohsn_common/schemas.py, re-exported
here: `messages.TRACKS`, `messages.DecodeError`, ... are the names the rest of the code uses.
"""

from __future__ import annotations

import math
from typing import Any

import msgpack
import numpy as np

from ohsn_common.schemas import (
    ANGLE_MAX,
    COOP_PROBS,
    COUNTERS,
    DTYPES,
    EPISODE,
    GOAL,
    GOAL_MAX_SKEW_S,
    GOAL_TTL_MAX_S,
    HEARTBEAT,
    HORIZON,
    MAP,
    MAP_ID_CHARS,
    MAX_DEPTH,
    MAX_MAP,
    MAX_OBJECTS,
    MAX_PAYLOAD_BYTES,
    MAX_PEOPLE,
    MAX_PLAN,
    MAX_ROUTE,
    MAX_SEGMENTS,
    MAX_STR,
    MODES,
    MPC_PLAN,
    ODOMETRY,
    POS_MAX_M,
    ROUTE,
    SCHEMAS,
    SEQ_MAX,
    SEQ_OF,
    SIM_TRUTH,
    SPEED_MAX,
    T_MAX_S,
    TRACKS,
    TURN_MAX,
    VELOCITY_CMD,
    DecodeError,
    Field,
    Header,
    Message,
    Schema,
    T,
)

__all__ = [
    "ANGLE_MAX",
    "COOP_PROBS",
    "COUNTERS",
    "DTYPES",
    "EPISODE",
    "GOAL",
    "GOAL_MAX_SKEW_S",
    "GOAL_TTL_MAX_S",
    "HEARTBEAT",
    "HORIZON",
    "MAP",
    "MAP_ID_CHARS",
    "MAX_DEPTH",
    "MAX_MAP",
    "MAX_OBJECTS",
    "MAX_PAYLOAD_BYTES",
    "MAX_PEOPLE",
    "MAX_PLAN",
    "MAX_ROUTE",
    "MAX_SEGMENTS",
    "MAX_STR",
    "MODES",
    "MPC_PLAN",
    "ODOMETRY",
    "POS_MAX_M",
    "ROUTE",
    "SCHEMAS",
    "SEQ_MAX",
    "SEQ_OF",
    "SIM_TRUTH",
    "SPEED_MAX",
    "TRACKS",
    "TURN_MAX",
    "T_MAX_S",
    "VELOCITY_CMD",
    "DecodeError",
    "Field",
    "Header",
    "Message",
    "Schema",
    "T",
    "decode",
    "encode",
]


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
