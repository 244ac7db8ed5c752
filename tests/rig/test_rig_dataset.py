"""The rig data loader: the shipped file, validation errors that name the problem, grouped splits."""

from __future__ import annotations

import numpy as np
import pytest
from rig_fixtures import synthetic_rig, write_csv

from offline_tools.rig.dataset import (
    RigDataError,
    extrapolation_split,
    grouped_folds,
    load_rig_data,
)


def test_shipped_file_has_the_documented_campaign():
    rec = load_rig_data()
    assert len(rec) == 561
    assert len(rec.conditions(labelled=True)) == 85 and len(rec.conditions(labelled=False)) == 10
    assert rec.labelled.sum() == 510
    assert np.all(np.isnan(rec.unbalance[~rec.labelled]))  # blind labels are never read
    # 48 g mm at 0 deg on disk 1 only: the trial run the ICM uses
    assert rec.condition_unbalance(["A007"])[0].tolist() == [48 + 0j, 0j]


def test_round_trip_of_a_synthetic_file(tmp_path):
    rng = np.random.default_rng(0)
    rig = synthetic_rig(rng)
    rec = load_rig_data(write_csv(tmp_path / "f.csv", rig, rng))
    A, V0, conds, _, _ = rig
    assert rec.conditions(labelled=True) == list(conds)
    np.testing.assert_allclose(rec.mean_x1("A003", "N2"), V0["N2"] + A["N2"] @ conds["A003"][0], atol=1e-12)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: t.replace("plane2_y_1x_im", "plane2_y_1x_imag", 1), "missing columns"),
        (lambda t: t.replace(",N2,", ",N3,", 1), "speed_id = 'N3'"),
        (lambda t: t.replace("A_severity", "A_sev", 1), "unknown block 'A_sev'"),
        (lambda t: _break_number(t), "is not a number"),
    ],
)
def test_bad_files_are_refused_with_the_reason(tmp_path, edit, message):
    rng = np.random.default_rng(1)
    path = write_csv(tmp_path / "f.csv", synthetic_rig(rng), rng)
    path.write_text(edit(path.read_text()))
    with pytest.raises(RigDataError, match=message):
        load_rig_data(path)


def _break_number(text: str) -> str:
    lines = text.splitlines()
    cells = lines[3].split(",")
    cells[-1] = "0.1.2"
    lines[3] = ",".join(cells)
    return "\n".join(lines) + "\n"


def test_missing_file_and_missing_speed(tmp_path):
    with pytest.raises(RigDataError, match="cannot read"):
        load_rig_data(tmp_path / "nope.csv")
    rng = np.random.default_rng(2)
    path = write_csv(tmp_path / "f.csv", synthetic_rig(rng), rng)
    lines = path.read_text().splitlines()
    kept = [ln for ln in lines if not (ln.startswith("A003,") and ",N2," in ln)]
    path.write_text("\n".join(kept) + "\n")
    with pytest.raises(RigDataError, match="'A003' lacks a speed"):
        load_rig_data(path)


def test_folds_partition_conditions_and_the_extrapolation_split():
    rec = load_rig_data()
    conds = rec.conditions(labelled=True)
    folds = grouped_folds(conds, 5, np.random.default_rng(0))
    flat = [c for f in folds for c in f]
    assert sorted(flat) == sorted(conds) and len(flat) == len(set(flat))
    assert max(map(len, folds)) - min(map(len, folds)) <= 1
    train, test = extrapolation_split(rec, conds)
    tot = lambda cs: np.abs(rec.condition_unbalance(cs)).sum(axis=1)  # noqa: E731
    assert tot(train).max() < 36 <= tot(test).min() and len(train) + len(test) == len(conds)
    with pytest.raises(ValueError, match="folds"):
        grouped_folds(conds[:3], 5, np.random.default_rng(0))
