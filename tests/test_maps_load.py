"""From a [map] table or a ROS map_server map to Walls and an occupancy grid: the geometry
lands where the cells are, both representations agree, and every bad file is one line."""

import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy.ndimage import distance_transform_edt

from ohsn_common.errors import ConfigError
from ohsn_common.maps.config import MapConfig
from ohsn_common.maps.geometry import EMPTY_WALLS, points_wall_distance, sight_blocked
from ohsn_common.maps.load import free_at, grid_of, load_map, not_free_message, walls_of
from ohsn_common.maps.synthetic import FREE, OCCUPIED, UNKNOWN, building_image, write_map
from ohsn_common.sim.scenarios import load_scenario

RES = 0.1


def area2(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def block_map(tmp_path: Path, origin=(1.0, 2.0, 0.0), **kw) -> Path:
    """A 40 x 30-cell free map with one 5 x 10-cell block in the image's top rows."""
    img = np.full((30, 40), FREE, np.uint8)
    img[2:7, 10:20] = OCCUPIED  # image rows 2..6 = grid rows 23..27 (row 0 is the top)
    return write_map(tmp_path, img, RES, origin, **kw)


def test_an_empty_table_is_the_open_plane_and_walls_are_cached_by_content():
    assert walls_of(MapConfig()) is EMPTY_WALLS
    cfg = MapConfig(segments=((0.0, 0.0, 1.0, 0.0),))
    assert walls_of(cfg) is walls_of(MapConfig(segments=((0.0, 0.0, 1.0, 0.0),)))


def test_table_polygons_are_solid_counter_clockwise_and_their_edges_are_walls():
    cw_square = ((0.0, 0.0), (0.0, 1.0), (1.0, 1.0), (1.0, 0.0))
    cfg = MapConfig(
        segments=((5.0, 5.0, 6.0, 5.0),), polygons=(cw_square, ((3.0, 0.0), (3.0, 2.0)))
    )
    w = walls_of(cfg)
    assert len(w.polygons) == 2 and area2(w.polygons[0]) > 0  # turned counter-clockwise
    assert w.segments.shape == (1 + 4 + 1, 4)  # the segment, the square's 4 edges, the 2-gon
    assert not free_at(w, np.array([0.5, 0.5]), 0.1)  # inside the solid square
    assert free_at(w, np.array([2.0, 0.5]), 0.5)
    assert not free_at(w, np.array([2.0, 0.5]), 1.01)  # the square is 1 m away
    assert not free_at(w, np.array([3.0, 1.0]), 0.2)  # on the two-vertex wall


def test_the_map_lands_where_its_cells_are_in_nav2_row_order(tmp_path):
    grid, walls = load_map(block_map(tmp_path))
    assert grid.free.shape == (30, 40)
    assert not grid.free[25, 15] and grid.free[5, 15]  # the block is near the TOP (large y)
    # The block's cells span x in 1 + [1.0, 2.0], y in 2 + [2.3, 2.8]; the map 4 x 3 m.
    block = [p for p in walls.polygons if area2(p) > 0]
    frame = [p for p in walls.polygons if area2(p) < 0]
    assert len(block) == 1 and len(frame) == 1
    np.testing.assert_allclose(block[0].min(axis=0), [2.0, 4.3], atol=1e-9)
    np.testing.assert_allclose(block[0].max(axis=0), [3.0, 4.8], atol=1e-9)
    np.testing.assert_allclose(frame[0].min(axis=0), [1.0, 2.0], atol=0.75 * RES)
    np.testing.assert_allclose(frame[0].max(axis=0), [5.0, 5.0], atol=0.75 * RES)
    assert not free_at(walls, np.array([2.5, 4.5]), 0.0)
    assert not free_at(grid, np.array([2.5, 4.5]), 0.0)
    assert free_at(walls, np.array([2.5, 3.0]), 0.3) and free_at(grid, np.array([2.5, 3.0]), 0.3)
    # Outside the map is solid, for both.
    assert not free_at(walls, np.array([0.5, 3.0]), 0.0)
    assert not free_at(grid, np.array([0.5, 3.0]), 0.0)
    assert grid.distance(np.array([[0.0, 0.0]]))[0] == 0.0


def test_a_yawed_origin_turns_the_map(tmp_path):
    grid, walls = load_map(block_map(tmp_path, origin=(0.0, 0.0, math.pi / 2)))
    # Map x runs along world y, map y along world -x: block centre (1.5, 2.55) -> (-2.55, 1.5).
    p = np.array([-2.55, 1.5])
    assert not free_at(grid, p, 0.0) and not free_at(walls, p, 0.0)
    q = np.array([-1.0, 1.5])
    assert free_at(grid, q, 0.2) and free_at(walls, q, 0.2)


def test_the_distance_field_and_the_walls_agree_within_a_cell(tmp_path):
    res = 0.05
    grid, walls = load_map(write_map(tmp_path, building_image(24.0, res, room_m=6.0), res))
    rng = np.random.default_rng(5)
    pts = rng.uniform(0.0, 24.0, (3000, 2))
    free = np.array([free_at(grid, p, 0.0) for p in pts])
    assert 1000 < free.sum() < 3000
    assert np.array_equal(free, [free_at(walls, p, 0.0) for p in pts])
    pts = pts[free]
    seg_d = np.empty(len(pts))
    points_wall_distance(pts, walls.segments, seg_d)
    field_d = grid.distance(pts)
    assert np.max(np.abs(seg_d - field_d)) < res
    # The field is the exact Euclidean transform (scipy's) a half cell nearer, at cell centres.
    cells = np.floor(pts / res).astype(int)
    ref = distance_transform_edt(np.pad(grid.free, 1))[1:-1, 1:-1] * res - res / 2
    centres = (cells + 0.5) * res
    np.testing.assert_allclose(grid.distance(centres), ref[cells[:, 1], cells[:, 0]], atol=1e-5)


def test_a_one_cell_wall_and_a_diagonal_line_stay_walls(tmp_path):
    img = np.full((40, 40), FREE, np.uint8)
    img[:, 20] = OCCUPIED  # a one-cell vertical wall, wall to wall
    for k in range(5, 35):
        img[k, k // 2] = OCCUPIED  # a thin 8-connected diagonal-ish line
    grid, walls = load_map(write_map(tmp_path, img, RES))
    # Left of the line (x ~ 1.0 at y = 2), between it and the wall (x in [2.0, 2.1]), right.
    a, b, c = np.array([0.4, 2.0]), np.array([1.5, 2.0]), np.array([3.0, 2.0])
    assert all(free_at(walls, p, 0.0) and free_at(grid, p, 0.0) for p in (a, b, c))
    assert sight_blocked(*a, *b, walls.segments)  # no gap through the diagonal's corners
    assert sight_blocked(*b, *c, walls.segments)  # nor through the one-cell wall
    assert not free_at(walls, np.array([2.05, 0.5]), 0.0)


def test_negate_and_unknown_and_png_channels(tmp_path):
    img = np.full((10, 12), FREE, np.uint8)
    img[4, 3] = OCCUPIED
    img[6, 8] = UNKNOWN
    base = grid_of(MapConfig(file=str(write_map(tmp_path / "a", img, RES))))
    assert base is not None
    assert not base.free[5, 3] and not base.free[3, 8]  # unknown counts as solid
    assert base.free.sum() == 10 * 12 - 2
    write_map(tmp_path / "b", 255 - img, RES)  # the same map, drawn negated
    yaml = tmp_path / "b" / "map.yaml"
    yaml.write_text(yaml.read_text().replace("negate: 0", "negate: 1"))
    neg = grid_of(MapConfig(file=str(yaml)))
    assert neg is not None and np.array_equal(neg.free, base.free)
    # The same map as an RGB PNG reads the same. As an opaque RGBA one, Nav2's trinary mode
    # averages the opacity in as a fourth channel: grey 205 (unknown) becomes free then.
    rgba_free = base.free.copy()
    rgba_free[3, 8] = True
    for mode, expected in (("RGB", base.free), ("RGBA", rgba_free)):
        d = tmp_path / mode
        write_map(d, img, RES)
        Image.fromarray(img).convert(mode).save(d / "map.png")
        y = d / "map.yaml"
        y.write_text(y.read_text().replace("map.pgm", "map.png"))
        g = grid_of(MapConfig(file=str(y)))
        assert g is not None and np.array_equal(g.free, expected)


@pytest.mark.parametrize(("mode", "value", "free"), [
    ("trinary", 254, True), ("trinary", 205, False), ("trinary", 220, True),
    ("scale", 205, False), ("scale", 250, True), ("raw", 0, True), ("raw", 1, False),
    ("raw", 254, False),
])  # fmt: skip
def test_modes_decide_free_as_nav2_does(tmp_path, mode, value, free):
    img = np.full((4, 4), value, np.uint8)
    img[0, 0] = 254 if mode != "raw" else 0  # one free cell, so the map is loadable
    y = write_map(tmp_path, img, RES)
    y.write_text(y.read_text().replace("mode: trinary", f"mode: {mode}"))
    g = grid_of(MapConfig(file=str(y)))
    assert g is not None and bool(g.free[1, 1]) is free


def bad(tmp_path: Path, yaml: str) -> Path:
    Image.fromarray(np.full((4, 4), FREE, np.uint8)).save(tmp_path / "m.pgm")
    p = tmp_path / "m.yaml"
    p.write_text(yaml)
    return p


GOOD = "image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"


@pytest.mark.parametrize(("yaml", "problem"), [
    ("- just\n- a list\n", "not a map: expected the keys"),
    (GOOD.replace("resolution: 0.1\n", ""), "not a map: missing resolution"),
    (GOOD.replace("resolution: 0.1", "resolution: fine"), "resolution must be a number"),
    (GOOD.replace("resolution: 0.1", "resolution: -1"), "resolution must be > 0"),
    (GOOD.replace("[0, 0, 0]", "[0, 0]"), "origin must be [x, y, yaw]"),
    (GOOD.replace("free_thresh: 0.196", "free_thresh: 0.7"), "bad thresholds"),
    (GOOD.replace("occupied_thresh: 0.65", "occupied_thresh: 1.5"), "bad thresholds"),
    (GOOD.replace("negate: 0", "negate: 2"), "negate must be 0 or 1"),
    (GOOD + "mode: fancy\n", "mode must be one of"),
    (GOOD.replace("m.pgm", "nope.pgm"), "nope.pgm: no such file"),
    ("image: [unclosed\n", "not valid YAML"),
])  # fmt: skip
def test_a_bad_map_is_one_line_naming_the_file(tmp_path, yaml, problem):
    path = bad(tmp_path, yaml)
    with pytest.raises(ConfigError) as exc:
        walls_of(MapConfig(file=str(path)))
    text = str(exc.value)
    assert text.startswith(str(path)) and problem in text and "\n" not in text


def test_a_missing_yaml_an_unreadable_image_and_an_all_occupied_map(tmp_path):
    with pytest.raises(ConfigError, match=r"nowhere\.yaml: no such map file"):
        walls_of(MapConfig(file=str(tmp_path / "nowhere.yaml")))
    p = bad(tmp_path, GOOD)
    (tmp_path / "m.pgm").write_text("not an image")
    with pytest.raises(ConfigError, match=r"m\.yaml: image .*m\.pgm: cannot read"):
        walls_of(MapConfig(file=str(p)))
    write_map(tmp_path, np.full((5, 5), OCCUPIED, np.uint8), RES, name="m")
    with pytest.raises(ConfigError, match=r"m\.yaml: no free cell"):
        walls_of(MapConfig(file=str(p)))


def test_a_scenario_with_a_bad_map_stops_at_loading_with_exit_code_2(tmp_path, capsys):
    from ohsn_common.cli import main

    scenario = tmp_path / "s.toml"
    scenario.write_text('[map]\nfile = "gone.yaml"\n')
    with pytest.raises(ConfigError, match=r"gone\.yaml: no such map file"):
        load_scenario(str(scenario))
    assert main(["bench-sim", "--scenario", str(scenario), "--steps", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "gone.yaml: no such map file" in err and "\n" not in err


def test_the_not_free_message_is_one_line():
    msg = not_free_message("doorway.yaml", "robot start", np.array([1.234, -5.0]), 0.3)
    assert msg == "doorway.yaml: robot start (1.23, -5.00) is inside a wall or within 0.3 m of one"


def test_a_lone_cell_and_a_one_cell_bar_are_exactly_their_cells():
    from ohsn_common.maps.grid import grid_polygons

    free = np.ones((8, 10), bool)
    free[2, 3] = False  # a lone cell: x in [3, 4], y in [2, 3]
    free[5, 2:7] = False  # a bar one cell high: x in [2, 7], y in [5, 6]
    inner = sorted((p for p in grid_polygons(free) if area2(p) > 0), key=lambda p: p[:, 1].min())
    assert len(inner) == 2
    for p, (lo, hi) in zip(inner, [((3, 2), (4, 3)), ((2, 5), (7, 6))]):
        np.testing.assert_allclose(p.min(axis=0), lo, atol=1e-12)
        np.testing.assert_allclose(p.max(axis=0), hi, atol=1e-12)
        assert abs(area2(p) / 2 - (hi[0] - lo[0]) * (hi[1] - lo[1])) < 1e-9  # a full rectangle


def test_bench_map_loads_a_small_building_in_a_fresh_process(capsys):
    import json

    from ohsn_common.cli import main

    assert main(["bench-map", "--size", "12", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["cells"] == 240 * 240 and r["polygons"] >= 4 and r["segments"] >= 4 * r["polygons"]
    assert r["load_s"] > 0 and r["added_mb"] < r["target_mb"] and r["distance_query_ns"] > 0
    assert set(r["stages"]) == {
        "image_s",
        "distance_field_s",
        "contours_s",
        "to_world_s",
        "walls_s",
    }
    assert "240" not in r["text"] and "0.1 M cells" in r["text"]


def test_a_start_inside_a_wall_is_one_line_and_exit_code_2(tmp_path, capsys):
    from ohsn_common.cli import main

    # The robot's start box lies wholly inside a solid block: no free place to start.
    scenario = tmp_path / "walled.toml"
    scenario.write_text(
        "[map]\npolygons = [[[-2.0, -2.0], [2.0, -2.0], [2.0, 2.0], [-2.0, 2.0]]]\n"
        "[layout]\nrobot_start = [-1.0, -1.0, 1.0, 1.0]\nrobot_goal = [5.0, -1.0, 6.0, 1.0]\n"
    )
    assert main(["bench", "--methods", "stay", "--scenarios", str(scenario), "--episodes", "1",
                 "--seed", "4000", "--out", str(tmp_path / "out")]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert "Traceback" not in "\n".join(err)
    assert "walled: layout.robot_start" in err[-1] and "no free place" in err[-1], err
