"""Wire schemas: round trips, and hostile payloads rejected with a reason, never a crash."""

import contextlib
import math

import msgpack
import numpy as np
import pytest

from ohsn_common import messages as m
from ohsn_common import topics


def tracks(n=3):
    return {"t": 1.25, "ids": np.arange(n), "pos": np.random.default_rng(0).normal(size=(n, 2)),
            "vel": np.zeros((n, 2))}  # fmt: skip


def test_round_trip_preserves_bits():
    body = tracks()
    raw = m.encode(m.TRACKS, body, seq=7, stamp_ns=123, source="sim_source")
    msg = m.decode(raw, m.TRACKS)
    assert msg.header.seq == 7 and msg.header.schema == "ohsn.Tracks/1"
    np.testing.assert_array_equal(msg["pos"], body["pos"])  # float64 bit-exact
    assert msg["ids"].dtype == np.int64


def test_every_schema_round_trips_a_valid_example():
    """The examples the fuzzer builds its hostile traffic on: one per schema, each valid."""
    from ohsn_common.hostile import EXAMPLES

    assert set(EXAMPLES) == {s.name for s in m.SCHEMAS.values()}
    for s in m.SCHEMAS.values():
        msg = m.decode(m.encode(s, EXAMPLES[s.name], 0, 0, "test"))
        assert msg.header.schema == s.id


def good_wire():
    return msgpack.unpackb(m.encode(m.TRACKS, tracks(), 1, 1, "x"), raw=False)


def mutate(fn):
    w = good_wire()
    fn(w)
    return msgpack.packb(w, use_bin_type=True)


def nan_pos(w):
    a = np.frombuffer(w["body"]["pos"]["bytes"], "<f8").copy()
    a[0] = math.nan
    w["body"]["pos"]["bytes"] = a.tobytes()


@pytest.mark.parametrize(
    ("payload", "needle"),
    [
        (b"", "not msgpack"),
        (b"\xc1\xc1\xc1", "not msgpack"),
        (msgpack.packb([1, 2, 3]), "header"),
        (mutate(lambda w: w["header"].update(schema="ohsn.Tracks/2")), "unknown schema"),
        (mutate(lambda w: w["header"].update(schema="ohsn.Nope/1")), "unknown schema"),
        (mutate(lambda w: w["header"].update(seq=-1)), "header.seq"),
        (mutate(lambda w: w["header"].pop("frame")), "header"),
        (mutate(lambda w: w["body"].pop("vel")), "body must have"),
        (mutate(lambda w: w["body"].update(extra=1)), "body must have"),
        (mutate(lambda w: w["body"].update(t="soon")), "Tracks/1.t"),
        (mutate(lambda w: w["body"].update(t=float("inf"))), "finite"),
        (mutate(lambda w: w["body"].update(t=-1.0)), "outside"),
        (mutate(lambda w: w["body"]["pos"].update(dtype="<f4")), "dtype"),
        (mutate(lambda w: w["body"]["pos"].update(shape=[3, 3])), "dimension"),
        (mutate(lambda w: w["body"]["pos"].update(shape=[3, 2], bytes=b"\0" * 40)), "byte length"),
        (mutate(lambda w: w["body"]["vel"].update(shape=[2, 2], bytes=b"\0" * 32)), "disagrees"),
        (mutate(nan_pos), "NaN"),
        (
            mutate(
                lambda w: w["body"].update(ids={"dtype": "<i8", "shape": [10**6], "bytes": b""})
            ),
            "cap",
        ),
        (b"\x00" * (m.MAX_PAYLOAD_BYTES + 1), "exceeds"),
    ],
)
def test_bad_payloads_are_rejected_with_a_reason(payload, needle):
    with pytest.raises(m.DecodeError, match=needle):
        m.decode(payload, m.TRACKS)


def test_schema_on_the_wrong_key_is_rejected():
    raw = m.encode(m.GOAL, {"x": 0.0, "y": 0.0, "ttl_s": 1.0}, 0, 0, "x")
    with pytest.raises(m.DecodeError, match=r"expected ohsn\.Tracks/1"):
        m.decode(raw, m.TRACKS)


