"""The simulated people tracker (sim/tracker.py) and the sensing presets (sim/sensing.py)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from ohsn_common import bodies
from ohsn_common import messages as m
from ohsn_common.errors import ConfigError
from ohsn_common.sim.config import Scenario, SensorConfig
from ohsn_common.sim.scenarios import BUILTIN, load_scenario, make_episode
from ohsn_common.sim.sensing import PRESETS, sensing_name, with_sensing
from ohsn_common.sim.tracker import MADE_UP_ID_BASE, Tracker
from ohsn_common.sim.world import World
from ohsn_common.state import Command, RobotState
from tests.helpers import hand_episode
from tests.test_scenarios import DATA

DT = 0.25
ROBOT = RobotState(0.0, 0.0, 0.0, 0.0, 0.0)


@dataclasses.dataclass
class FakeCrowd:
    """People at fixed places or moving straight: exact truth to compare the tracks with."""

    pos0: np.ndarray
    vel: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.pos0)
        self.ids = np.arange(n, dtype=np.int64)
        self.present = np.ones(n, bool)
        self.pos = self.pos0.copy()

    def at(self, t: float) -> np.ndarray:
        return self.pos0 + t * self.vel


def ring(n: int, r: float = 3.0) -> FakeCrowd:
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    return FakeCrowd(r * np.c_[np.cos(a), np.sin(a)], np.zeros((n, 2)))


def run(sensor: SensorConfig, crowd: FakeCrowd, steps: int, visible=None, seed: int = 1):
    """Observations of `steps` steps; visible(k) -> mask (default: everyone)."""
    tr = Tracker(sensor, DT, crowd.ids, np.random.SeedSequence(seed))
    out = []
    for k in range(steps):
        crowd.pos = crowd.at(k * DT)
        mask = np.ones(len(crowd.ids), bool) if visible is None else visible(k)
        out.append(tr.observe(k, k * DT, ROBOT, crowd, lambda mask=mask: mask))
    return out


def errors(obs, crowd: FakeCrowd, field: str = "pos") -> np.ndarray:
    """(steps, n, 2) errors of the reported people (NaN where not reported)."""
    e = np.full((len(obs), len(crowd.ids), 2), np.nan)
    for k, o in enumerate(obs):
        real = o.ids < MADE_UP_ID_BASE
        truth = crowd.at(k * DT) if field == "pos" else crowd.vel
        e[k, o.ids[real]] = getattr(o, field)[real] - truth[o.ids[real]]
    return e


def test_white_noise_has_the_configured_std_and_no_memory():
    crowd = ring(10)
    obs = run(SensorConfig(position_noise=0.1, velocity_noise=0.2), crowd, 2000)
    ep, ev = errors(obs, crowd), errors(obs, crowd, "vel")
    assert np.std(ep) == pytest.approx(0.1, rel=0.03)
    assert np.std(ev) == pytest.approx(0.2, rel=0.03)
    lag1 = np.corrcoef(ep[1:].ravel(), ep[:-1].ravel())[0, 1]
    assert abs(lag1) < 0.03


def test_correlated_noise_is_gauss_markov_with_the_correlation_time():
    crowd = ring(10)
    obs = run(SensorConfig(position_noise=0.1, noise_corr_s=1.0), crowd, 4000)
    e = errors(obs, crowd)
    assert np.std(e) == pytest.approx(0.1, rel=0.08)  # stationary: the same std
    lag1 = np.corrcoef(e[1:].ravel(), e[:-1].ravel())[0, 1]
    assert lag1 == pytest.approx(math.exp(-DT / 1.0), abs=0.02)


def test_noise_grows_with_range():
    near, far = ring(8, 1.0), ring(8, 5.0)
    sens = SensorConfig(position_noise=0.05, noise_range_gain=0.2)
    s_near = np.std(errors(run(sens, near, 800), near))
    s_far = np.std(errors(run(sens, far, 800), far))
    assert s_near == pytest.approx(0.05 * 1.2, rel=0.06)
    assert s_far == pytest.approx(0.05 * 2.0, rel=0.06)


def test_miss_rate():
    crowd = ring(20)
    obs = run(SensorConfig(miss_prob=0.2), crowd, 500)
    seen = sum(len(o) for o in obs) / (500 * 20)
    assert seen == pytest.approx(0.8, abs=0.015)


def test_ghost_rate_ids_and_lifetime():
    crowd = ring(5)
    sens = SensorConfig(ghost_rate=0.5, ghost_life_s=1.0, ghost_speed=0.0, ghost_near_people=0.3)
    obs = run(sens, crowd, 4000)
    ghosts = [o.ids[o.ids >= MADE_UP_ID_BASE] for o in obs]
    assert np.mean([g.size for g in ghosts]) == pytest.approx(0.5, rel=0.1)
    for o in obs:
        assert len(set(o.ids.tolist())) == len(o)  # unique within a message
        real = o.ids < MADE_UP_ID_BASE
        assert np.all(o.ids[real] < 5) and np.all(o.ids[~real] % 2 == 0)
        assert np.all(np.hypot(*o.pos.T) <= sens.range + 1e-9)  # false tracks stay in view
    lives = {}
    for g in ghosts:
        for i in g.tolist():
            lives[i] = lives.get(i, 0) + 1
    assert np.mean(list(lives.values())) == pytest.approx(1.0 / DT, rel=0.15)  # 1 s mean


def test_birth_delay_and_reacquisition():
    crowd = ring(1)
    # Seen at steps 0-9, gone 10-12 (0.75 s), seen 13-19, gone 20-29 (2.5 s), seen again.
    vis = lambda k: np.array([not (10 <= k <= 12 or 20 <= k <= 29)])  # noqa: E731
    sens = SensorConfig(birth_delay_steps=2, reacquire_s=1.0)
    obs = run(sens, crowd, 40, vis)
    reported = [k for k, o in enumerate(obs) if len(o)]
    assert reported[:2] == [2, 3]  # withheld at steps 0 and 1
    assert 13 in reported and obs[13].ids[0] == 0  # back within 1 s: same id, at once
    assert 30 not in reported and 31 not in reported  # a new track: the delay again
    assert obs[32].ids[0] >= MADE_UP_ID_BASE and obs[32].ids[0] % 2 == 1  # and a new id
    assert all(obs[k].ids[0] == obs[32].ids[0] for k in range(32, 40))


def test_latency_delivers_the_past_stamped_now():
    crowd = FakeCrowd(np.array([[1.0, 0.0], [0.0, 2.0]]), np.array([[1.0, 0.0], [0.0, -0.5]]))
    obs = run(SensorConfig(latency_s=0.1), crowd, 20)
    for k, o in enumerate(obs):
        assert o.t == k * DT  # the delivery time: Tracks pair with the Odometry of equal t
        t_content = max(k * DT - 0.1, 0.0)
        np.testing.assert_allclose(o.pos, crowd.at(t_content), atol=1e-12)


def test_latency_longer_than_a_step():
    crowd = FakeCrowd(np.array([[1.0, 0.0]]), np.array([[1.0, 0.0]]))
    obs = run(SensorConfig(latency_s=0.6), crowd, 12)
    np.testing.assert_allclose(obs[10].pos[0, 0], 1.0 + 10 * DT - 0.6, atol=1e-12)


def test_ids_swap_when_two_people_pass_close():
    # Two people walk towards each other along y = 0 and y = 0.4: they pass 0.4 m apart.
    crowd = FakeCrowd(np.array([[-3.0, 0.0], [3.0, 0.4]]), np.array([[1.0, 0.0], [-1.0, 0.0]]))
    swapped = run(SensorConfig(id_switch_prob=1.0, id_switch_dist=0.7), crowd, 24)
    kept = run(SensorConfig(id_switch_prob=1.0, id_switch_dist=0.3), crowd, 24)
    assert swapped[0].ids.tolist() == [0, 1] and kept[-1].ids.tolist() == [0, 1]
    assert swapped[-1].ids.tolist() == [1, 0]  # person 0 now reported as 1, from then on
    assert swapped[-1].pos[0, 0] > 0  # ... and it is person 0 (who walked to +x)


def test_detections_only_report_made_up_ids_and_estimated_velocities():
    """A detector without a tracker: exact positions, but ids and velocities are the
    nearest-neighbour tracker's (made-up ids, never a real one), and the velocities it
    estimates from successive positions approach the truth once a track has a few."""
    crowd = FakeCrowd(np.array([[-3.0, -1.0], [3.0, 1.0], [0.0, 3.0]]),
                      np.array([[1.0, 0.0], [-1.2, 0.0], [0.0, -0.5]]))  # fmt: skip
    obs = run(PRESETS["detections"], crowd, 12)
    assert not PRESETS["detections"].is_perfect_tracker
    first_ids = obs[0].ids
    assert np.all(first_ids >= MADE_UP_ID_BASE) and len(set(first_ids.tolist())) == 3
    assert np.all(obs[0].vel == 0.0)  # a new track's velocity is unknown until its second sighting
    for o in obs:
        assert o.ids.tolist() == first_ids.tolist()  # three people far apart: no switch
    last = obs[-1]
    np.testing.assert_allclose(last.pos, crowd.at(11 * DT), atol=1e-12)
    np.testing.assert_allclose(last.vel, crowd.vel, atol=1e-9)  # straight lines: exact slopes


@pytest.mark.parametrize(
    ("name", "seen"), [("lidar-tracker", [1, 1, 0]), ("camera-tracker", [1, 0, 0])]
)
def test_field_of_view_of_the_presets(name, seen):
    sc = dataclasses.replace(Scenario(name="hand"), sensor=PRESETS[name])
    # Robot at the origin facing +x; people at bearings 30°, 120° and 180°, 3 m away.
    angles = np.radians([30.0, 120.0, 180.0])
    people = [(3 * math.cos(a), 3 * math.sin(a)) for a in angles]
    w = World(hand_episode((0.0, 0.0, 0.0), (5.0, 0.0), people, scenario=sc))
    assert w.visible().astype(int).tolist() == seen


def test_perfect_sensing_is_the_visible_truth_bit_for_bit():
    assert PRESETS["perfect"] == SensorConfig() and PRESETS["perfect"].is_perfect_tracker
    w = World(make_episode(BUILTIN["mid"], 0, 3))
    # The tracker with every effect off, forced on, must give exactly the same tracks.
    tr = Tracker(SensorConfig(), w.scenario.dt, w.crowd.ids, np.random.SeedSequence(0))
    for _ in range(30):
        mask = w.visible()
        o = w.observe()
        assert o.ids.tolist() == w.crowd.ids[mask].tolist()
        assert np.array_equal(o.pos, w.crowd.pos[mask]) and np.array_equal(o.vel, w.crowd.vel[mask])
        o2 = tr.observe(w.steps, w.t, w.robot, w.crowd, w.visible)
        assert np.array_equal(o2.ids, o.ids) and np.array_equal(o2.pos, o.pos)
        assert np.array_equal(o2.vel, o.vel) and o2.t == o.t
        w.step(Command(0.6, 0.2))
        if w.finished:
            break


def noisy() -> Scenario:
    """`low` (nobody reacts to the robot: the crowd moves the same whatever it does) seen
    by the lidar tracker all around, with the effects that depend on what was seen before
    (birth delay, lost tracks, id switches, ghosts beside people) off."""
    sens = dataclasses.replace(PRESETS["lidar-tracker"], fov_deg=360.0, id_switch_prob=0.0,
                               birth_delay_steps=0, reacquire_s=math.inf, ghost_near_people=0.0)  # fmt: skip
    return dataclasses.replace(BUILTIN["low"], sensor=sens)


def episode_tracks(sc: Scenario, cmd: Command, steps: int = 40, twice: bool = False):
    """Per step: {id: (position error, velocity error)} of the real people, ghosts' ids."""
    w = World(make_episode(sc, 4000, 1))
    out = []
    for _ in range(steps):
        o = w.observe()
        if twice:
            w.observe()  # a figure's extra call must not move the streams
        # Latency 0.1 s < dt/2: the frame is this step's; compare errors on the interpolated truth.
        rec = {}
        for i, p, v in zip(o.ids.tolist(), o.pos, o.vel):
            if i < MADE_UP_ID_BASE:
                rec[i] = (p - w.crowd.pos[i], v - w.crowd.vel[i])
        out.append((rec, [i for i in o.ids.tolist() if i >= MADE_UP_ID_BASE], w.visible().copy()))
        w.step(cmd)
        if w.finished:
            break
    return out


