"""The velocity estimator and the id-less tracker: exact on clean straight lines, and
measured on recorded ETH/UCY people turned into noisy detections (skipped without the data)."""

import numpy as np
import pytest

from ohsn_common.association import COAST_S, NearestNeighbourTracker, VelocityEstimator
from ohsn_common.ros2 import track_eval


def test_estimator_recovers_a_constant_velocity_and_restarts_after_a_gap():
    est = VelocityEstimator()
    ids = np.array([4, 9])
    for k in range(6):
        t = 0.4 * k
        v = est.update(t, ids, np.array([[0.5 * t, 0.0], [1.0, -1.2 * t]]))
    np.testing.assert_allclose(v, [[0.5, 0], [0, -1.2]], atol=1e-12)
    v = est.update(30.0, ids[:1], np.array([[50.0, 0.0]]))  # long unseen: no velocity made up
    np.testing.assert_allclose(v, 0)


def test_tracker_keeps_ids_through_a_miss_and_separates_newcomers():
    nn = NearestNeighbourTracker()
    a, _ = nn.step(0.0, np.array([[0.0, 0.0], [4.0, 0.0]]))
    b, _ = nn.step(0.4, np.array([[4.0, 0.4], [0.4, 0.0]]))
    assert b.tolist() == a[::-1].tolist()
    c, _ = nn.step(0.8, np.array([[0.8, 0.0]]))  # the second person missed once
    d, vel = nn.step(1.2, np.array([[4.0, 1.2], [1.2, 0.0], [9.0, 9.0]]))
    assert c[0] == a[0] and d[:2].tolist() == [a[1], a[0]]
    assert d[2] not in a  # far from every track: a new person
    np.testing.assert_allclose(vel[1], [1, 0], atol=1e-12)
    e, _ = nn.step(1.2 + COAST_S + 0.5, np.array([[0.0, 0.0]]))
    assert e[0] not in d  # every track coasted out: a new id


def test_on_recorded_people():
    try:
        path = track_eval.ethucy_dir() / "uni_examples.txt"
    except Exception:
        pytest.skip("no ETH/UCY data here")
    if not path.exists():
        pytest.skip("no uni_examples.txt")
    r = track_eval.evaluate(path, noise_m=0.05, miss=0.05, seed=1)
    # Least squares over four positions beats one noisy difference (sqrt(2) 0.05 / 0.4 s alone
    # is 0.18 m/s); the tracker pays for its id switches and first sightings but stays close.
    assert r["vel_rms_estimator"] < 0.8 * r["vel_rms_finite_diff"]
    assert r["vel_rms_nn_tracker"] < 0.35
    assert r["id_switch_rate"] < 0.03
