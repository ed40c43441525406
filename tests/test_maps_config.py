"""The scenario's [map] table: read strictly into MapConfig, and no map changes no episode."""

import shutil
from pathlib import Path

import numpy as np
import pytest

from ohsn_common.errors import ConfigError
from ohsn_common.maps.config import MapConfig
from ohsn_common.maps.synthetic import write_map
from ohsn_common.sim.config import Scenario
from ohsn_common.sim.scenarios import (
    BUILTIN,
    make_episode,
    scenario_fingerprint,
    scenario_from_toml,
)

# The built-in scenarios' fingerprints before Scenario had a map (commit c377b16): the seeds
# of every open-plane episode hang on them.
BEFORE_MAPS = {
    "low": "44136fa355b3678a1146ad16f7e8649e94fb4fc21fe77e8310c060f61caaff8a",
    "mid": "4520bb5ef7c2e580069fd7268d668fc2ab22303d9d435eb30fea90c8bce72575",
    "high": "d4b57d682144de845a8cf041a685c38c5a9819532da4595a1caa325ac5080b8d",
}


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_nested_lists_are_read_into_the_tuple_types(tmp_path):
    sc = scenario_from_toml(
        write(
            tmp_path,
            "[map]\nsegments = [[0, 0, 1, 0.5]]\n"
            "polygons = [[[0, 0], [1, 0], [1, 1]], [[2, 2], [3, 3]]]\n",
        )
    )
    assert sc.map.segments == ((0.0, 0.0, 1.0, 0.5),)
    assert sc.map.polygons == (((0.0, 0.0), (1.0, 0.0), (1.0, 1.0)), ((2.0, 2.0), (3.0, 3.0)))
    assert all(isinstance(v, float) for v in sc.map.segments[0])
    assert not sc.map.empty


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ("segments = [[0, 0, 1]]", "segments[0]: expected [x0, y0, x1, y1]"),
        ("segments = [[0, 0, 0, 0]]", "segments[0]: both ends are the same point"),
        ("segments = [[0, 0, inf, 1]]", "must be finite"),
        ("segments = [[0, 'a', 1, 1]]", "map.segments[0][1]: expected a number"),
        ("polygons = [[[0, 0]]]", "polygons[0]: needs at least 2 vertices"),
        ("polygons = [[[0, 0, 1], [1, 1]]]", "polygons[0][0]: expected [x, y]"),
        ("polygons = [[[0, 0], [1, 1], [2, 2]]]", "polygons[0]: the vertices are collinear"),
        ("polygons = [[[0, 0], [1, 0], [1, 0], [0, 1]]]", "vertices 1 and 2 are the same"),
        ("polygons = [[[0, 0], [2, 2], [2, 0], [0, 1]]]", "edges 0 and 2 cross"),
        ("walls = []", "map.walls: unknown field"),
    ],
)
def test_a_bad_map_table_is_one_line_naming_the_field(tmp_path, table, message):
    with pytest.raises(ConfigError, match="map") as exc:
        scenario_from_toml(write(tmp_path, f"[map]\n{table}\n"))
    assert message in str(exc.value)
    assert "\n" not in str(exc.value)


def test_no_map_or_an_empty_map_keeps_every_episode(tmp_path):
    for name, sc in BUILTIN.items():
        assert scenario_fingerprint(sc) == BEFORE_MAPS[name]
    plain = scenario_from_toml(write(tmp_path, "[humans]\ncooperative = 3\n", "a.toml"))
    empty = scenario_from_toml(write(tmp_path, "[humans]\ncooperative = 3\n[map]\n", "b.toml"))
    assert empty.map == MapConfig() and empty.map.empty
    assert scenario_fingerprint(plain) == scenario_fingerprint(empty)
    a, b = make_episode(plain, 0, 2), make_episode(empty, 0, 2)
    assert np.array_equal(a.robot_start, b.robot_start) and np.array_equal(a.goal, b.goal)
    # ... and walls do change them.
    walled = scenario_from_toml(
        write(tmp_path, "[humans]\ncooperative = 3\n[map]\nsegments = [[9, 9, 9, 10]]\n")
    )
    assert scenario_fingerprint(walled) != scenario_fingerprint(plain)


def test_a_map_file_counts_by_its_content_not_its_path(tmp_path):
    img = np.full((20, 30), 254, np.uint8)
    img[5:8, 4:20] = 0
    write_map(tmp_path / "one", img, 0.1)
    s1 = scenario_from_toml(write(tmp_path / "one", '[map]\nfile = "map.yaml"\n'))
    assert Path(s1.map.file) == (tmp_path / "one" / "map.yaml").resolve()  # resolved
    # The same files elsewhere (and the scenario under another name): the same episodes.
    shutil.copytree(tmp_path / "one", tmp_path / "two")
    s2 = scenario_from_toml(write(tmp_path / "two", '[map]\nfile = "map.yaml"\n', "other.toml"))
    assert s1.map.file != s2.map.file
    assert scenario_fingerprint(s1) == scenario_fingerprint(s2)
    assert scenario_fingerprint(s1) != scenario_fingerprint(Scenario())
    # One pixel changed in the image: a different world.
    img[10, 10] = 0
    write_map(tmp_path / "two", img, 0.1)
    assert scenario_fingerprint(s1) != scenario_fingerprint(s2)
    # ... and so does the YAML.
    write_map(tmp_path / "one", img, 0.2)
    write_map(tmp_path / "two", img, 0.1)
    assert scenario_fingerprint(s1) != scenario_fingerprint(s2)