def test_same_episode_same_noise_whatever_the_robot_does():
    sc = noisy()
    a = episode_tracks(sc, Command(0.0, 0.0))
    b = episode_tracks(sc, Command(0.8, 0.5))
    common = 0
    born_a: set[int] = set()
    born_b: set[int] = set()
    for (ra, ga, va), (rb, gb, vb) in zip(a, b):
        # False tracks are born in view: the same births, with the same ids, in both runs.
        assert set(ga) - born_a == set(gb) - born_b
        born_a |= set(ga)
        born_b |= set(gb)
        # A person both robots see is missed by both or by neither.
        assert set(ra) & set(np.flatnonzero(vb)) == set(rb) & set(np.flatnonzero(va))
        for i in set(ra) & set(rb):
            assert np.array_equal(ra[i][0], rb[i][0]) and np.array_equal(ra[i][1], rb[i][1])
            common += 1
    assert common > 20 and born_a


def test_repeated_observe_within_a_step_changes_nothing():
    sc = dataclasses.replace(BUILTIN["mid"], sensor=PRESETS["camera-tracker"])
    a = episode_tracks(sc, Command(0.5, 0.1))
    b = episode_tracks(sc, Command(0.5, 0.1), twice=True)
    for (ra, ga, _), (rb, gb, _) in zip(a, b, strict=True):
        assert ga == gb and ra.keys() == rb.keys()
        assert all(np.array_equal(ra[i][0], rb[i][0]) for i in ra)


