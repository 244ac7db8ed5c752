"""The deep ensemble as ONE ONNX graph: normalisation, stacked members, mean and variance.

Built node by node with `onnx.helper` (no tracing), so the graph is exactly

    xn   = (x - x_mean) / x_std                        x: (B, 5) SI units, dynamic B
    h_0  = xn            (or xn[:, 1:] with linear_in_magnitude)
    h_l  = relu(h_{l-1} @ W_l + b_l)                   W_l: (M, in, out), MatMul broadcasts to (M, B, out)
    y_m  = (h_L [* xn[:, :1]]) * y_std + y_mean        (M, B, P) micrometres
    mean = ReduceMean_M(y_m),  var = ReduceMean_M((y_m - mean)^2)   population variance (seed Eq. 4.2)

Opset 17 and IR version 8 are pinned so onnxruntime builds from 1.13 on (edge devices lag)
load it; `onnx.checker` must pass.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["OPSET", "IR_VERSION", "ensemble_to_onnx", "deep_ensemble_to_onnx", "ensemble_session", "write_onnx"]

OPSET = 17
IR_VERSION = 8


def ensemble_to_onnx(
    weights: list[np.ndarray],
    biases: list[np.ndarray],
    x_mean,
    x_std,
    y_mean,
    y_std,
    linear_in_magnitude: bool,
    input_names: list[str],
    output_names: list[str],
    doc: str = "",
    dtype=np.float32,
):
    """An onnx.ModelProto for stacked member weights W_l (M, in, out) and biases b_l (M, 1, out)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    elem = {np.float32: TensorProto.FLOAT, np.float64: TensorProto.DOUBLE}[np.dtype(dtype).type]
    inits = []

    def const(name: str, arr) -> str:
        inits.append(numpy_helper.from_array(np.asarray(arr, dtype=dtype), name))
        return name

    nodes = [
        helper.make_node("Sub", ["x", const("x_mean", x_mean)], ["x_c"]),
        helper.make_node("Div", ["x_c", const("x_std", x_std)], ["xn"]),
    ]
    h = "xn"
    if linear_in_magnitude:
        inits.append(numpy_helper.from_array(np.array([1], dtype=np.int64), "one"))
        inits.append(numpy_helper.from_array(np.array([0], dtype=np.int64), "zero"))
        inits.append(numpy_helper.from_array(np.array([np.iinfo(np.int64).max], dtype=np.int64), "end"))
        inits.append(numpy_helper.from_array(np.array([1], dtype=np.int64), "axis1"))
        nodes.append(helper.make_node("Slice", ["xn", "one", "end", "axis1"], ["xn_rest"]))
        nodes.append(helper.make_node("Slice", ["xn", "zero", "one", "axis1"], ["xn_mag"]))
        h = "xn_rest"
    last = len(weights) - 1
    for i, (W, b) in enumerate(zip(weights, biases, strict=True)):
        nodes.append(helper.make_node("MatMul", [h, const(f"W{i}", W)], [f"z{i}"]))
        nodes.append(helper.make_node("Add", [f"z{i}", const(f"b{i}", b)], [f"a{i}"]))
        h = f"a{i}"
        if i < last:
            nodes.append(helper.make_node("Relu", [h], [f"h{i}"]))
            h = f"h{i}"
    if linear_in_magnitude:
        nodes.append(helper.make_node("Mul", [h, "xn_mag"], ["scaled"]))
        h = "scaled"
    nodes += [
        helper.make_node("Mul", [h, const("y_std", y_std)], ["ys"]),
        helper.make_node("Add", ["ys", const("y_mean", y_mean)], ["members"]),
        helper.make_node("ReduceMean", ["members"], ["mean"], axes=[0], keepdims=0),
        helper.make_node("Sub", ["members", "mean"], ["dev"]),
        helper.make_node("Mul", ["dev", "dev"], ["dev2"]),
        helper.make_node("ReduceMean", ["dev2"], ["var"], axes=[0], keepdims=0),
    ]
    n_in, n_out = len(input_names), len(output_names)
    graph = helper.make_graph(
        nodes,
        "deep_ensemble",
        [helper.make_tensor_value_info("x", elem, ["batch", n_in])],
        [
            helper.make_tensor_value_info("mean", elem, ["batch", n_out]),
            helper.make_tensor_value_info("var", elem, ["batch", n_out]),
        ],
        initializer=inits,
        doc_string=doc or f"inputs {input_names} (SI units); outputs {output_names}: mean um, var um^2",
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="offline-tools")
    model.ir_version = IR_VERSION
    onnx.checker.check_model(model, full_check=True)
    return model


def deep_ensemble_to_onnx(model, input_names: list[str], output_names: list[str]):
    """Export a trained :class:`offline_tools.surrogates.deep_ensemble.DeepEnsemble` (float32 graph)."""
    to = lambda t: t.detach().cpu().double().numpy()  # noqa: E731
    return ensemble_to_onnx(
        [to(W) for W in model.weights],
        [to(b) for b in model.biases],
        to(model.x_mean),
        to(model.x_std),
        to(model.y_mean),
        to(model.y_std),
        model.linear_in_magnitude,
        input_names,
        output_names,
    )


def ensemble_session(model, output_names: list[str] | None = None, threads: int = 1):
    """(onnxruntime session, serialised graph) of a trained ensemble, the way the edge runs it.

    Input and output names come from the model's metadata (outputs overridable), else the
    model's input table and q1, q2, ...
    """
    from edge_runtime.bundle import make_session

    from ..physics.rotor_model import INPUT_UNITS

    meta = getattr(model, "metadata", {})
    inputs = list(meta.get("inputs") or INPUT_UNITS)
    outputs = list(output_names or meta.get("outputs") or [f"q{j + 1}" for j in range(model.n_outputs)])
    blob = deep_ensemble_to_onnx(model, inputs, outputs).SerializeToString()
    return make_session(blob, threads), blob


def write_onnx(model, path: str | Path) -> Path:
    import onnx

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save_model(model, str(path))
    return path