def test_encode_refuses_invalid_bodies():
    with pytest.raises(m.DecodeError):
        m.encode(
            m.COOP_PROBS,
            {"t": 0.0, "tracks_seq": 0, "ids": np.arange(2), "p": np.array([0.5, 1.5])},
            0,
            0,
            "x",
        )
    with pytest.raises(ValueError, match="missing"):
        m.encode(m.GOAL, {"x": 1.0}, 0, 0, "x")


def test_fuzzed_payloads_never_raise_anything_but_decode_error():
    rng = np.random.default_rng(0)
    good = m.encode(m.TRACKS, tracks(5), 3, 3, "fuzz")
    for _ in range(3000):
        b = bytearray(good)
        for _ in range(rng.integers(1, 6)):
            b[rng.integers(len(b))] = rng.integers(256)
        if rng.random() < 0.2:
            b = b[: rng.integers(len(b))]
        with contextlib.suppress(m.DecodeError):
            m.decode(bytes(b), m.TRACKS)


def test_keys():
    assert topics.key("r1", topics.TRACKS) == "ohsn/r1/perception/tracks"
    assert topics.topic_of("r1", "ohsn/r1/health/mpc") is topics.HEALTH
    assert topics.topic_of("r1", "ohsn/r2/goal") is None
    with pytest.raises(ValueError):
        topics.key("bad/id", topics.GOAL)


def test_protocol_document_is_current():
    from pathlib import Path

    from services.protocol_doc import protocol_markdown

    doc = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"
    assert doc.read_text() == protocol_markdown(), (
        "regenerate: python -m services.protocol_doc > docs/protocol.md"
    )


# -- hostile categories (issue 11): each is a DecodeError with a short, value-free reason --------


def splice(w, where, name, raw: bytes) -> bytes:
    """The message `w` with w[where][name] replaced by raw msgpack bytes (msgpack-python itself
    refuses to pack a structure as deep as an attacker's)."""
    w = dict(w, **{where: dict(w[where], **{name: "\0hole\0"})})
    return msgpack.packb(w, use_bin_type=True).replace(msgpack.packb("\0hole\0"), raw, 1)


@pytest.mark.parametrize("depth", [5, 1000, 100_000])
@pytest.mark.parametrize(("where", "name"), [("header", "seq"), ("body", "t"), ("body", "pos")])
def test_deep_nesting_is_rejected_before_anything_looks_at_it(depth, where, name):
    payload = splice(good_wire(), where, name, b"\x91" * depth + b"\x00")
    with pytest.raises(m.DecodeError, match="nested deeper") as info:
        m.decode(payload, m.TRACKS)
    assert len(str(info.value)) < 120


def test_deep_nesting_on_every_schema_is_rejected():
    for s in m.SCHEMAS.values():
        first = s.fields[0].name
        w = msgpack.unpackb(m.encode(s, EXAMPLE_BODIES[s.name], 0, 0, "x"), raw=False)
        with pytest.raises(m.DecodeError, match="nested deeper"):
            m.decode(splice(w, "body", first, b"\x91" * 1000 + b"\x00"), s)


@pytest.mark.parametrize(
    "payload",
    [
        b"\xdd" + (10**6).to_bytes(4, "big") + b"\x00" * 10**6,  # a real 10^6-element array
        b"\xdd\xff\xff\xff\xff",  # a claimed 4-billion-element array
        b"\xdf" + (10**6).to_bytes(4, "big"),  # a claimed 10^6-entry map
        b"\x81\xa1a" + b"\x9f" * 4 + b"\x00" * 2000,  # many small objects
    ],
)
def test_huge_containers_cost_at_most_max_objects_steps(payload):
    with pytest.raises(m.DecodeError, match=r"objects|nested|truncated"):
        m.decode(payload, m.TRACKS)


def test_a_million_element_array_field_is_rejected():
    w = good_wire()
    raw = b"\xdd" + (10**6).to_bytes(4, "big") + b"\x00" * 10**6
    with pytest.raises(m.DecodeError, match="objects"):
        m.decode(splice(w, "body", "ids", raw), m.TRACKS)


