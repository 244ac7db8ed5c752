"""The ONNX graph of the ensemble equals the torch ensemble (plain and linear-in-magnitude)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
ort = pytest.importorskip("onnxruntime")

from offline_tools.deep_ensemble import DeepEnsemble  # noqa: E402
from offline_tools.onnx_export import IR_VERSION, OPSET, deep_ensemble_to_onnx  # noqa: E402
from offline_tools.surrogate_data import Normaliser  # noqa: E402

NAMES = ["magnitude", "location", "c_left", "c_right", "speed"]


@pytest.mark.parametrize("linear", [False, True])
def test_onnx_equals_torch(linear):
    rng = np.random.default_rng(0)
    X = np.column_stack(
        [
            rng.uniform(0, 1e-3, 500),
            rng.uniform(0.5, 1.1, 500),
            rng.uniform(5e-5, 1.5e-4, (500, 2)),
            rng.uniform(0, 4000, 500),
        ]
    )
    Y = np.abs(rng.normal(size=(500, 2))) * 3
    m = DeepEnsemble(4, (16, 16), linear_in_magnitude=linear)
    m.init_members([torch.Generator().manual_seed(k) for k in range(4)])
    norm = Normaliser.fit(X, Y, centre_outputs=not linear)
    if linear:
        norm = Normaliser(np.r_[0.0, norm.x_mean[1:]], np.r_[1e-3, norm.x_std[1:]], norm.y_mean, norm.y_std)
    m.set_normaliser(norm)
    proto = deep_ensemble_to_onnx(m, NAMES, ["q1", "q2"])
    assert proto.opset_import[0].version == OPSET and proto.ir_version == IR_VERSION
    sess = ort.InferenceSession(proto.SerializeToString(), providers=["CPUExecutionProvider"])
    mean, var = sess.run(["mean", "var"], {"x": X.astype(np.float32)})
    tm, tv = m.predict(X)
    np.testing.assert_allclose(mean, tm, rtol=1e-5, atol=1e-6 * np.abs(tm).max())
    np.testing.assert_allclose(var, tv, rtol=1e-4, atol=1e-6 * np.abs(tv).max())
