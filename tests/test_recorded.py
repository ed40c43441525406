"""The recorded-data loader: what it rejects (one line, exit 2), what it warns about, time scale."""

import subprocess
import sys

import numpy as np
import pytest

from ohsn_common.errors import ConfigError
from ohsn_common.sim.recorded import load_recording
from ohsn_common.sim.scenarios import load_scenario, load_scenarios, make_episode


def walkers(n_frames=60, step=10, speed=1.2, period=0.04, people=3, extra=()):
    """Rows of `people` walkers at `speed` m/s, frame ids stepping by `step`."""
    rows = []
    dt = step * period
    for k in range(n_frames):
        for j in range(people):
            rows.append((step * k, j + 1, speed * dt * k, 2.0 * j))
    rows.extend(extra)
    return "\n".join(f"{f}\t{i}\t{x}\t{y}" for f, i, x, y in rows) + "\n"


def write(tmp_path, text, name="scene.txt"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("0\t1\t1.0\t2.0\n", "fewer than 2 frames"),
        ("0\t1\t1.0\t2.0\n0\t2\t3.0\t2.0\n", "fewer than 2 frames"),
        ("0 1 1.0 2.0\n10 1 1.2 x\n", "scene.txt:2: non-numeric"),
        ("0 1 1.0 2.0\n10 1 nan 2.0\n", "scene.txt:2: non-finite"),
        ("0 1 1.0 2.0\n10 1 inf 2.0\n", "scene.txt:2: non-finite"),
        ("0 1 1.0 2.0\n10 1 1e308 2.0\n", "scene.txt:2: coordinate"),
        ("0 1 1.0 2.0\n10 1 1e6 2.0\n", "scene.txt:2: coordinate"),
        ("0 1 1.0 2.0\n10 1 1.5 2.0\n10 1 1.6 2.0\n", "scene.txt:3: duplicate row for frame 10"),
        ("0 1 1.0 2.0 7\n", "scene.txt:1: expected 4 columns"),
        ("", "no trajectory rows"),
    ],
)
def test_malformed_files_are_rejected_with_file_and_line(tmp_path, text, needle):
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load_scenario(str(p))
    assert needle in str(exc.value)
    assert "\n" not in str(exc.value)


def test_malformed_file_stops_the_cli_with_one_line(tmp_path):
    p = write(tmp_path, "0\t1\t1.0\t2.0\n")
    for args in (
        ["bench", "--methods", "stay", "--scenarios", str(p), "--episodes", "1"],
        ["eval", "coop", "--scenarios", str(p), "--episodes", "1"],
    ):
        proc = subprocess.run(
            [sys.executable, "-m", "ohsn_common.cli", *args],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert proc.returncode == 2, proc.stderr
        assert "Traceback" not in proc.stderr
        lines = [x for x in proc.stderr.splitlines() if x.strip()]
        assert len(lines) == 1 and "fewer than 2 frames" in lines[0]


def test_clean_file_gives_no_warning_and_the_right_speed(tmp_path):
    rec = load_recording(str(write(tmp_path, walkers())), 0.25)
    assert rec.warnings == ()
    v = np.hypot(*rec.vel[rec.present].T)
    np.testing.assert_allclose(v, 1.2, atol=1e-9)


def test_wrong_time_scale_is_warned_with_the_period_that_fixes_it(tmp_path, capsys):
    # ETH-univ style: frame ids step by 10 but the video is 15 fps (1/15 s per frame id).
    p = write(tmp_path, walkers(period=1 / 15, speed=1.5))
    rec = load_recording(str(p), 0.25)  # read at the default 0.04 s per frame id: 2.5 m/s
    assert any(
        "median walking speed 2.5 m/s" in w and "frame_period_s =" in w and "1/15" in w
        for w in rec.warnings
    )
    assert "warning:" in capsys.readouterr().err
    right = load_scenario(str(p), frame_period_s=1 / 15)
    rec2 = load_recording(right.recorded.file, 0.25, right.recorded.frame_period_s)
    assert rec2.warnings == ()
    np.testing.assert_allclose(np.hypot(*rec2.vel[rec2.present].T), 1.5, atol=1e-9)


def test_millimetres_are_named_in_the_warning(tmp_path):
    text = walkers()
    mm = "\n".join(
        f"{f}\t{i}\t{float(x) * 1000}\t{float(y) * 1000}"
        for f, i, x, y in (line.split("\t") for line in text.strip().splitlines())
    )
    rec = load_recording(str(write(tmp_path, mm + "\n")), 0.25)
    assert any("millimetres" in w for w in rec.warnings)


def test_swapped_columns_are_named_in_the_warning(tmp_path):
    text = walkers(people=5)
    swapped = "\n".join(
        f"{i}\t{f}\t{x}\t{y}"
        for f, i, x, y in (line.split("\t") for line in text.strip().splitlines())
    )
    rec = load_recording(str(write(tmp_path, swapped + "\n")), 0.25)
    assert any("look swapped" in w for w in rec.warnings)


def test_jump_is_warned_with_its_line(tmp_path):
    text = walkers(n_frames=20) + "200\t1\t5000.0\t0.0\n"
    rec = load_recording(str(write(tmp_path, text)), 0.25)
    assert any("faster than 4 m/s" in w and "scene.txt:61" in w for w in rec.warnings)


def test_gap_splits_the_track_and_is_warned(tmp_path):
    # Person 1 seen for 3.6 s, unseen for 10 s, seen again: absent in the hole, not interpolated.
    rows = [(10 * k, 1, 0.5 * k * 0.4, 0.0) for k in range(10)]
    rows += [(10 * k, 1, 0.5 * k * 0.4, 0.0) for k in range(34, 44)]
    rows += [(10 * k, 2, 5.0, 0.4 * k * 0.4) for k in range(44)]
    text = "\n".join(f"{f}\t{i}\t{x}\t{y}" for f, i, x, y in rows) + "\n"
    rec = load_recording(str(write(tmp_path, text)), 0.25)
    assert any("gap" in w and "longest 10 s" in w for w in rec.warnings)
    j = int(np.flatnonzero(rec.ids == 1)[0])
    t = np.arange(rec.n_steps) * 0.25
    hole = (t > 3.6 + 1e-6) & (t < 13.6 - 1e-6)
    assert not rec.present[hole, j].any()
    assert rec.present[(t <= 3.6), j].all() and rec.present[(t >= 13.6) & (t <= 17.2), j].all()


def test_renamed_file_gives_the_same_episodes_and_same_names_are_kept_apart(tmp_path):
    text = walkers(n_frames=120, people=4)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    first = write(tmp_path / "a", text, "scene.txt")
    renamed = write(tmp_path, text, "renamed.txt")
    other = write(tmp_path / "b", walkers(n_frames=120, people=4, speed=1.0), "scene.txt")
    ea = make_episode(load_scenario(str(first)), 3, 2)
    eb = make_episode(load_scenario(str(renamed)), 3, 2)
    np.testing.assert_array_equal(ea.robot_start, eb.robot_start)
    np.testing.assert_array_equal(ea.goal, eb.goal)
    names = [sc.name for sc in load_scenarios(f"{first},{other},{first}")]
    assert names == ["a/scene", "b/scene"]
