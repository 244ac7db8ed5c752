"""The ICM comparator: exact on a noiseless linear rig, and the source's published figures on the real file."""

from __future__ import annotations

import numpy as np
import pytest
from rig_fixtures import synthetic_rig, write_csv

from offline_tools.rig.dataset import extrapolation_split, load_rig_data
from offline_tools.rig.icm import CALIBRATION_CONDITIONS, fit_icm, icm_estimates
from offline_tools.rig.scoring import r2pred, score


def test_icm_recovers_the_unbalance_of_a_noiseless_linear_rig(tmp_path):
    rng = np.random.default_rng(3)
    rig = synthetic_rig(rng)
    rec = load_rig_data(write_csv(tmp_path / "f.csv", rig, rng))
    model = fit_icm(rec)
    np.testing.assert_allclose(model.A["N1"], rig[0]["N1"], atol=1e-12)
    conds = [c for c in rec.conditions(labelled=True) if c not in CALIBRATION_CONDITIONS]
    np.testing.assert_allclose(icm_estimates(model, rec, conds), rec.condition_unbalance(conds), atol=1e-9)


def test_icm_refuses_a_trial_run_on_both_planes(tmp_path):
    rng = np.random.default_rng(4)
    rec = load_rig_data(write_csv(tmp_path / "f.csv", synthetic_rig(rng), rng))
    with pytest.raises(ValueError, match="must load plane 1 only"):
        fit_icm(rec, trials=("B030", "A015"))


def test_reproduces_the_published_condition_level_icm_figures():
    """Source README: RMSE 8.81 g mm, MAE 6.46, localisation 51.2 %, cross-talk 11.82, phase 22.9 deg (U >= 24),
    R2pred 0.41 on the magnitude-extrapolating split."""
    rec = load_rig_data()
    conds = [c for c in rec.conditions(labelled=True) if c not in CALIBRATION_CONDITIONS]
    s = score(rec.condition_unbalance(conds), icm_estimates(fit_icm(rec), rec, conds))
    assert s["n_conditions"] == 82
    assert round(s["rmse_gmm"], 2) == 8.81 and round(s["mae_gmm"], 2) == 6.46
    assert round(100 * s["localisation"], 1) == 51.2 and round(s["crosstalk_gmm"], 2) == 11.82
    assert round(s["phase_err_deg_hi"], 1) == 22.9
    _, test = extrapolation_split(rec, conds)
    assert round(r2pred(rec.condition_unbalance(test), icm_estimates(fit_icm(rec), rec, test)), 2) == 0.41
