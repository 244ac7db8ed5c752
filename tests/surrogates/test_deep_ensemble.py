"""Deep ensemble: stacked forward, batched == sequential, early stopping, save/load, linear option."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from surrogate_fixtures import synthetic

from offline_tools.surrogates.deep_ensemble import DeepEnsemble, load_ensemble, save_ensemble
from offline_tools.surrogates.deep_ensemble_training import TrainSettings, member_generators, train_ensemble

TINY = TrainSettings(n_members=3, hidden=(16, 16), batch_size=64, max_epochs=4, patience=10, seed=7)


pytestmark = pytest.mark.usefixtures("torch_one_thread")


@pytest.fixture(scope="module")
def ds():
    return synthetic(n_queries=20, speeds=20)


def test_stacked_forward_equals_member_mlps():
    model = DeepEnsemble(3, (8, 8))
    model.init_members(member_generators(0, 3)[1])
    x = torch.randn(10, 5)
    out = model.forward_normalised(x)
    for m in range(3):
        h = x
        for i, (W, b) in enumerate(zip(model.weights, model.biases, strict=True)):
            h = h @ W[m] + b[m]
            h = torch.relu(h) if i < 2 else h
        torch.testing.assert_close(out[m], h)


def test_member_streams_do_not_depend_on_ensemble_size():
    a = DeepEnsemble(2, (8,))
    b = DeepEnsemble(5, (8,))
    a.init_members(member_generators(1, 2)[1])
    b.init_members(member_generators(1, 5)[1])
    torch.testing.assert_close(a.weights[0], b.weights[0][:2])


@pytest.mark.parametrize("dtype,tol", [("float64", 1e-10), ("float32", 1e-5)])
def test_batched_equals_sequential(ds, dtype, tol):
    s = replace(TINY, dtype=dtype, max_epochs=3, patience=10**6)
    bat, rb = train_ensemble(ds, replace(s, mode="batched"))
    seq, rs = train_ensemble(ds, replace(s, mode="sequential"))
    for p, q in zip(bat.parameters(), seq.parameters(), strict=True):
        torch.testing.assert_close(p, q, atol=tol, rtol=tol)
    assert rb["best_val_mse_normalised"] == pytest.approx(rs["best_val_mse_normalised"], rel=1e-4)


def test_batched_equals_sequential_with_members_stopping_at_different_epochs(ds):
    # min_delta large-ish and patience short: members stop at different epochs, the stack shrinks
    s = replace(TINY, n_members=4, dtype="float64", max_epochs=25, patience=2, min_delta=2e-2, lr=3e-3)
    bat, rb = train_ensemble(ds, replace(s, mode="batched"))
    seq, rs = train_ensemble(ds, replace(s, mode="sequential"))
    assert sum(rb["stopped_early"]) >= 2 and len(set(rb["best_epoch"])) >= 2  # the case under test
    assert rb["best_epoch"] == rs["best_epoch"]
    for p, q in zip(bat.parameters(), seq.parameters(), strict=True):
        torch.testing.assert_close(p, q, atol=1e-9, rtol=1e-9)


def test_early_stopping_keeps_best_weights(ds):
    # min_delta huge: only epoch 1 ever counts as an improvement, so training stops after
    # 1 + patience epochs and the kept weights are those after epoch 1
    s = replace(TINY, min_delta=1e6, patience=3, max_epochs=50, dtype="float64")
    model, rep = train_ensemble(ds, s)
    assert rep["best_epoch"] == [1, 1, 1] and rep["epochs_run"] == [4]
    one, _ = train_ensemble(ds, replace(s, max_epochs=1))
    for p, q in zip(model.parameters(), one.parameters(), strict=True):
        torch.testing.assert_close(p, q)


def test_predict_is_physical_mean_and_population_variance(ds):
    model, _ = train_ensemble(ds, TINY)
    mean, var = model.predict(ds.X[:30])
    members = model.predict_members(ds.X[:30])
    np.testing.assert_allclose(mean, members.mean(0), rtol=1e-6)
    np.testing.assert_allclose(var, members.var(0), rtol=1e-5, atol=1e-12)  # ddof=0
    assert mean.shape == var.shape == (30, 2) and np.all(var >= 0)
    # normalisation inside: a trained model's mean is on the data's scale (um), not ~0..1
    assert abs(mean.mean() - ds.Y.mean()) < 3 * ds.Y.std()


def test_save_load_round_trip_weights_only(ds, tmp_path):
    model, _ = train_ensemble(ds, TINY)
    save_ensemble(model, tmp_path / "de", model.metadata)
    state = torch.load(tmp_path / "de" / "model.pt", weights_only=True)
    assert {"x_mean", "x_std", "y_mean", "y_std", "weights.0", "biases.0"} <= set(state)
    meta = json.loads((tmp_path / "de" / "model.json").read_text())
    assert meta["architecture"]["hidden"] == [16, 16] and meta["dataset"]["model"]["sha256"] == "0" * 64
    assert meta["training"]["settings"]["seed"] == 7 and meta["inputs"][0] == "magnitude"
    back = load_ensemble(tmp_path / "de")
    for a, b in zip(model.predict(ds.X[:40]), back.predict(ds.X[:40]), strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="not a readable"):
        load_ensemble(tmp_path / "nowhere")


def test_linear_in_magnitude_zero_and_variance_scaling(ds):
    model, _ = train_ensemble(ds, replace(TINY, linear_in_magnitude=True))
    X = ds.X[:20].copy()
    m1, v1 = model.predict(X)
    X2 = X.copy()
    X2[:, 0] *= 0.5
    m2, v2 = model.predict(X2)
    np.testing.assert_allclose(m2, 0.5 * m1, rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(v2, 0.25 * v1, rtol=1e-4, atol=1e-12)
    X2[:, 0] = 0.0
    m0, v0 = model.predict(X2)
    assert np.all(m0 == 0) and np.all(v0 == 0)
