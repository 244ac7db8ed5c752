"""Scores on hand-checked fixtures and the cluster bootstrap."""

from __future__ import annotations

import numpy as np
import pytest

from offline_tools.rig.scoring import (
    cluster_bootstrap,
    crosstalk,
    localisation,
    magnitude_errors,
    phase_error_deg,
    roc_auc,
    score,
)

U_TRUE = np.array([[12, 0], [0, 30j], [24, -24], [6, 0]], dtype=complex)
U_EST = np.array([[10, 2], [1j, 33j], [24j, -20], [4, 8]], dtype=complex)


def test_hand_checked_scores():
    mae, rmse = magnitude_errors(U_TRUE, U_EST)
    # loaded disk-points: |10|-12, |33j|-30, |24j|-24, |-20|-24, |4|-6 -> -2, 3, 0, -4, -2
    assert mae == pytest.approx(11 / 5) and rmse == pytest.approx(np.sqrt(33 / 5))
    # U >= 24: 30j vs 33j -> 0, 24 vs 24j -> 90, -24 vs -20 -> 0
    assert phase_error_deg(U_TRUE, U_EST) == pytest.approx(30.0)
    assert crosstalk(U_TRUE, U_EST) == pytest.approx((2 + 1 + 8) / 3)
    # calls at 6: [T,F],[F,T],[T,T],[F,T] vs truth [T,F],[F,T],[T,T],[T,F]
    assert localisation(U_TRUE, np.abs(U_EST) >= 6) == pytest.approx(3 / 4)
    # positives 10, 33, 24, 20, 4 vs negatives 2, 1, 8: 14 of 15 pairs ordered right
    assert roc_auc(U_TRUE, np.abs(U_EST)) == pytest.approx(14 / 15)
    s = score(U_TRUE, U_EST, covered=np.array([[1, 1], [1, 0], [1, 1], [0, 1]], bool))
    assert s["coverage_95"] == 0.75 and s["n_conditions"] == 4


def test_score_refuses_bad_shapes_and_blind_rows():
    with pytest.raises(ValueError, match="shape"):
        score(U_TRUE[:, :1], U_EST[:, :1])
    bad = U_TRUE.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        score(bad, U_EST)


def test_cluster_bootstrap_of_a_difference():
    rng = np.random.default_rng(0)
    m = 60
    a = rng.normal(size=m) + 2.0  # method a is worse by 2 on average
    b = rng.normal(size=m)
    full, lo, hi = cluster_bootstrap(lambda i: np.mean(a[i] - b[i]), m, rng, n_boot=1000)
    assert lo < full < hi and lo > 1.0 and hi < 3.0
    se = np.std(a - b, ddof=1) / np.sqrt(m)
    assert hi - lo == pytest.approx(2 * 1.96 * se, rel=0.25)
    with pytest.raises(ValueError, match="resamples"):
        cluster_bootstrap(lambda i: 0.0, m, rng, n_boot=5)