def test_the_sensor_does_not_change_the_crowd():
    for name in ("low", "mid"):
        for p in ("lidar-tracker", "camera-tracker"):
            e0 = make_episode(BUILTIN[name], 0, 5)
            e1 = make_episode(dataclasses.replace(BUILTIN[name], sensor=PRESETS[p]), 0, 5)
            assert np.array_equal(e0.robot_start, e1.robot_start)
            assert np.array_equal(e0.goal, e1.goal)
            assert np.array_equal(e0.crowd.pos, e1.crowd.pos)
            assert np.array_equal(e0.crowd.cooperative, e1.crowd.cooperative)
            assert e0.tracker_seed is not None and e1.tracker_seed is not None
            assert (
                e0.tracker_seed.generate_state(2).tolist()
                != e1.tracker_seed.generate_state(2).tolist()
            )


def test_tracks_fit_the_schema():
    sc = dataclasses.replace(BUILTIN["high"], sensor=PRESETS["lidar-tracker"])
    sc = dataclasses.replace(
        sc, sensor=dataclasses.replace(sc.sensor, ghost_rate=2.0, velocity_noise=30.0)
    )
    w = World(make_episode(sc, 4000, 0))
    for k in range(20):
        o = w.observe()
        msg = m.decode(m.encode(m.TRACKS, bodies.tracks_body(o), k, 0, "sim"), m.TRACKS)
        back = bodies.observation_of(msg)
        assert np.array_equal(back.ids, o.ids) and np.array_equal(back.pos, o.pos)
        assert np.all(np.hypot(*o.vel.T) <= 20.0)
        w.step(Command(0.3, 0.0))
        if w.finished:
            break


