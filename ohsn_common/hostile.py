"""The hostile payloads of `ohsn fuzz` (pure: no transport, no processes).

`Hostile` makes them: for every key a service subscribes to and every category
below, variants built from a valid message of the key's schema, so each one
breaks exactly one rule (or, for `future_seq`, none: a well-formed message that
no window may accept).

Payloads of 64 KiB or more (a 10^6-element msgpack array, an oversize payload)
are sent once every HEAVY_EVERY messages of a key: they test the same rule each
time and would otherwise turn a CPU test into a bandwidth test.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from functools import partial
from typing import Any

import msgpack
import numpy as np

from ohsn_common import messages as m

CATEGORIES = (
    "deep_nesting", "huge_ints", "big_arrays", "wrong_types", "unknown_schema", "nonfinite",
    "out_of_range", "future_seq", "garbage", "oversize",
)  # fmt: skip
VALID = ("future_seq",)  # well-formed: windows, not the decoder, must refuse these
HEAVY_EVERY = 500


EXAMPLES: dict[str, dict[str, Any]] = {
    "Tracks": {"t": 1.0, "ids": np.arange(3), "pos": np.ones((3, 2)), "vel": np.zeros((3, 2))},
    "Odometry": {"t": 1.0, "x": 1.0, "y": 2.0, "theta": 0.1, "v": 0.5, "omega": 0.0},
    "Goal": {"x": 3.0, "y": -1.0, "ttl_s": 2.0},
    "CoopProbs": {"t": 1.0, "tracks_seq": 4, "ids": np.arange(2), "p": np.array([0.1, 0.9])},
    "Horizon": {"t": 1.0, "tracks_seq": 4, "h": 7},
    "VelocityCmd": {"t": 1.0, "tracks_seq": 4, "v": 0.4, "omega": -0.2, "mode": "nominal"},
    "MpcPlan": {"t": 1.0, "tracks_seq": 4, "plan": np.zeros((8, 3)), "h": 7, "solve_ms": 0.6,
                "ok": True, "fallback": "", "mode": "nominal"},
    "Heartbeat": {"service": "fuzz", "state": "running", "counters": {"rejected": 0}},
    "EpisodeEvent": {"t": 3.0, "event": "end", "scenario": "mid", "seed": 0, "index": 1,
                     "outcome": "success", "metrics": {"time_s": 11.5}},
    "SimTruth": {"t": 1.0, "ids": np.arange(2), "pos": np.zeros((2, 2)), "vel": np.zeros((2, 2)),
                 "cooperative": np.array([True, False]), "present": np.array([True, True])},
    "Map": {"t": 1.0, "map_id": "0123456789abcdef", "cx": 0.0, "cy": 0.0, "radius": 20.0,
            "complete": True, "segments": np.array([[0.0, 1.0, 5.0, 1.0], [0.0, -1.0, 5.0, -1.0]])},
    "Route": {"points": np.array([[0.0, 0.0], [2.0, 1.0], [4.0, 0.0]]), "ttl_s": 2.0},
}  # fmt: skip

_HOLE = "\x00hole\x00"  # stands for a value spliced in as raw msgpack bytes


def _pack(obj: Any, hole: bytes | None = None) -> bytes:
    raw = msgpack.packb(obj, use_bin_type=True)
    return raw if hole is None else raw.replace(msgpack.packb(_HOLE), hole, 1)


Maker = Callable[[], bytes]


def _decodes(payload: bytes, schema: m.Schema) -> bool:
    try:
        m.decode(payload, schema)
    except m.DecodeError:
        return False
    return True


class Hostile:
    """Hostile payloads for one schema's key, by category and index (deterministic)."""

    def __init__(self, schema: m.Schema, seed: int = 0, source: str = "fuzz") -> None:
        self.schema = schema
        self.rng = np.random.default_rng(seed)
        good = m.encode(schema, EXAMPLES[schema.name], 1, time.time_ns(), source)
        self.good = good
        self.wire = msgpack.unpackb(good, raw=False)
        self._cache: dict[tuple[str, bool, int], bytes] = {}
        self._variants: dict[tuple[str, bool], list[Maker]] = {}

    def fields(self, kind: str | None = None) -> list[m.Field]:
        return [f for f in self.schema.fields if kind is None or f.kind == kind]

    def _with(self, where: str, name: str, value: Any, hole: bytes | None = None) -> bytes:
        w = copy.deepcopy(self.wire)
        w[where][name] = value
        return _pack(w, hole)

    def payload(self, category: str, i: int) -> bytes:
        heavy = i % HEAVY_EVERY < len(CATEGORIES)  # once per category every HEAVY_EVERY
        if category == "future_seq":
            return self._future(i)  # distinct every time: the tables must not grow
        key = (category, heavy, i)
        variants = self._variants.get(key[:2])
        if variants is None:
            variants = self._variants[key[:2]] = getattr(self, f"_{category}")(heavy)
        key = (category, heavy, i % len(variants))
        if key not in self._cache:
            p = variants[key[2]]()
            if _decodes(p, self.schema):  # e.g. a bit flip that landed in a float's mantissa
                p = self.good[:-1]
            self._cache[key] = p
        return self._cache[key]

    # Each category: a list of payload makers (called once each, then cached).
    def _deep_nesting(self, heavy: bool):
        def nested(depth: int, where: str, name: str):
            return lambda: self._with(where, name, _HOLE, b"\x91" * depth + b"\x00")

        body = self.fields()[0].name
        return [nested(1000, "header", "seq"), nested(64, "body", body),
                nested(5000, "header", "stamp_ns"), nested(10, "header", "schema")]  # fmt: skip

    def _huge_ints(self, heavy: bool):
        out: list[Maker] = [lambda: self._with("header", "seq", 2**64 - 1),
               lambda: self._with("header", "stamp_ns", -(2**63)),
               lambda: self._with("header", "seq", -1)]  # fmt: skip
        for f in self.fields("int") + self.fields("float"):
            out.append(partial(self._with, "body", f.name, 2**64 - 1))
            out.append(partial(self._with, "body", f.name, -(2**63)))
        for f in self.fields("array"):
            shape = [2**64 - 1, *self.wire["body"][f.name]["shape"][1:]]
            out.append(partial(self._with, "body", f.name, dict(
                self.wire["body"][f.name], shape=shape)))  # fmt: skip
        return out

    def _big_arrays(self, heavy: bool):
        name = self.fields()[0].name
        million = (10**6).to_bytes(4, "big")
        if heavy:  # a real msgpack array of a million elements (1 MB)
            return [lambda: self._with("body", name, _HOLE, b"\xdd" + million + b"\x00" * 10**6)]
        out: list[Maker] = [lambda: self._with("body", name, _HOLE, b"\xdd" + million),  # claimed, not sent
               lambda: self._with("body", name, _HOLE, b"\xdf" + million)]  # fmt: skip
        for f in self.fields("array"):
            shape = [10**6, *self.wire["body"][f.name]["shape"][1:]]
            out.append(partial(self._with, "body", f.name, dict(
                self.wire["body"][f.name], shape=shape)))  # fmt: skip
        return out

    def _wrong_types(self, heavy: bool):
        out: list[Maker] = [lambda: _pack(["header", "body"]),
               lambda: _pack({"header": self.wire["header"], "body": [1, 2, 3]}),
               lambda: self._with("header", "seq", "7"),
               lambda: self._with("header", "source", ["x"] * 5),
               lambda: self._with("header", "frame", "w" * 1000),
               lambda: self._with("header", "schema", 42)]  # fmt: skip
        wrong = ("soon", [1.0], {"a": 1}, None, True, b"\x00\x01", 1.5)
        for f in self.fields():
            for j, v in enumerate(wrong):
                if (f.kind, j) in (("float", 6), ("bool", 4), ("str", 0)):
                    continue  # a float is a float, a bool a bool, a string a string
                out.append(partial(self._with, "body", f.name, v))
        for f in self.fields("array"):
            arr = self.wire["body"][f.name]
            out.append(partial(self._with, "body", f.name, dict(arr, dtype="<f4")))
            out.append(partial(self._with, "body", f.name, dict(arr, shape="n")))
            out.append(partial(self._with, "body", f.name, dict(arr, bytes=b"\x07")))
        return out

    def _unknown_schema(self, heavy: bool):
        name = self.schema.name
        other = m.GOAL if self.schema is not m.GOAL else m.HORIZON
        return [lambda: self._with("header", "schema", f"ohsn.{name}/99"),
                lambda: self._with("header", "schema", f"ohsn.{name}/0"),
                lambda: self._with("header", "schema", "ohsn.Nope/1"),
                lambda: self._with("header", "schema", "\x1b[31mohsn.Tracks/1\x1b[0m"),
                lambda: self._with("header", "schema", ""),
                lambda: m.encode(other, EXAMPLES[other.name], 0, 0, "fuzz")]  # fmt: skip

    def _nonfinite(self, heavy: bool):
        out: list[Maker] = []
        for f in self.fields("float"):
            for v in (math.nan, math.inf, -math.inf):
                out.append(partial(self._with, "body", f.name, v))
        for f in self.fields("array"):
            arr = self.wire["body"][f.name]
            if arr["dtype"] != "<f8" or not arr["bytes"]:
                continue
            a = np.frombuffer(arr["bytes"], "<f8").copy()
            for v in (math.nan, math.inf):
                b = a.copy()
                b[-1] = v
                out.append(partial(self._with, "body", f.name, dict(
                    arr, bytes=b.tobytes())))  # fmt: skip
        return out or self._wrong_types(heavy)

    def _out_of_range(self, heavy: bool):
        out: list[Maker] = []
        for f in self.fields("float") + self.fields("int"):
            for v in (f.lo, f.hi):
                if math.isfinite(v):
                    bad = v - 1 if f.kind == "int" else v - max(1.0, abs(v)) * 1e-3 - 1e-9
                    if v == f.hi:
                        bad = v + 1 if f.kind == "int" else v + max(1.0, abs(v)) * 1e-3 + 1e-9
                    out.append(partial(self._with, "body", f.name, bad))
            if f.name == "t":
                out.append(lambda: self._with("body", "t", 1e19))  # the recorder's old crash
        for f in self.fields("array"):
            arr = self.wire["body"][f.name]
            if arr["dtype"] != "<f8" or not arr["bytes"] or not math.isfinite(f.hi):
                continue
            a = np.frombuffer(arr["bytes"], "<f8").copy()
            a[0] = 1e20  # a person at x = 1e20 m (Stage I's old NaN)
            out.append(partial(self._with, "body", f.name, dict(
                arr, bytes=a.tobytes())))  # fmt: skip
        for f in self.fields("str"):
            if f.choices:
                out.append(partial(self._with, "body", f.name, "bogus"))
        return out or self._wrong_types(heavy)

    def _garbage(self, heavy: bool):
        rng = np.random.default_rng(int(self.rng.integers(1 << 30)))
        good = self.good
        out: list[Maker] = [lambda: b"", lambda: b"\xc1", lambda: good[: len(good) // 2], lambda: good + b"\x00",
               lambda: msgpack.packb("hello"), lambda: b"\xc7\x01\x05x",
               lambda: _pack({"header": 1, "body": 2})]  # fmt: skip
        for _ in range(16):
            noise = rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
            out.append(partial(bytes, noise))
        for _ in range(16):
            b = bytearray(good)
            for _ in range(int(rng.integers(1, 6))):
                b[int(rng.integers(len(b)))] = int(rng.integers(256))
            out.append(partial(bytes, bytes(b)))
        return out

    def _oversize(self, heavy: bool):
        if heavy:
            return [lambda: b"\x00" * (m.MAX_PAYLOAD_BYTES + 1)]
        return self._garbage(heavy)  # light stand-in between the heavy ones

    def _future(self, i: int) -> bytes:
        """Well-formed, plausible, and still refused: a Tracks / answer / command for a
        sequence number or time no genuine message will ever have."""
        s, body = self.schema, dict(self.wire["body"])
        header = dict(self.wire["header"], seq=10**15 + i)
        if "tracks_seq" in body:
            body["tracks_seq"] = 10**9 + i
        if "t" in body:  # odometry never at a Tracks' t: a pairable fake perception is an
            # impostor with the whole protocol right, which only access control can stop
            body["t"] = (3.5e9 if s is m.ODOMETRY else 3.0e9) + 0.25 * i
        if s is m.GOAL:  # stamped an hour ahead, or long expired
            header["stamp_ns"] = time.time_ns() + (3600 if i % 2 else -3600) * 10**9
        if s is m.HEARTBEAT:  # someone else's heartbeat on this key
            body["service"] = f"impostor{i % 7}"
        return _pack({"header": header, "body": body})
