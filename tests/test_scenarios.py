"""Scenario files: built-ins, TOML overrides, errors that name the field, recorded scenes."""

import os
from pathlib import Path

import numpy as np
import pytest

from ohsn_common.errors import ConfigError
from ohsn_common.sim.scenarios import load_scenario, make_episode
from ohsn_common.sim.world import World
from ohsn_common.state import Command


def _find_data() -> Path:
    """OHSN_ETHUCY_DIR, else shared/data/ethucy beside the checkout (skipped when neither exists)."""
    env = os.environ.get("OHSN_ETHUCY_DIR")
    if env:
        return Path(env)
    for base in Path(__file__).resolve().parents:
        cand = base / "shared" / "data" / "ethucy"
        if cand.exists():
            return cand
    return Path("/nonexistent")


DATA = _find_data()


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_builtin_counts():
    assert load_scenario("mid").humans.cooperative == 5
    assert load_scenario("high").humans.non_cooperative == 10


def test_toml_overrides_defaults(tmp_path):
    p = write(
        tmp_path,
        'name = "dense"\n[humans]\ncooperative = 3\nnon_cooperative = 25\nv_pref_range = [0.5, 1.5]\n',
    )
    sc = load_scenario(str(p))
    assert sc.name == "dense" and sc.humans.count == 28 and sc.dt == 0.25
    ep = make_episode(sc, 0, 0)
    assert ep.crowd.cooperative.sum() == 3
    assert ep.crowd.v_pref.min() >= 0.5 and ep.crowd.v_pref.max() <= 1.5


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[humans]\ncooperative = 'five'\n", "humans.cooperative"),
        ("[humans]\ncooprative = 5\n", "humans.cooprative: unknown field"),
        ("[sensor]\nrange = -1.0\n", "sensor"),
        ("dt = 'fast'\n", "dt"),
        ("[robot]\nv_max = true\n", "robot.v_max"),
        ("humans = 3\n", "humans: expected a table"),
        ("humans_source = 'video'\n", "humans_source"),
        ("[humans\n", "not valid TOML"),
        ("humans_source = 'recorded'\n[recorded]\nfile = 'nope.txt'\n", "recorded.file"),
    ],
)
def test_bad_files_name_the_field(tmp_path, text, needle):
    p = write(tmp_path, text)
    with pytest.raises(ConfigError, match=None) as exc:
        load_scenario(str(p))
    assert needle in str(exc.value)


def test_unknown_scenario_name():
    with pytest.raises(ConfigError, match="unknown scenario"):
        load_scenario("medium")


def test_missing_file():
    with pytest.raises(ConfigError, match="no such file"):
        load_scenario("/nonexistent/x.toml")


def test_malformed_trajectory_file(tmp_path):
    p = write(tmp_path, "0 1 2.0 3.0\n10 1 2.1 x\n", "bad.txt")
    with pytest.raises(ConfigError, match=r"bad.txt:2: non-numeric"):
        make_episode(load_scenario(str(p)), 0, 0)


def test_recorded_scenario_from_tiny_file(tmp_path):
    # Two people walking across 12 m; rows every 10 frames (0.4 s).
    rows = []
    for k in range(60):
        rows.append(f"{10 * k}\t1\t{0.2 * k:.3f}\t0.0")
        rows.append(f"{10 * k}\t2\t{12 - 0.2 * k:.3f}\t3.0")
    p = write(tmp_path, "\n".join(rows) + "\n", "tiny.txt")
    sc = load_scenario(str(p))
    ep = make_episode(sc, 0, 0)
    assert not ep.crowd.cooperative.any()
    w = World(ep)
    v = w.crowd.vel[w.crowd.present]
    np.testing.assert_allclose(np.abs(v[:, 0]), 0.5, atol=1e-9)  # 0.2 m per 0.4 s
    x0 = w.crowd.pos[0, 0]
    w.step(Command(0.0, 0.0))
    assert abs(abs(w.crowd.pos[0, 0] - x0) - 0.125) < 1e-9  # 0.5 m/s × 0.25 s


@pytest.mark.skipif(not DATA.exists(), reason="shared ETH/UCY data not present")
@pytest.mark.parametrize(
    "f", ["biwi_hotel.txt", "crowds_zara01.txt", "students001.txt", "uni_examples.txt"]
)
def test_recorded_ethucy_scenes_run(f):
    sc = load_scenario(str(DATA / f))
    for i in range(3):
        ep = make_episode(sc, 0, i)
        w = World(ep)
        here = w.crowd.pos[w.crowd.present]
        if here.size:
            assert np.min(np.linalg.norm(here - ep.robot_start[:2], axis=1)) >= 1.0
        for _ in range(10):
            if w.done:
                break
            w.step(Command(0.3, 0.0))
            w.observe()
