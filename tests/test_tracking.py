"""The track filter: smoothing, coasting, gating and refusals, against known truth."""

import numpy as np
import pytest

from ohsn_common.sim.config import SensorConfig
from ohsn_common.state import Observation
from ohsn_common.tracking.config import TrackFilterConfig, for_sensor
from ohsn_common.tracking.filter import TrackFilter

DT = 0.25


def walkers(n=10, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-5, 5, (n, 2)), rng.normal(0, 1, (n, 2)), np.arange(n)


def noisy(rng, k, pos, vel, ids, sp=0.1, sv=0.2):
    t = k * DT
    return Observation(
        t, ids, pos + vel * t + rng.normal(0, sp, pos.shape), vel + rng.normal(0, sv, vel.shape)
    )


def test_straight_walkers_are_smoothed():
    pos, vel, ids = walkers()
    rng = np.random.default_rng(1)
    f = TrackFilter(TrackFilterConfig(pos_std=0.1, vel_std=0.2, steady_accel_std=0.2))
    raw_v, filt_v, raw_p, filt_p = [], [], [], []
    for k in range(200):
        o = noisy(rng, k, pos, vel, ids)
        out = f.step(o)
        assert out.ids.tolist() == ids.tolist()
        if k > 20:
            truth_p = pos + vel * o.t
            raw_v.append(np.abs(o.vel - vel).mean())
            filt_v.append(np.abs(out.vel - vel).mean())
            raw_p.append(np.abs(o.pos - truth_p).mean())
            filt_p.append(np.abs(out.pos - truth_p).mean())
    assert np.mean(filt_v) < 0.5 * np.mean(raw_v)
    assert np.mean(filt_p) < 0.7 * np.mean(raw_p)
    # The covariance it reports is the spread it has (per axis), within a factor of 1.5.
    std_v = np.sqrt(out.cov[:, 2]).mean()
    assert 1 / 1.5 < std_v / (np.mean(filt_v) * np.sqrt(np.pi / 2)) < 1.5


def test_perfect_tracker_passes_tracks_through():
    pos, vel, ids = walkers()
    f = TrackFilter(for_sensor(SensorConfig(miss_prob=0.01)))  # no noise, not exact
    turn = np.array([[0.0, -1.0], [1.0, 0.0]])
    p = pos.copy()
    for k in range(24):
        v = vel if k < 20 else vel @ turn  # a sharp turn: no lag for exact tracks
        o = Observation(k * DT, ids, p.copy(), v)
        out = f.step(o)
        p += DT * v
    np.testing.assert_allclose(out.vel, o.vel, atol=0.02)
    np.testing.assert_allclose(out.pos, o.pos, atol=0.01)


def test_missed_reports_coast_then_drop():
    pos, vel, ids = walkers(3)
    f = TrackFilter(TrackFilterConfig(coast_s=0.5))
    for k in range(5):
        f.step(Observation(k * DT, ids, pos + k * DT * vel, vel))
    # id 1 missed for two steps: predicted on at constant velocity, after the reported ones
    for k in (5, 6):
        out = f.step(
            Observation(k * DT, ids[[0, 2]], pos[[0, 2]] + k * DT * vel[[0, 2]], vel[[0, 2]])
        )
        assert out.ids.tolist() == [0, 2, 1]
        np.testing.assert_allclose(out.pos[2], pos[1] + k * DT * vel[1], atol=1e-6)
        assert out.cov[2, 0] > out.cov[0, 0]  # its uncertainty grows while it coasts
    out = f.step(Observation(7 * DT, ids[[0, 2]], pos[[0, 2]] + 7 * DT * vel[[0, 2]], vel[[0, 2]]))
    assert out.ids.tolist() == [0, 2]  # 0.75 s unseen > coast_s: dropped


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_nonfinite_report_is_refused_and_counted(bad):
    pos, vel, ids = walkers(3)
    f = TrackFilter()
    f.step(Observation(0.0, ids, pos, vel))
    p = pos + DT * vel
    p[1, 0] = bad
    out = f.step(Observation(DT, ids, p, vel))
    assert f.counts["nonfinite_tracks"] == 1
    assert np.all(np.isfinite(out.pos)) and np.all(np.isfinite(out.vel))
    np.testing.assert_allclose(out.pos[out.ids == 1][0], pos[1] + DT * vel[1], atol=1e-9)


def test_a_100_m_jump_is_refused_until_the_tracker_insists():
    pos, vel, ids = walkers(2)
    f = TrackFilter(TrackFilterConfig(restart_after=3, coast_s=1.0))
    for k in range(8):
        f.step(Observation(k * DT, ids, pos + k * DT * vel, vel))
    for j, k in enumerate(range(8, 11)):
        p = pos + k * DT * vel
        p[0] += 100.0
        out = f.step(Observation(k * DT, ids, p, vel))
        where = out.pos[out.ids == 0][0]
        if j < 2:
            assert np.hypot(*(where - (pos[0] + k * DT * vel[0]))) < 0.5  # never propagated
        else:
            np.testing.assert_allclose(where, p[0])  # the third time: the track restarts there
    assert f.counts["gated_tracks"] == 2 and f.counts["restarted_tracks"] == 1


