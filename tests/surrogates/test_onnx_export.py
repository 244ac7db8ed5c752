"""The ONNX graph of the ensemble equals the torch ensemble (plain and linear-in-magnitude)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
ort = pytest.importorskip("onnxruntime")

from offline_tools.surrogates.data import Normaliser  # noqa: E402
from offline_tools.surrogates.deep_ensemble import DeepEnsemble  # noqa: E402
from offline_tools.surrogates.onnx_export import IR_VERSION, OPSET, deep_ensemble_to_onnx  # noqa: E402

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


def test_sampler_predictors_agree(tmp_path):
    """`calibrate`/`bench dram --device`: the torch path and the onnxruntime path give the sampler
    the same mean and variance; a device that is not there is a clear error, not a crash."""
    from offline_tools.surrogates.deep_ensemble import save_ensemble
    from offline_tools.surrogates.predictor import surrogate_predictor

    rng = np.random.default_rng(1)
    X = np.column_stack(
        [
            rng.uniform(1e-4, 1e-3, 200),
            rng.uniform(0.5, 1.1, 200),
            rng.uniform(5e-5, 1.5e-4, (200, 2)),
            rng.uniform(10, 4000, 200),
        ]
    )
    m = DeepEnsemble(3, (16, 16))
    m.init_members([torch.Generator().manual_seed(k) for k in range(3)])
    m.set_normaliser(Normaliser.fit(X, np.abs(rng.normal(size=(200, 2))) * 3))
    save_ensemble(m, tmp_path / "de", {"inputs": NAMES, "outputs": ["q1", "q2"]})
    threads = torch.get_num_threads()
    try:
        (mo, vo), (mt, vt) = (surrogate_predictor(tmp_path / "de", d)[0](X) for d in ("onnx", "cpu"))
    finally:
        torch.set_num_threads(threads)
    assert mo.dtype == mt.dtype == np.float64 and mo.shape == mt.shape == (200, 2)
    np.testing.assert_allclose(mt, mo, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(vt, vo, rtol=1e-3, atol=1e-6)
    with pytest.raises(ValueError, match="--device"):
        surrogate_predictor(tmp_path / "de", "not-a-device")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA device"):
            surrogate_predictor(tmp_path / "de", "cuda")
