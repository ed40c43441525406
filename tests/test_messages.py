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
    raw = m.encode(m.TRACKS, body, seq=7, stamp_ns=123, source="perception")
    msg = m.decode(raw, m.TRACKS)
    assert msg.header.seq == 7 and msg.header.schema == "ohsn.Tracks/1"
    np.testing.assert_array_equal(msg["pos"], body["pos"])  # float64 bit-exact
    assert msg["ids"].dtype == np.int64


def test_every_schema_round_trips_a_valid_example():
    examples = {
        "Odometry": {"t": 0.0, "x": 1.0, "y": 2.0, "theta": 0.1, "v": 0.5, "omega": 0.0},
        "Goal": {"x": 3.0, "y": -1.0, "ttl_s": 2.0},
        "CoopProbs": {"t": 0.0, "tracks_seq": 4, "ids": np.arange(2), "p": np.array([0.1, 0.9])},
        "Horizon": {"t": 0.0, "tracks_seq": 4, "h": 7},
        "VelocityCmd": {"t": 0.0, "tracks_seq": 4, "v": 0.4, "omega": -0.2, "mode": "nominal"},
        "MpcPlan": {"t": 0.0, "tracks_seq": 4, "plan": np.zeros((8, 3)), "h": 7, "solve_ms": 0.6,
                    "ok": True, "fallback": "", "mode": "nominal"},
        "Heartbeat": {"service": "mpc", "state": "running", "counters": {"rejected": 0, "handled": 12}},
        "EpisodeEvent": {"t": 3.0, "event": "end", "scenario": "mid", "seed": 0, "index": 1,
                         "outcome": "success", "metrics": {"time_s": 11.5}},
        "SimTruth": {"t": 0.0, "ids": np.arange(2), "pos": np.zeros((2, 2)), "vel": np.zeros((2, 2)),
                     "cooperative": np.array([True, False]), "present": np.array([True, True])},
        "Tracks": tracks(0),
    }  # fmt: skip
    assert set(examples) == {s.name for s in m.SCHEMAS.values()}
    for s in m.SCHEMAS.values():
        msg = m.decode(m.encode(s, examples[s.name], 0, 0, "test"))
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

    doc = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"
    assert doc.read_text() == m.protocol_markdown(), (
        "regenerate: python -m ohsn_common.messages > docs/protocol.md"
    )
