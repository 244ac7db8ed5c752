"""The rows surrogate.py sends to the ONNX session: the Jacobian stencil of ``evaluate`` and the grid rows of
``predict_many``, each checked against its definition (they are built without ``Bundle.predict``'s path)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from edge_runtime.surrogate import STATE_STEP_FRAC, SurrogateModel


class _Recording:
    """A session that records the rows of each call."""

    def __init__(self, session) -> None:
        self.session, self.rows = session, []

    def run(self, names, feed):
        self.rows.append(np.array(next(iter(feed.values()))))
        return self.session.run(names, feed)


def _stencil(model: SurrogateModel, x: np.ndarray, speed: float) -> np.ndarray:
    """The stencil of the module docstring, written out: row 0 the point, 1 + 2i / 2 + 2i state i up / down
    (a step of STATE_STEP_FRAC of its range, shortened at the domain's edge), then each consider parameter's pair."""
    names = model.bundle.input_names
    n, p = model.n, model.p
    c_step = model._c_step
    out = []
    for k in range(1 + 2 * (n + p)):
        xs, cs = x.copy(), model.c_mean.copy()
        if 1 <= k <= 2 * n:
            i, up = (k - 1) // 2, k % 2 == 1
            step = STATE_STEP_FRAC * (model.high[i] - model.low[i])
            xs[i] = min(x[i] + step, model.high[i]) if up else max(x[i] - step, model.low[i])
        elif k > 2 * n:
            j, up = (k - 1 - 2 * n) // 2, (k - 1 - 2 * n) % 2 == 0
            cs[j] += c_step[j] if up else -c_step[j]
        row = np.empty(len(names))
        row[[names.index(s) for s in model.state_names]] = xs
        row[[names.index(s) for s in model.consider_names]] = cs
        row[model._idx_speed] = speed
        out.append(row)
    return np.array(out, dtype=np.float32)


def test_evaluate_sends_the_stencil_of_its_definition(bundle):
    rec = _Recording(bundle.session)
    model = SurrogateModel(dataclasses.replace(bundle, session=rec))
    rng = np.random.default_rng(5)
    states = [model.low + rng.uniform(0, 1, model.n) * (model.high - model.low) for _ in range(20)]
    states += [model.low.copy(), model.high.copy()]  # the steps shortened at both edges
    for x in states:
        speed = float(rng.uniform(*model.speed_domain))
        rec.rows.clear()
        model.evaluate(x, speed)
        assert len(rec.rows) == 1 and rec.rows[0].dtype == np.float32
        np.testing.assert_array_equal(rec.rows[0], _stencil(model, x, speed))


def test_predict_many_equals_bundle_predict_bit_for_bit(bundle):
    model = SurrogateModel(bundle)
    rng = np.random.default_rng(6)
    X = model.low + rng.uniform(0, 1, (300, model.n)) * (model.high - model.low)
    speed = 2345.6
    mean, var = model.predict_many(X, speed)
    rows = np.empty((len(X), len(bundle.input_names)))
    rows[:, model._idx_state] = X
    rows[:, model._idx_consider] = model.c_mean
    rows[:, model._idx_speed] = speed
    ref_mean, _, ref_var = bundle.predict(rows)
    assert np.array_equal(mean, ref_mean) and np.array_equal(var, ref_var)


@pytest.mark.parametrize("output", [0, 1])
def test_predict_many_refuses_a_non_finite_output(bundle, output):
    class NanSession:
        def run(self, names, feed):
            outs = [o.copy() for o in bundle.session.run(names, feed)]
            outs[output][-1, 1] = np.nan  # the last row's second output
            return outs

    model = SurrogateModel(bundle)
    model.bundle = dataclasses.replace(bundle, session=NanSession())
    with pytest.raises(FloatingPointError, match="not finite"):
        model.predict_many(model.low + np.linspace(0.1, 0.9, 5)[:, None] * (model.high - model.low), 3000.0)


def test_the_stencils_of_several_speeds_in_one_call_equal_one_call_each(bundle):
    """evaluate_speeds (the handover's: one ONNX call) gives what evaluate gives at each speed, bit for bit."""
    model = SurrogateModel(bundle)
    x = model.low + 0.37 * (model.high - model.low)
    speeds = (2100.0, 2650.0, 3300.0)
    for one, many in zip([model.evaluate(x, w) for w in speeds], model.evaluate_speeds(x, speeds), strict=True):
        for a, b in zip(one, many, strict=True):
            np.testing.assert_array_equal(a, b)