@pytest.mark.parametrize(
    ("where", "name", "value"),
    [
        ("header", "seq", 2**64 - 1),
        ("header", "seq", -(2**63)),
        ("header", "stamp_ns", 2**64 - 1),
        ("body", "t", 2**64 - 1),
        ("body", "t", -(2**63)),
    ],
)
def test_huge_integers_are_range_checked(where, name, value):
    w = good_wire()
    w[where][name] = value
    with pytest.raises(m.DecodeError, match="outside") as info:
        m.decode(msgpack.packb(w, use_bin_type=True), m.TRACKS)
    assert len(str(info.value)) < 120


def test_huge_dimensions_and_int_fields():
    w = good_wire()
    w["body"]["pos"] = dict(w["body"]["pos"], shape=[2**64 - 1, 2])
    with pytest.raises(m.DecodeError, match="cap"):
        m.decode(msgpack.packb(w, use_bin_type=True), m.TRACKS)
    h = msgpack.unpackb(m.encode(m.HORIZON, EXAMPLE_BODIES["Horizon"], 0, 0, "x"), raw=False)
    for v in (2**64 - 1, -(2**63), 10**6):
        h["body"]["h"] = v
        with pytest.raises(m.DecodeError, match="outside"):
            m.decode(msgpack.packb(h), m.HORIZON)


@pytest.mark.parametrize("value", ["soon", [1.0], {"a": 1}, None, True, b"\x00", [[[[[[1]]]]]]])
def test_wrong_types_are_named_not_quoted(value):
    w = good_wire()
    w["body"]["t"] = value
    with pytest.raises(m.DecodeError) as info:
        m.decode(msgpack.packb(w, use_bin_type=True), m.TRACKS)
    assert "soon" not in str(info.value) and len(str(info.value)) < 120


def test_unknown_schema_names_are_sanitised():
    w = good_wire()
    w["header"]["schema"] = "\x1b[31mohsn.Tracks/1\x1b[0m" + "x" * 100
    with pytest.raises(m.DecodeError, match="unknown schema") as info:
        m.decode(msgpack.packb(w), m.TRACKS)
    assert "\x1b" not in str(info.value) and len(str(info.value)) < 160


def test_extension_types_booleans_and_trailing_bytes():
    good = m.encode(m.TRACKS, tracks(), 1, 1, "x")
    with pytest.raises(m.DecodeError):
        m.decode(good + b"\x00", m.TRACKS)
    with pytest.raises(m.DecodeError, match="extension"):
        m.decode(splice(good_wire(), "body", "t", b"\xd6\xff\x00\x00\x00\x00"), m.TRACKS)
    truth = dict(EXAMPLE_BODIES["SimTruth"])
    w = msgpack.unpackb(m.encode(m.SIM_TRUTH, truth, 0, 0, "x"), raw=False)
    w["body"]["present"] = dict(w["body"]["present"], bytes=b"\x01\x07")
    with pytest.raises(m.DecodeError, match="0 or 1"):
        m.decode(msgpack.packb(w, use_bin_type=True), m.SIM_TRUTH)


@pytest.mark.parametrize(
    ("schema", "field", "value"),
    [
        ("Tracks", "t", 1e19),  # the recorder's OverflowError in set_time
        ("EpisodeEvent", "t", 1e19),
        ("Tracks", "t", -0.5),
        ("Odometry", "x", 2e5),
        ("Odometry", "v", 25.0),
        ("Odometry", "theta", 1e6),
        ("Goal", "ttl_s", 1e9),
        ("Goal", "ttl_s", 0.0),
        ("Goal", "y", -1e20),
        ("VelocityCmd", "v", 10.0),  # ten times the robot's limit
        ("VelocityCmd", "v", -0.6),
        ("VelocityCmd", "omega", 20.0),
        ("Horizon", "h", 0),
        ("MpcPlan", "solve_ms", -1.0),
        ("EpisodeEvent", "index", -1),
    ],
)
def test_out_of_range_values_in_well_formed_messages(schema, field, value):
    s = next(x for x in m.SCHEMAS.values() if x.name == schema)
    w = msgpack.unpackb(m.encode(s, EXAMPLE_BODIES[schema], 0, 0, "x"), raw=False)
    w["body"][field] = value
    with pytest.raises(m.DecodeError, match="outside"):
        m.decode(msgpack.packb(w, use_bin_type=True), s)