def test_with_sensing_names_variants_and_keeps_crowds():
    out = with_sensing([BUILTIN["low"], BUILTIN["mid"]], "perfect,lidar-tracker")
    assert [s.name for s in out] == [
        "low@perfect",
        "low@lidar-tracker",
        "mid@perfect",
        "mid@lidar-tracker",
    ]
    assert [sensing_name(s.sensor) for s in out] == ["perfect", "lidar-tracker"] * 2
    assert with_sensing([BUILTIN["low"]], None) == [BUILTIN["low"]]
    with pytest.raises(ConfigError, match="unknown sensing preset"):
        with_sensing([BUILTIN["low"]], "sonar")


def test_toml_preset_with_overrides(tmp_path: Path):
    f = tmp_path / "lidar.toml"
    f.write_text(
        '[humans]\ncooperative = 5\nnon_cooperative = 15\n[sensor]\npreset = "lidar-tracker"\nmiss_prob = 0.3\n'
    )
    sc = load_scenario(str(f))
    assert sc.sensor == dataclasses.replace(PRESETS["lidar-tracker"], miss_prob=0.3)
    assert sensing_name(sc.sensor) == "custom"
    e = make_episode(sc, 0, 2)
    assert np.array_equal(e.crowd.pos, make_episode(BUILTIN["mid"], 0, 2).crowd.pos)
    bad = tmp_path / "bad.toml"
    bad.write_text('[sensor]\npreset = "sonar"\n')
    with pytest.raises(ConfigError, match=r"sensor\.preset"):
        load_scenario(str(bad))


