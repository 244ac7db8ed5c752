"""`offline-tools bench bundle`: measure candidate ensembles for the default bundle.

For each candidate (a trained deep-ensemble directory with its `bvs.json` from `offline-tools
uq`) on the common test set, through the ONNX graph the edge would run:

- test RMSE per output (micrometres) and normalised by the output's standard deviation;
- ENCE per output with the raw and with the BVS-corrected variance (40 equal-count bins);
- onnxruntime latency, one thread, at batch 1 and at the batch the online filter evaluates
  per frame (`FILTER_BATCH`), median of many calls after warm-up (milliseconds);
- the size of `ensemble.onnx` (bytes);
- equivalence of the ONNX graph with the torch ensemble (both float32) on every test row,
  for the mean and the variance: the norm-wise relative difference max|onnx - torch| /
  max|torch| per output (the largest over outputs), and, stricter, the element-wise relative
  difference |onnx - torch| / |torch| (its 99.9 % quantile and maximum). Element-wise is
  dominated by amplitudes near zero (imbalance magnitude ~0), where float32 rounding in two
  different summation orders is all that differs.

With `int8=True` the same graph is also quantised dynamically to int8 weights
(`onnxruntime.quantization.quantize_dynamic`, MatMulInteger) and measured the same way (keys
prefixed `int8_`); the float32 graph is what the bundle ships.

Selection rule (`choose`): among candidates whose graph fits `max_bytes` and whose
filter-batch latency fits `max_latency_ms`, the one with the lowest mean normalised RMSE.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

__all__ = ["FILTER_BATCH", "evaluate_candidate", "choose", "markdown_table", "int8_table"]

FILTER_BATCH = 5
"""Rows the online filter evaluates per frame: the state (magnitude, location) and its +-h
perturbations for a central-difference Jacobian, 1 + 2 x 2."""


def _latency_ms(sess, x: np.ndarray, repeats: int) -> float:
    feed = {"x": x.astype(np.float32)}
    for _ in range(20):
        sess.run(None, feed)
    t = np.empty(repeats)
    for k in range(repeats):
        t0 = time.perf_counter()
        sess.run(None, feed)
        t[k] = time.perf_counter() - t0
    return float(np.median(t) * 1e3)


def _rel_diff(a: np.ndarray, b: np.ndarray) -> dict:
    """Norm-wise (per output, largest) and element-wise relative differences of a from b."""
    normwise = np.max(np.abs(a - b).max(axis=0) / np.abs(b).max(axis=0))
    with np.errstate(divide="ignore", invalid="ignore"):
        elem = np.abs(a - b) / np.abs(b)
    elem = elem[np.isfinite(elem)]
    return {
        "normwise": float(normwise),
        "elementwise_q999": float(np.quantile(elem, 0.999)),
        "elementwise_max": float(elem.max()),
    }


def _int8(blob: bytes) -> bytes:
    import tempfile

    from onnxruntime.quantization import QuantType, quantize_dynamic

    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "f32.onnx", Path(tmp) / "int8.onnx"
        src.write_bytes(blob)
        quantize_dynamic(str(src), str(dst), weight_type=QuantType.QInt8)
        return dst.read_bytes()


def _accuracy(row: dict, prefix: str, test, mean, var, bvs, eval_bins: int) -> None:
    from ..uncertainty.metrics import ence

    for j, cal in enumerate(bvs):
        y, m, v = test.Y[:, j], mean[:, j], np.maximum(var[:, j], 1e-12)
        rmse = float(np.sqrt(np.mean((y - m) ** 2)))
        row[f"{prefix}rmse_{cal.output}_um"] = rmse
        row[f"{prefix}nrmse_{cal.output}"] = rmse / float(np.std(y))
        row[f"{prefix}ence_raw_{cal.output}"] = ence(y, m, v, eval_bins)
        row[f"{prefix}ence_bvs_{cal.output}"] = ence(y, m, cal.transform(v), eval_bins)
    row[f"{prefix}nrmse_mean"] = float(np.mean([row[f"{prefix}nrmse_{c.output}"] for c in bvs]))


def evaluate_candidate(de_dir: str | Path, test, repeats: int = 2000, eval_bins: int = 40, int8: bool = False) -> dict:
    """Measure one candidate on `test` (a Dataset); see the module docstring."""
    from edge_runtime.bundle import make_session

    from ..surrogates.deep_ensemble import load_ensemble
    from ..surrogates.evaluation import single_thread
    from ..surrogates.onnx_export import ensemble_session
    from ..uncertainty.experiment import load_calibrators

    de_dir = Path(de_dir)
    model = load_ensemble(de_dir)
    bvs = load_calibrators(de_dir / "bvs.json")
    sess, blob = ensemble_session(model, [c.output for c in bvs], threads=1)
    mean, var = (a.astype(np.float64) for a in sess.run(["mean", "var"], {"x": test.X.astype(np.float32)}))
    with single_thread():
        t_mean, t_var = model.predict(test.X)
    row: dict = {"candidate": str(de_dir), "architecture": model.architecture(), "onnx_bytes": len(blob)}
    _accuracy(row, "", test, mean, var, bvs, eval_bins)
    for name, a, b in (("mean", mean, t_mean), ("var", var, t_var)):
        for k, v in _rel_diff(a, np.asarray(b, dtype=np.float64)).items():
            row[f"onnx_vs_torch_{name}_{k}"] = v
    row["test_rows"] = int(test.X.shape[0])
    row["latency_batch1_ms"] = _latency_ms(sess, test.X[:1], repeats)
    row[f"latency_batch{FILTER_BATCH}_ms"] = _latency_ms(sess, test.X[:FILTER_BATCH], repeats)
    if int8:
        q = _int8(blob)
        qs = make_session(q, threads=1)
        qm, qv = (a.astype(np.float64) for a in qs.run(["mean", "var"], {"x": test.X.astype(np.float32)}))
        row["int8_onnx_bytes"] = len(q)
        _accuracy(row, "int8_", test, qm, qv, bvs, eval_bins)
        row["int8_latency_batch1_ms"] = _latency_ms(qs, test.X[:1], repeats)
        row[f"int8_latency_batch{FILTER_BATCH}_ms"] = _latency_ms(qs, test.X[:FILTER_BATCH], repeats)
    return row


def choose(rows: list[dict], max_bytes: int = 5_000_000, max_latency_ms: float = 5.0) -> dict:
    """The candidate to ship (see the module docstring); ValueError when none qualifies."""
    key = f"latency_batch{FILTER_BATCH}_ms"
    ok = [r for r in rows if r["onnx_bytes"] <= max_bytes and r[key] <= max_latency_ms]
    if not ok:
        raise ValueError(f"no candidate fits {max_bytes} bytes and {max_latency_ms} ms at batch {FILTER_BATCH}")
    return min(ok, key=lambda r: (r["nrmse_mean"], r[key]))


def markdown_table(rows: list[dict], outputs: list[str], chosen: str | None = None) -> str:
    """The selection table for docs/bundle.md."""
    head = ["candidate", "members x layers x width", "linear in m", "ONNX [kB]"]
    for o in outputs:
        head += [f"RMSE {o} [um]", f"ENCE {o} raw -> BVS"]
    head += ["batch 1 [ms]", f"batch {FILTER_BATCH} [ms]", "ONNX vs torch: mean, var (norm-wise rel.)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        a = r["architecture"]
        name = Path(r["candidate"]).name + (" **(chosen)**" if r["candidate"] == chosen else "")
        cells = [
            name,
            f"{a['n_members']} x {len(a['hidden'])} x {a['hidden'][0]}",
            "yes" if a.get("linear_in_magnitude") else "no",
            f"{r['onnx_bytes'] / 1e3:.0f}",
        ]
        for o in outputs:
            cells += [f"{r[f'rmse_{o}_um']:.4f}", f"{r[f'ence_raw_{o}']:.3f} -> {r[f'ence_bvs_{o}']:.3f}"]
        cells += [
            f"{r['latency_batch1_ms']:.3f}",
            f"{r[f'latency_batch{FILTER_BATCH}_ms']:.3f}",
            f"{r['onnx_vs_torch_mean_normwise']:.1e}, {r['onnx_vs_torch_var_normwise']:.1e}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def int8_table(rows: list[dict], outputs: list[str]) -> str:
    """float32 vs int8 (dynamic quantisation) for the candidates measured with int8=True."""
    head = ["candidate", "graph", "ONNX [kB]"]
    for o in outputs:
        head += [f"RMSE {o} [um]", f"ENCE {o} after BVS"]
    head += ["batch 1 [ms]", f"batch {FILTER_BATCH} [ms]"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        if "int8_onnx_bytes" not in r:
            continue
        for label, p in (("float32", ""), ("int8", "int8_")):
            cells = [Path(r["candidate"]).name, label, f"{r[f'{p}onnx_bytes'] / 1e3:.0f}"]
            for o in outputs:
                cells += [f"{r[f'{p}rmse_{o}_um']:.4f}", f"{r[f'{p}ence_bvs_{o}']:.3f}"]
            cells += [f"{r[f'{p}latency_batch1_ms']:.3f}", f"{r[f'{p}latency_batch{FILTER_BATCH}_ms']:.3f}"]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
