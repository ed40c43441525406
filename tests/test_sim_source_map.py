"""The simulator publishes the world's walls as Map messages: a window at each episode start,
a new one when the robot has moved half its radius, the same one re-sent once a second; the
recorder draws a window once, and `ohsn replay` republishes the map like any other topic."""

from __future__ import annotations

import functools
import threading

import numpy as np
import pytest

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.maps.window import cut_window, map_id
from ohsn_common.sim.scenarios import SUITE_DIR, load_scenario, make_episode
from ohsn_common.state import Command
from services.sim_source import core
from services.sim_source.core import SimSource
from services.sim_source.loop import SimLoop
from tests.fake_runtime import FakeRuntime

DOORWAY = str(SUITE_DIR / "doorway.toml")


def _maps(outs) -> list[dict]:
    return [o.body for o in outs if o.topic is tp.MAP]


def test_each_episode_starts_with_its_walls_before_its_perception():
    sc = load_scenario(DOORWAY)
    src = SimSource(sc, 0, 0, 2)
    outs = src.begin()
    assert [o.topic for o in outs[:3]] == [tp.EPISODE, tp.MAP, tp.GOAL]
    (body,) = _maps(outs)
    walls = make_episode(sc, 0, 0).walls
    assert body["complete"] and body["map_id"] == map_id(walls) and body["t"] == 0.0
    np.testing.assert_array_equal(body["segments"], walls.segments)
    assert (body["cx"], body["cy"]) == tuple(src.world.robot.position)  # type: ignore[union-attr]
    m.decode(m.encode(m.MAP, body, 0, 0, "sim_source"), m.MAP)  # the codec accepts it
    # A complete map is never re-cut: the steps carry no Map until the next episode.
    assert not _maps(src.step(Command(1.0, 0.0)))


def test_random_rooms_send_each_episodes_own_map():
    sc = load_scenario(str(SUITE_DIR / "random_rooms.toml"))
    src = SimSource(sc, 0, 0, 2)
    first = _maps(src.begin())[0]
    outs: list = []
    while not any(o.topic is tp.EPISODE for o in outs):  # standing still until the time limit
        outs = src.step(Command(0.0, 0.0))
    assert [o.body["event"] for o in outs if o.topic is tp.EPISODE] == ["end", "start"]
    second = _maps(outs)[0]
    assert first["map_id"] != second["map_id"]
    assert second["map_id"] == map_id(make_episode(sc, 0, 1).walls)


def test_the_open_plane_sends_an_empty_map():
    src = SimSource(load_scenario("mid"), 0, 0, 1)
    (body,) = _maps(src.begin())
    assert body["segments"].shape == (0, 4) and body["complete"]
    m.decode(m.encode(m.MAP, body, 0, 0, "sim_source"), m.MAP)


def test_a_window_is_cut_again_once_the_robot_has_moved_half_its_radius(monkeypatch):
    # A 2 m window of at most 2 segments: the doorway's map no longer fits one message.
    monkeypatch.setattr(
        core, "cut_window", functools.partial(cut_window, radius=2.0, max_segments=2)
    )
    src = SimSource(load_scenario(DOORWAY), 0, 0, 1)
    (first,) = _maps(src.begin())
    assert not first["complete"] and first["segments"].shape[0] <= 2
    start = np.array([first["cx"], first["cy"]])
    cuts = []
    for _ in range(40):
        outs = src.step(Command(1.0, 0.0))
        if src.world is None:
            break
        if _maps(outs):
            assert outs[0].topic is tp.MAP  # ahead of the step's perception
            cuts.append((src.world.robot.position.copy(), _maps(outs)[0]))
    assert cuts, "the robot drove on but no new window was cut"
    pos, body = cuts[0]
    assert np.hypot(*(pos - start)) > 1.0  # half the radius
    np.testing.assert_allclose([body["cx"], body["cy"]], pos)


