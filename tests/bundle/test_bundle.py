"""export-bundle and the edge loader: a good bundle loads without torch; bad ones are refused."""

from __future__ import annotations

import copy
import json
import os

import numpy as np
import pytest

torch = pytest.importorskip("torch")
jsonschema = pytest.importorskip("jsonschema")

from edge_runtime.bundle import BundleError, load_bundle, load_schema  # noqa: E402
from edge_runtime.schema_check import SchemaError, validate  # noqa: E402
from edge_runtime.variance_scaling import BinwiseVarianceScaler  # noqa: E402
from offline_tools.bundle.balance_quality import permissible_unbalance  # noqa: E402
from offline_tools.bundle.export import export_bundle  # noqa: E402
from offline_tools.physics.rotor_model import load_model  # noqa: E402
from offline_tools.surrogates.data import Normaliser  # noqa: E402
from offline_tools.surrogates.deep_ensemble import DeepEnsemble, save_ensemble  # noqa: E402
from offline_tools.uncertainty.experiment import save_calibrators  # noqa: E402


@pytest.fixture(scope="module")
def bundle_dir(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bundle")
    spec = load_model()
    rng = np.random.default_rng(0)
    X = np.column_stack(
        [
            rng.uniform(0, 1e-3, 300),
            rng.uniform(0.5, 1.1, 300),
            rng.uniform(5e-5, 1.5e-4, (300, 2)),
            rng.uniform(0, 4000, 300),
        ]
    )
    m = DeepEnsemble(3, (8, 8))
    m.init_members([torch.Generator().manual_seed(k) for k in range(3)])
    m.set_normaliser(Normaliser.fit(X, np.abs(rng.normal(size=(300, 2)))))
    de = save_ensemble(
        m,
        tmp / "de",
        {
            "inputs": ["magnitude", "location", "c_left", "c_right", "speed"],
            "outputs": ["q1", "q2"],
            "dataset": {"model": {"sha256": spec.source_sha256}},
        },
    )
    cals = [BinwiseVarianceScaler(2, n, np.array([0.1, 1.0]), np.array([1.5, 2.0])) for n in ("q1", "q2")]
    save_calibrators(de / "bvs.json", cals, {})
    calib = {
        "kind": "clearance_calibration",
        "parameters": ["c_left", "c_right"],
        "unit": "m",
        "posterior_mean": [9e-5, 1.3e-4],
        "posterior_cov": [[1e-12, 0], [0, 1e-12]],
        "converged": True,
        "convergence": {"parameters": {"c_left": {"rhat": 1.001, "ess_bulk": 900.0}}},
        "sensor_noise_um": 0.01,
        "variance_mode": "bvs",
        "surrogate_weights_sha256": json.loads((de / "model.json").read_text())["weights_sha256"],
    }
    (tmp / "calib.json").write_text(json.dumps(calib))
    out = tmp / "exported"
    export_bundle(de, de / "bvs.json", tmp / "calib.json", out)
    return out, m, X


def test_bundle_evaluates_in_a_process_without_torch_or_scipy(bundle_dir, run_isolated):
    out, model, X = bundle_dir
    code = f"""
b = load_bundle({str(out)!r})
X = np.array({X[:5].tolist()!r})
mean, var, cvar = b.predict(X)
print(json.dumps({{"mean": mean.tolist(), "var": var.tolist(), "cvar": cvar.tolist()}}))
"""
    got = run_isolated(code)
    tm, tv = model.predict(X[:5])
    np.testing.assert_allclose(got["mean"], tm, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(got["var"], tv, rtol=1e-4, atol=1e-9)
    assert np.all(np.array(got["cvar"]) >= 1.5 * np.array(got["var"]) - 1e-12)


def test_alarm_threshold_is_iso_21940(bundle_dir):
    out, _, _ = bundle_dir
    doc = json.loads((out / "calibration.json").read_text())
    spec = load_model()
    alarm = doc["filter"]["alarm"]
    assert alarm["permissible_unbalance_kg_m"] == pytest.approx(spec.total_mass * 2.5e-3 / 4000.0)
    assert permissible_unbalance(1000.0, 1000.0, 2.5) == pytest.approx(2.5e-3)
    with pytest.raises(ValueError, match="rotor mass"):
        permissible_unbalance(0.0, 100.0)


def _copy(bundle_dir, tmp_path):
    out, _, _ = bundle_dir
    d = tmp_path / "b"
    d.mkdir()
    for f in ("ensemble.onnx", "calibration.json"):
        (d / f).write_bytes((out / f).read_bytes())
    return d, json.loads((d / "calibration.json").read_text())


def test_missing_file(bundle_dir, tmp_path):
    d, _ = _copy(bundle_dir, tmp_path)
    (d / "ensemble.onnx").unlink()
    with pytest.raises(BundleError, match="ensemble.onnx: missing file"):
        load_bundle(d)


def test_schema_mismatch_and_unknown_version(bundle_dir, tmp_path):
    d, doc = _copy(bundle_dir, tmp_path)
    bad = copy.deepcopy(doc)
    del bad["sensor_noise_um"]
    (d / "calibration.json").write_text(json.dumps(bad))
    with pytest.raises(BundleError, match="calibration.json: does not match .*sensor_noise_um"):
        load_bundle(d)
    bad = {**doc, "schema_version": 99}
    (d / "calibration.json").write_text(json.dumps(bad))
    with pytest.raises(BundleError, match="unknown schema_version 99"):
        load_bundle(d)
    (d / "calibration.json").write_text("{not json")
    with pytest.raises(BundleError, match="not readable JSON"):
        load_bundle(d)


def test_tampered_onnx_is_refused(bundle_dir, tmp_path):
    d, _ = _copy(bundle_dir, tmp_path)
    raw = bytearray((d / "ensemble.onnx").read_bytes())
    raw[-1] ^= 0xFF
    (d / "ensemble.onnx").write_bytes(bytes(raw))
    with pytest.raises(BundleError, match=r"sha256 .* differs .*\(tampered with or swapped\)"):
        load_bundle(d)


def test_io_names_must_match(bundle_dir, tmp_path):
    d, doc = _copy(bundle_dir, tmp_path)
    doc["surrogate"]["onnx_outputs"] = ["mu", "sigma2"]
    (d / "calibration.json").write_text(json.dumps(doc))
    with pytest.raises(BundleError, match="do not match calibration.json"):
        load_bundle(d)


def test_edge_validator_agrees_with_jsonschema(bundle_dir):
    out, _, _ = bundle_dir
    doc = json.loads((out / "calibration.json").read_text())
    schema = load_schema()
    mutations = [
        lambda x: x.pop("filter"),
        lambda x: x.__setitem__("sensor_noise_um", -1.0),
        lambda x: x.__setitem__("sensor_noise_um", True),
        lambda x: x["surrogate"].__setitem__("opset", 17.5),
        lambda x: x["surrogate"].__setitem__("extra", 1),
        lambda x: x["influential_parameters"].__setitem__("variance_mode", "exact"),
        lambda x: x["variance_calibration"][0]["factors"].__setitem__(0, 0.0),
        lambda x: x["surrogate"].__setitem__("onnx_outputs", ["a"]),
        lambda x: x["model"].__setitem__("sha256", "abc"),
        lambda x: x["filter"].__setitem__("consider_update", 1.5),  # above its maximum
        lambda x: x["filter"].__setitem__("consider_update", 0.5),
        lambda x: None,
    ]
    for mutate in mutations:
        d = copy.deepcopy(doc)
        mutate(d)
        ours = True
        try:
            validate(d, schema)
        except SchemaError:
            ours = False
        ref = jsonschema.Draft202012Validator(schema).is_valid(d)
        assert ours == ref, mutate


def test_candidate_measurement_and_choice(bundle_dir):
    """`bench bundle`'s measurement on a tiny ensemble: accuracy, ENCE, latency, ONNX == torch."""
    from offline_tools.bundle.selection import (
        FILTER_BATCH,
        choose,
        evaluate_candidate,
        int8_table,
        markdown_table,
    )
    from offline_tools.physics.dataset import Dataset  # noqa: F401 - only its fields are used below

    out, model, X = bundle_dir
    de = out.parent / "de"

    class _Test:  # the two fields evaluate_candidate reads
        pass

    test = _Test()
    test.X = X
    test.Y = model.predict(X)[0] + 0.01  # a known constant error of 0.01 um
    row = evaluate_candidate(de, test, repeats=20, int8=True)
    assert row["rmse_q1_um"] == pytest.approx(0.01, rel=1e-3) and row["rmse_q2_um"] == pytest.approx(0.01, rel=1e-3)
    assert row["onnx_vs_torch_mean_normwise"] <= 1e-5 and row["onnx_vs_torch_var_normwise"] <= 1e-5
    assert row["latency_batch1_ms"] > 0 and row[f"latency_batch{FILTER_BATCH}_ms"] > 0
    assert row["ence_bvs_q1"] >= 0 and row["test_rows"] == X.shape[0]
    slow = {**row, "candidate": "slow", "nrmse_mean": 0.0, f"latency_batch{FILTER_BATCH}_ms": 1e3}
    assert choose([row, slow])["candidate"] == str(de)  # the more accurate one is too slow
    with pytest.raises(ValueError, match="no candidate"):
        choose([slow])
    assert "(chosen)" in markdown_table([row], ["q1", "q2"], chosen=str(de))
    assert row["int8_onnx_bytes"] > 0 and row["int8_rmse_q1_um"] > 0  # measured, not copied
    assert "int8" in int8_table([row], ["q1", "q2"])


def test_bundle_from_the_environment(bundle_dir, monkeypatch, tmp_path):
    out, _, _ = bundle_dir
    monkeypatch.setenv("EDGE_DIAG_BUNDLE", str(out))
    assert load_bundle().path == out
    monkeypatch.setenv("EDGE_DIAG_BUNDLE", str(tmp_path / "nowhere"))
    with pytest.raises(BundleError, match="missing file"):
        load_bundle()


def test_committed_default_bundle(solver, run_isolated):
    """exported/six_stage_compressor/ loads with no bundle named, in a fresh process where torch,
    scipy, ROSS and offline_tools cannot be imported; it carries a converged BVS calibration, and
    its ensemble reproduces the exact simulator's run-up at the calibration's ground truth to
    within a few test RMSEs."""
    truth = np.array([3e-4, 0.636, 9e-5, 1.3e-4])
    speeds = np.linspace(80.0, 4000.0, 50)
    X = np.column_stack([np.tile(truth, (50, 1)), speeds])
    code = f"""
b = load_bundle()
mean, var, cvar = b.predict(np.array({X.tolist()!r}))
print(json.dumps({{"path": str(b.path), "ip": b.config["influential_parameters"],
                  "mean": mean.tolist(), "var": var.tolist(), "cvar": cvar.tolist()}}))
"""
    env = {k: v for k, v in os.environ.items() if k != "EDGE_DIAG_BUNDLE"}
    got = run_isolated(code, env)
    assert got["path"].endswith("exported/six_stage_compressor")
    ip = got["ip"]
    assert ip["converged"] and ip["variance_mode"] == "bvs" and ip["rhat_max"] <= 1.01
    exact = solver.response(truth[None], speeds).amplitude_um[0]
    rmse = np.sqrt(np.mean((np.array(got["mean"]) - exact) ** 2, axis=0))
    assert np.all(rmse < 0.2), rmse
    assert np.all(np.array(got["cvar"]) > 0) and np.all(np.array(got["var"]) >= 0)


def test_export_refuses_a_calibration_from_another_surrogate(bundle_dir, tmp_path):
    out, _, _ = bundle_dir
    de = out.parent / "de"
    calib = json.loads((out.parent / "calib.json").read_text())
    for change in ({"surrogate_weights_sha256": "0" * 64}, {"surrogate_weights_sha256": None, "surrogate": "x"}):
        bad = tmp_path / "other.json"
        bad.write_text(json.dumps({**calib, **change}))
        with pytest.raises(ValueError, match="allow-other-surrogate"):
            export_bundle(de, de / "bvs.json", bad, tmp_path / "b")
    export_bundle(de, de / "bvs.json", bad, tmp_path / "b", allow_other_surrogate=True)
    assert load_bundle(tmp_path / "b").config["influential_parameters"]["converged"]