def test_bench_sensing_runs_each_scenario_once_per_preset(tmp_path: Path):
    from ohsn_common.cli import main

    args = ["bench", "--methods", "stay", "--scenarios", "low", "--episodes", "2", "--workers",
            "1", "--sensing", "perfect,lidar-tracker", "--out", str(tmp_path)]  # fmt: skip
    assert main(args) == 0
    res = json.loads((tmp_path / "results.json").read_text())
    scen = res["meta"]["scenarios"]
    assert scen["low@perfect"]["sensing"] == "perfect" and scen["low@perfect"]["sensor"] == {}
    assert scen["low@lidar-tracker"]["sensor"]["fov_deg"] == 270.0
    assert [(r["scenario"], r["sensing"]) for r in res["results"]] == [
        ("low@perfect", "perfect"),
        ("low@lidar-tracker", "lidar-tracker"),
    ]
    eps = [json.loads(x) for x in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    by = {(e["scenario"], e["index"]): e for e in eps}
    for i in range(2):  # the same crowds: the same fair-start draws
        assert (
            by[("low@perfect", i)]["fair_start_draws"]
            == by[("low@lidar-tracker", i)]["fair_start_draws"]
        )


def test_recorded_people_get_the_same_tracker():
    base = DATA / "biwi_hotel.txt"
    if not base.exists():
        pytest.skip("no ETH/UCY data")
    (sc,) = with_sensing([load_scenario(str(base))], "lidar-tracker")
    w = World(make_episode(sc, 4000, 0))
    seen = 0
    for _ in range(40):
        o = w.observe()
        assert np.isfinite(o.pos).all() and np.isfinite(o.vel).all()
        real = o.ids < MADE_UP_ID_BASE
        assert set(o.ids[real].tolist()) <= set(w.crowd.ids.tolist())
        seen += int(real.sum())
        w.step(Command(0.3, 0.0))
        if w.finished:
            break
    assert seen > 0


@pytest.mark.parametrize("heading_deg", [0.0, 90.0, 170.0, -170.0, 180.0, -95.0])
@pytest.mark.parametrize(("fov_deg", "n_rays"), [(270.0, 1080), (90.0, 360)])
def test_field_of_view_is_centred_on_the_heading_whatever_the_heading(heading_deg, fov_deg, n_rays):
    """People inside the field of view are seen, those outside are not, also when the view
    spans the -pi/pi line (before the fix, a heading near pi hid half of it)."""
    from ohsn_common.sim.sensor import visible_mask

    h = math.radians(heading_deg)
    half = fov_deg / 2
    rel = np.array([0.0, 0.6 * half, -0.6 * half, 0.95 * half, -0.95 * half, half + 20, -half - 20])
    a = h + np.radians(rel)
    pos = 3.0 * np.c_[np.cos(a), np.sin(a)]
    n = len(rel)
    m = visible_mask(
        np.zeros(2), h, pos, np.full(n, 0.2), np.ones(n, bool), 5.0, math.radians(fov_deg), n_rays
    )
    assert m.tolist() == [True] * 5 + [False] * 2
