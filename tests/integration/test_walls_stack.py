"""`ohsn up local --scenario doorway` (lockstep): the walled world through the real processes is
the in-process run pose by pose, its walls reach the bus as Map messages, and its recording
draws them (issue 21, item 7)."""

from __future__ import annotations

import json

import numpy as np

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.maps.window import map_id
from ohsn_common.sim.scenarios import SUITE_DIR, load_scenario, make_episode
from tests.integration.stack import Launched
from tests.integration.test_stack import assert_equals_in_process


def test_ohsn_up_in_the_doorway_equals_the_in_process_run_and_records_its_walls(tmp_path):
    from rerun.chunk import RrdReader

    up = Launched(tmp_path, "lockstep", "itwalls", "--scenario", "doorway",
                  "--episodes", "1", "--seed", "0", "--fixed-horizon", "6")  # fmt: skip
    odom_key, map_key = tp.key(up.robot_id, tp.ODOM), tp.key(up.robot_id, tp.MAP)
    try:
        probe, inbox = up.bus()
        probe.subscribe([odom_key, map_key], inbox)
        assert up.proc.wait(300) == 0, up.log()[-3000:]
        received = inbox.pop_all()
        probe.close()
    finally:
        up.close()
    assert "from the scenario doorway" in up.log()
    odom = [m.decode(r.payload, m.ODOMETRY) for r in received if r.key == odom_key]
    maps = [m.decode(r.payload, m.MAP) for r in received if r.key == map_key]
    d = json.loads((up.run_dir() / "results.json").read_text())["episodes"][0]

    sc = load_scenario(str(SUITE_DIR / "doorway.toml"))
    episode = make_episode(sc, 0, 0)
    assert_equals_in_process(d, odom, sc, episode)

    # The walls on the bus: the episode's own, whole (re-sent once a second: the episode takes
    # about a second of wall time here, so one or two; tests/test_sim_source_map.py times them).
    walls = episode.walls.segments
    assert maps, "no Map message"
    print(
        f"{len(maps)} Map messages (seq {[msg.header.seq for msg in maps]}) in {d['steps']} steps"
    )
    for msg in maps:
        assert msg["complete"] and msg["map_id"] == map_id(episode.walls)
        np.testing.assert_array_equal(msg["segments"], walls)

    # ... and in the recording, as the world view's walls.
    (recording,) = (tmp_path / "recordings").glob("*.rrd")
    strips = []
    for chunk in RrdReader(str(recording)).stream():
        if chunk.entity_path == "/world/map/walls":
            strips += chunk.to_record_batch().column("LineStrips2D:strips").to_pylist()
    assert strips, "the recording has no walls"
    np.testing.assert_allclose(np.array(strips[-1], float).reshape(-1, 4), walls)
    # ... and as raw payloads, which `ohsn replay` republishes (map/walls is no control topic):
    # a replayed walled run has its walls.
    from ohsn_common.replay import read_raw

    raw_maps = [m.decode(p, m.MAP) for _, k, p in read_raw(recording) if k == map_key]
    assert raw_maps and all(msg["map_id"] == map_id(episode.walls) for msg in raw_maps)
    np.testing.assert_array_equal(raw_maps[0]["segments"], walls)