@pytest.mark.parametrize(("name", "bad"), [("pos", 1e20), ("vel", 30.0), ("pos", -1e6)])
def test_out_of_range_array_values(name, bad):
    body = tracks()
    body[name] = body[name].copy()
    body[name][0, 0] = bad
    with pytest.raises(m.DecodeError, match="outside"):
        m.encode(m.TRACKS, body, 0, 0, "x")  # encode validates: a service never sends it either


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_scalars(value):
    w = good_wire()
    w["body"]["t"] = value
    with pytest.raises(m.DecodeError, match="finite"):
        m.decode(msgpack.packb(w), m.TRACKS)


def test_encode_of_an_unrepresentable_integer_is_a_decode_error():
    with pytest.raises(m.DecodeError, match="cannot encode"):
        m.encode(m.HORIZON, {"t": 0.0, "tracks_seq": 2**70, "h": 3}, 0, 0, "x")


def test_every_fuzz_payload_is_rejected_or_well_formed():
    """The payloads of `ohsn fuzz`, all categories, every key: DecodeError or a valid message
    (only the `future_seq` category is meant to be valid), never another exception."""
    from ohsn_common import fuzz, hostile

    for name, topic in fuzz.fuzz_topics():
        h = hostile.Hostile(topic.schema, 1)
        for i in range(1, 2 * hostile.HEAVY_EVERY + 2):
            cat = hostile.CATEGORIES[i % len(hostile.CATEGORIES)]
            try:
                m.decode(h.payload(cat, i), topic.schema)
            except m.DecodeError:
                assert cat not in hostile.VALID, (name, cat, i)
            else:
                assert cat in hostile.VALID, (name, cat, i)


EXAMPLE_BODIES = {
    "Odometry": {"t": 0.0, "x": 1.0, "y": 2.0, "theta": 0.1, "v": 0.5, "omega": 0.0},
    "Goal": {"x": 3.0, "y": -1.0, "ttl_s": 2.0},
    "Horizon": {"t": 0.0, "tracks_seq": 4, "h": 7},
    "VelocityCmd": {"t": 0.0, "tracks_seq": 4, "v": 0.4, "omega": -0.2, "mode": "nominal"},
    "MpcPlan": {"t": 0.0, "tracks_seq": 4, "plan": np.zeros((8, 3)), "h": 7, "solve_ms": 0.6,
                "ok": True, "fallback": "", "mode": "nominal"},
    "EpisodeEvent": {"t": 3.0, "event": "end", "scenario": "mid", "seed": 0, "index": 1,
                     "outcome": "success", "metrics": {"time_s": 11.5}},
    "SimTruth": {"t": 0.0, "ids": np.arange(2), "pos": np.zeros((2, 2)), "vel": np.zeros((2, 2)),
                 "cooperative": np.array([True, False]), "present": np.array([True, True])},
    "Tracks": tracks(),
    "CoopProbs": {"t": 0.0, "tracks_seq": 4, "ids": np.arange(2), "p": np.array([0.1, 0.9])},
    "Heartbeat": {"service": "mpc", "state": "running", "counters": {"rejected": 0}},
    "Map": {"t": 0.0, "map_id": "0123456789abcdef", "cx": 1.0, "cy": 2.0, "radius": 20.0,
            "complete": False, "segments": np.zeros((3, 4))},
    "Route": {"points": np.array([[0.0, 0.0], [1.0, 1.0]]), "ttl_s": 5.0},
}  # fmt: skip


def test_every_counter_a_service_uses_is_documented():
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    used = set()
    for f in [*root.glob("services/**/*.py"), root / "services" / "common.py"]:
        used |= set(re.findall(r"count\(\s*\"([a-z_]+)\"", f.read_text()))
    used |= {"clamped", "nonfinite_outputs"}  # MpcNode's Decision.note, counted by name
    assert used and used <= set(m.COUNTERS), sorted(used - set(m.COUNTERS))
    assert {"received", "rejected", "out_of_window", "inbox_dropped", "rss_kb"} <= set(m.COUNTERS)
