"""Normaliser round trips, the query-wise validation split, early stopping."""

from __future__ import annotations

import numpy as np
import pytest
from surrogate_fixtures import synthetic

from offline_tools.surrogates.data import EarlyStopping, Normaliser, split_by_query


def test_normaliser_round_trip_and_moments():
    ds = synthetic()
    n = Normaliser.fit(ds.X, ds.Y)
    Xn, Yn = n.x(ds.X), n.y(ds.Y)
    np.testing.assert_allclose(Xn.mean(0), 0, atol=1e-12)
    np.testing.assert_allclose(Xn.std(0), 1, atol=1e-12)
    np.testing.assert_allclose(n.y_inverse(Yn), ds.Y, rtol=1e-12, atol=1e-12)
    back = Normaliser.from_tensors(n.tensors())  # float32 tensors, as stored in a model
    np.testing.assert_allclose(back.y_inverse(n.y(ds.Y)), ds.Y, rtol=1e-6, atol=1e-6)


def test_uncentred_outputs_keep_zero():
    ds = synthetic()
    n = Normaliser.fit(ds.X, ds.Y, centre_outputs=False)
    assert np.all(n.y_mean == 0) and np.all(n.y(np.zeros((1, 2))) == 0)


def test_split_is_by_query_seeded_and_sized():
    ds = synthetic(n_queries=50)
    tr, va = split_by_query(ds, 0.1, np.random.default_rng(3))
    assert set(ds.query[tr]).isdisjoint(ds.query[va])
    assert len(np.unique(ds.query[va])) == 5 and tr.size + va.size == len(ds)
    tr2, va2 = split_by_query(ds, 0.1, np.random.default_rng(3))
    np.testing.assert_array_equal(va, va2)
    with pytest.raises(ValueError, match="fraction"):
        split_by_query(ds, 1.0, np.random.default_rng(0))


def test_early_stopping_rule():
    es = EarlyStopping(2, patience=3, min_delta=1e-4)
    losses = [[1.0, 1.0], [0.5, 0.99995], [0.4, 0.9], [0.4, 0.9], [0.4, 0.9], [0.4, 0.9]]
    for epoch, loss in enumerate(losses, 1):
        es.update(np.array(loss), epoch)
    # member 0 improved last at epoch 3 -> stopped after 3 more; member 1: 0.99995 is not an improvement
    assert es.best_epoch.tolist() == [3, 3]
    assert es.stopped.tolist() == [True, True]
    es2 = EarlyStopping(1, patience=2)
    es2.update(np.array([np.nan]), 1)
    es2.update(np.array([np.nan]), 2)
    assert es2.stopped[0]  # a diverged member stops