def test_the_loop_resends_the_window_once_a_second_even_while_waiting():
    rt = FakeRuntime("sim_source", until=3.5)
    sc = load_scenario(DOORWAY)
    loop = SimLoop(rt, SimSource(sc, 0, 0, 1), rt.robot_id, True, sc.dt)
    rt.alive_at(0.0, "mpc")
    rt.alive_at(0.1, "mpc", up=False)  # the simulation waits for it: no step, no new window
    loop.run(on_episode=lambda: None)
    sent = rt.published(tp.MAP, m.MAP)
    times = np.array([t for t, _ in sent])
    assert len(sent) == 4 and np.allclose(np.diff(times), 1.0, atol=0.01)
    assert len({msg["map_id"] for _, msg in sent}) == 1


def _map_body(x: float) -> dict:
    segs = np.array([[x, -1.0, x, 1.0], [x, 1.0, x + 2.0, 1.0]])
    return {"t": 0.0, "map_id": "0123456789abcdef", "cx": 0.0, "cy": 0.0, "radius": 20.0,
            "complete": True, "segments": segs}  # fmt: skip


def test_the_recorder_draws_a_window_once_and_replay_republishes_it(tmp_path):
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    from ohsn_common.recording import Recorder
    from ohsn_common.replay import read_raw, replay

    rec = Recorder(tmp_path / "run.rrd", "r1")
    bodies = [_map_body(0.0), _map_body(0.0), _map_body(3.0)]  # a re-send, then a new window
    for n, body in enumerate(bodies):
        rec.log(tp.key("r1", tp.MAP), m.encode(m.MAP, body, n, 0, "sim_source"), n)
    rec.close()
    drawn = []
    for chunk in RrdReader(str(tmp_path / "run.rrd")).stream():
        if chunk.entity_path == "/world/map/walls":
            col = chunk.to_record_batch().column("LineStrips2D:strips").to_pylist()
            drawn.extend(col)
    assert len(drawn) == 2  # the re-send added no row
    assert np.allclose(np.array(drawn[-1][0], float), [[3.0, -1.0], [3.0, 1.0]])
    assert len(read_raw(tmp_path / "run.rrd")) == 3  # every payload is kept raw

    class Bus:
        def __init__(self) -> None:
            self.put: list[tuple[str, bytes]] = []

        def is_alive(self, name: str) -> bool:
            return False

        def put_raw(self, key: str, payload: bytes) -> None:
            self.put.append((key, payload))

    bus = Bus()
    assert replay(tmp_path / "run.rrd", bus, "r2", None, 1000.0, threading.Event()) == 3
    assert [k for k, _ in bus.put] == [tp.key("r2", tp.MAP)] * 3
    got = m.decode(bus.put[-1][1], m.MAP)
    np.testing.assert_array_equal(got["segments"], bodies[-1]["segments"])


def test_an_episodes_first_window_is_drawn_from_its_start_even_when_it_comes_late(tmp_path):
    pytest.importorskip("rerun")
    import pyarrow as pa
    from rerun.chunk import RrdReader

    from ohsn_common.recording import Recorder

    rec = Recorder(tmp_path / "run.rrd", "r1")
    start = {"t": 0.0, "event": "start", "scenario": "x", "index": 0, "outcome": "",
             "metrics": {}, "seed": 0}  # fmt: skip
    rec.log(tp.key("r1", tp.EPISODE), m.encode(m.EPISODE, start, 0, 0, "sim_source"), 0)
    late = _map_body(0.0) | {"t": 1.5}  # the re-send a second and a half in
    rec.log(tp.key("r1", tp.MAP), m.encode(m.MAP, late, 1, 0, "sim_source"), 1)
    moved = _map_body(3.0) | {"t": 4.0}  # a new window later in the episode: at its own time
    rec.log(tp.key("r1", tp.MAP), m.encode(m.MAP, moved, 2, 0, "sim_source"), 2)
    rec.close()
    times = []
    for chunk in RrdReader(str(tmp_path / "run.rrd")).stream():
        if chunk.entity_path == "/world/map/walls":
            times += chunk.to_record_batch().column("sim_time").cast(pa.int64()).to_pylist()
    assert sorted(times) == [0, 4_000_000_000]