def test_stamp_from_the_past_changes_nothing():
    pos, vel, ids = walkers(2)
    f = TrackFilter()
    f.step(Observation(1.0, ids, pos, vel))
    before = f.step(Observation(1.25, ids, pos + DT * vel, vel))
    late = f.step(Observation(1.0, ids, pos + 50.0, vel))
    assert f.counts["stale_tracks"] == 2
    assert late.t == 1.25
    np.testing.assert_array_equal(late.pos, before.pos)


def test_duplicate_ids_and_many_tracks():
    rng = np.random.default_rng(3)
    n = 100  # more than the initial capacity
    pos, vel = rng.uniform(-20, 20, (n, 2)), rng.normal(0, 1, (n, 2))
    ids = np.arange(n) * 7 + 1_000_000
    f = TrackFilter(capacity=4)
    for k in range(3):
        out = f.step(Observation(k * DT, ids, pos + k * DT * vel, vel))
    assert sorted(out.ids.tolist()) == sorted(ids.tolist())
    dup = np.array([ids[0], ids[0]])
    out = f.step(Observation(3 * DT, dup, pos[[0, 0]] + 3 * DT * vel[[0, 0]], vel[[0, 0]]))
    assert (out.ids == ids[0]).sum() == 1


def test_reset_forgets_tracks_and_time():
    pos, vel, ids = walkers(2)
    f = TrackFilter()
    f.step(Observation(5.0, ids, pos, vel))
    f.reset()
    out = f.step(Observation(0.0, ids[:1], pos[:1], vel[:1]))
    assert out.ids.tolist() == [0] and f.counts["stale_tracks"] == 0


def test_a_person_out_of_view_is_kept_longer_than_a_missed_one():
    from ohsn_common.state import RobotState

    f = TrackFilter(TrackFilterConfig(coast_s=0.5, unseen_coast_s=2.0, fov_deg=90.0, range=5.0))
    robot = RobotState(0.0, 0.0, 0.0, 0.0, 0.0)  # facing +x: sees |bearing| <= 45 deg
    ids = np.array([1, 2])
    pos = np.array([[2.0, 1.4], [2.0, 0.5]])
    vel = np.array([[0.0, 1.0], [0.0, 0.0]])  # 1 walks out of view to the left, 2 stands
    for k in range(3):
        f.step(Observation(k * DT, ids, pos + k * DT * vel, vel), robot)
    kept = []
    for k in range(3, 12):  # the tracker reports nobody from now on
        out = f.step(Observation(k * DT, ids[:0], np.zeros((0, 2)), np.zeros((0, 2))), robot)
        kept.append(set(out.ids.tolist()))
    assert 2 not in kept[2]  # in view yet unreported for 0.75 s: dropped after coast_s
    assert 1 in kept[6] and 1 not in kept[8]  # out of view: kept for unseen_coast_s (2 s)


def test_latency_is_carried_forward():
    pos, vel, ids = walkers(3)
    f = TrackFilter(TrackFilterConfig(pos_std=0.01, vel_std=0.02, latency_s=0.2))
    for k in range(10):
        t = k * DT
        out = f.step(Observation(t, ids, pos + (t - 0.2) * vel, vel))  # describes t - 0.2 s
    np.testing.assert_allclose(out.pos, pos + out.t * vel, atol=1e-3)


def test_an_exact_tracker_passes_its_reports_unchanged():
    cfg = for_sensor(SensorConfig())  # the simulator's perfect sensing
    assert cfg.exact
    pos, vel, ids = walkers(4)
    f = TrackFilter(cfg)
    walls = np.array([[0.0, 0.0, 1.0, 0.0]])
    for k in range(3):
        o = Observation(k * DT, ids, pos + k * DT * vel, vel, walls=walls)
        out = f.step(o)
        assert out.ids is o.ids and out.pos is o.pos and out.vel is o.vel and out.walls is walls
        assert out.cov is not None and not out.cov.any()
    bad = o.pos.copy()
    bad[2, 1] = np.nan
    out = f.step(Observation(3 * DT, np.array([0, 1, 2, 2]), np.vstack([bad[:3], bad[3:]]),
                             vel))  # fmt: skip
    assert out.ids.tolist() == [0, 1] and f.counts["nonfinite_tracks"] == 1
    assert f.step(Observation(0.5, ids, pos, vel)).t == 3 * DT  # stale: the last answer
    assert not for_sensor(SensorConfig(position_noise=0.1)).exact
