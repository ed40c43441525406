"""The blueprint of a recording: its views show the entities the recorder writes."""

from __future__ import annotations

import numpy as np
import pytest

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.recording_view import SENSING_RANGE, arena_half, blueprint, sensing_circle
from ohsn_common.sim.config import SensorConfig

rrb = pytest.importorskip("rerun.blueprint")


def _views(container) -> list:
    """Every view under a container, depth first."""
    out = []
    for part in container.contents:
        out.extend(_views(part) if hasattr(part, "kind") else [part])
    return out


def test_the_world_view_is_large_and_the_plots_and_logs_sit_beside_it():
    bp = blueprint()
    root = bp.root_container
    assert isinstance(root, rrb.Horizontal)
    world, side = root.contents
    assert isinstance(world, rrb.Spatial2DView)
    assert (world.origin, world.contents) == ("/", "/world/**")  # "/": the y flip on /world applies
    assert root.column_shares[0] > root.column_shares[1]
    kinds = [(type(v).__name__, v.origin) for v in _views(side)]
    assert kinds == [("TimeSeriesView", "plots/horizon"), ("TimeSeriesView", "plots/solve_ms"),
                     ("TimeSeriesView", "plots/speed"), ("TextLogView", "log/episodes"),
                     ("TextLogView", "log")]  # fmt: skip
    assert _views(side)[-1].contents == ["/log/mpc_mode", "/log/health"]
    assert bp.time_panel.timeline == "sim_time"


def test_the_world_view_bounds_hold_the_arena():
    bounds = blueprint().root_container.contents[0].properties["VisualBounds2D"]
    a = arena_half()
    assert a > 9.0  # the spawn circle (6√2 m) plus jitter and a body
    assert bounds.range.as_arrow_array().to_pylist() == [{"x_range": [-a, a], "y_range": [-a, a]}]
    custom = blueprint(half=20.0).root_container.contents[0].properties["VisualBounds2D"]
    assert custom.range.as_arrow_array().to_pylist()[0]["x_range"] == [-20.0, 20.0]


def test_the_sensing_circle_is_the_sensor_range_around_the_robot():
    assert SensorConfig().range == SENSING_RANGE
    ring = sensing_circle(1.0, -2.0)
    assert np.allclose(np.hypot(ring[:, 0] - 1.0, ring[:, 1] + 2.0), SENSING_RANGE)
    assert np.allclose(ring[0], ring[-1])  # closed


def test_every_segment_opens_with_the_blueprint(tmp_path):
    from rerun.chunk import RrdReader

    from ohsn_common.recording import SegmentedRecorder
    from ohsn_common.replay import read_raw

    rec = SegmentedRecorder(tmp_path / "run.rrd", "r1", segment_rows=1)
    odom = {"t": 1.0, "x": 1.0, "y": 2.0, "theta": 0.0, "v": 0.5, "omega": 0.0}
    for k in range(2):
        rec.log_many([(tp.key("r1", tp.ODOM), m.encode(m.ODOMETRY, odom, k, 0, "x"), k)])
    rec.close()
    assert len(rec.paths) == 2
    for path in rec.paths:
        reader = RrdReader(str(path))
        (store,) = reader.blueprints()
        entities = {c.entity_path for c in reader.stream(store=store)}
        assert {"/viewport", "/time_panel"} <= entities
        data = {c.entity_path: c for c in reader.stream()}
        assert {"/world/robot/sensing", "/plots/speed"} <= data.keys()
        flip = data["/world"].to_record_batch().column("Transform3D:scale").to_pylist()
        assert data["/world"].is_static and flip == [[[1.0, -1.0, 1.0]]]
        assert len(read_raw(path)) == 1  # the blueprint is not mistaken for recorded messages


def test_each_simulated_episode_follows_the_one_before_on_sim_time(tmp_path):
    import pyarrow as pa
    from rerun.chunk import RrdReader

    from ohsn_common.recording import Recorder

    rec = Recorder(tmp_path / "run.rrd", "r1")
    episode = {"scenario": "mid", "seed": 0, "outcome": "", "metrics": {}}
    rows = []
    for index, steps in enumerate((3, 2)):
        event = {**episode, "t": 0.0, "event": "start", "index": index}
        rows.append((tp.EPISODE, m.EPISODE, event))
        for k in range(steps):  # the simulator's t restarts at 0 in every episode
            odom = {"t": 0.25 * k, "x": 0.0, "y": 0.0, "theta": 0.0, "v": 0.5, "omega": 0.0}
            rows.append((tp.ODOM, m.ODOMETRY, odom))
    rows.append((tp.EPISODE, m.EPISODE, {**episode, "t": 0.0, "event": "done", "index": 1}))
    for n, (topic, schema, body) in enumerate(rows):
        rec.log(tp.key("r1", topic), m.encode(schema, body, n, 0, "x"), n)
    rec.close()
    times: dict[str, list[float]] = {}
    for chunk in RrdReader(str(tmp_path / "run.rrd")).stream():
        if chunk.entity_path in ("/plots/speed", "/log/episodes"):
            col = chunk.to_record_batch().column("sim_time").cast(pa.int64()).to_pylist()
            times.setdefault(chunk.entity_path, []).extend(t / 1e9 for t in col)
    assert sorted(times["/plots/speed"]) == [0.0, 0.25, 0.5, 0.5, 0.75]
    assert sorted(times["/log/episodes"]) == [0.0, 0.5, 0.75]  # start, start, done


def test_a_flood_of_episode_starts_never_costs_a_recorded_message(tmp_path):
    """Each start moves sim_time past the last t: a peer's starts at t = T_MAX once overflowed
    the timeline and the whole batch, raw rows included, was lost."""
    from ohsn_common.recording import SIM_TIME_MAX_S, Recorder
    from ohsn_common.replay import read_raw

    rec = Recorder(tmp_path / "run.rrd", "r1")
    start = {"scenario": "x", "seed": 0, "outcome": "", "metrics": {}, "event": "start",
             "index": 0, "t": m.T_MAX_S}  # fmt: skip
    items = [(tp.key("r1", tp.EPISODE), m.encode(m.EPISODE, start, k, 0, "x"), k) for k in range(8)]
    assert rec.log_many(items) == (8, 0, 0)
    assert rec._t_end <= SIM_TIME_MAX_S
    rec.close()
    assert len(read_raw(tmp_path / "run.rrd")) == 8
