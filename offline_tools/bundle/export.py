"""`export-bundle`: write `ensemble.onnx` + `calibration.json`, the one contract with the edge.

    export-bundle --de runs/de_default --calibration docs/calibration/noise0.01_bvs.json
    export-bundle --influence-table runs/rk4_rig_table.npz --out exported/rk4_rig     # a linear model's table

The ensemble becomes one ONNX graph (`onnx_export`); calibration.json gathers the model
identity, input domain, outputs, the BVS calibrators, the calibrated clearances, the sensor
noise, defaults for the online filter and the alarm threshold (ISO 21940-11), the per-frame
time budget, the graph's sha256 and creation metadata; for an ensemble linear in its magnitude,
the graph's magnitude-affine constants (`magnitude_affine`). The JSON is validated against
`edge_runtime/calibration.schema.json` with `jsonschema` and with the edge's own validator,
and the written bundle is loaded back by the edge loader before the command succeeds.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np

from edge_runtime.bundle import SCHEMA_VERSION, BundleError, load_bundle, load_schema, sha256_of

from ..physics.rotor_model import INPUT_UNITS, load_model
from .balance_quality import GRADE_TURBO_COMPRESSOR_MM_S, permissible_unbalance
from .magnitude_affine import magnitude_affine_from_onnx

__all__ = ["build_calibration_json", "export_bundle", "write_bundle_files", "main"]


def _tool_version() -> str:
    try:
        return version("rotor-imbalance-diagnosis")
    except PackageNotFoundError:
        return "unknown"


def build_calibration_json(
    spec,
    model_meta: dict,
    arch: dict,
    bvs: list,
    calib: dict,
    onnx_sha: str,
    noise_um: float,
    grade_mm_s: float,
    alarm_override: float | None,
    time_budget_s: float,
    command: str,
) -> dict:
    """Assemble calibration.json (schema version 1) from its parts."""
    r = spec.ranges
    inputs = [{"name": n, "unit": u, "low": r[n].low, "high": r[n].high} for n, u in INPUT_UNITS.items()]
    outputs = [{"name": n, "unit": "um", "variance_unit": "um^2"} for n in model_meta.get("outputs", ["q1", "q2"])]
    u_per = permissible_unbalance(spec.total_mass, r["speed"].high, grade_mm_s)
    conv = calib.get("convergence", {})
    rhat = [p["rhat"] for p in conv.get("parameters", {}).values()] or [float("nan")]
    ess = [p["ess_bulk"] for p in conv.get("parameters", {}).values()] or [0.0]
    # Online state: the imbalance (magnitude, location); clearances stay at their calibrated mean.
    lo = np.array([r["magnitude"].low, r["location"].low])
    hi = np.array([r["magnitude"].high, r["location"].high])
    return {
        "schema_version": SCHEMA_VERSION,
        "name": spec.name,
        "model": {"name": spec.name, "sha256": spec.source_sha256},
        "surrogate": {
            "file": "ensemble.onnx",
            "sha256": onnx_sha,
            "onnx_input": "x",
            "onnx_outputs": ["mean", "var"],
            "opset": 17,
            "kind": "deep_ensemble",
            "architecture": arch,
        },
        "inputs": inputs,
        "outputs": outputs,
        "variance_calibration": [c.to_dict() for c in bvs],
        "influential_parameters": {
            "parameters": calib["parameters"],
            "unit": calib.get("unit", "m"),
            "posterior_mean": calib["posterior_mean"],
            "posterior_cov": calib["posterior_cov"],
            "converged": bool(calib.get("converged", False)),
            "rhat_max": float(np.nanmax(rhat)),
            "ess_bulk_min": float(np.min(ess)),
            "variance_mode": calib.get("variance_mode", "bvs"),
            "source": str(calib.get("_source", "")),
        },
        "sensor_noise_um": noise_um,
        "filter": {
            "state": ["magnitude", "location"],
            "initial_state": ((lo + hi) / 2).tolist(),
            # uniform prior over the training domain: variance (range)^2 / 12
            "initial_cov": np.diag((hi - lo) ** 2 / 12).tolist(),
            # per-frame random-walk variance the adaptation may not go below: (1e-3 of the range)^2
            "process_noise_floor": ((1e-3 * (hi - lo)) ** 2).tolist(),
            "adaptation": {"method": "innovation_matching", "window_frames": 20},
            "alarm": {
                "permissible_unbalance_kg_m": alarm_override or u_per,
                "method": "ISO 21940-11 U_per = m G / Omega_max" if not alarm_override else "user override",
                "grade_mm_s": grade_mm_s,
                "rotor_mass_kg": spec.total_mass,
                "max_service_speed_rad_s": r["speed"].high,
                "overridden": alarm_override is not None,
            },
        },
        "time_budget_s": time_budget_s,
        "created": {
            "tool_version": _tool_version(),
            "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
            "command": command,
        },
    }


def _check_same_surrogate(calib: dict, calib_path, de_dir: Path, meta: dict, allow: bool) -> None:
    """The clearance posterior was computed through one surrogate; shipping it with another one
    mixes two machines' worth of evidence. Refuse unless told otherwise."""
    if allow:
        return
    want = meta.get("weights_sha256")
    got = calib.get("surrogate_weights_sha256")
    if got is not None:
        if got != want:
            raise ValueError(
                f"{calib_path} was calibrated through an ensemble with weights sha256 {got[:16]}..., "
                f"not {de_dir} ({str(want)[:16]}...); rerun calibrate with it or pass --allow-other-surrogate"
            )
        return
    recorded = calib.get("surrogate")
    if recorded is None or Path(recorded).resolve() != Path(de_dir).resolve():
        raise ValueError(
            f"{calib_path} records surrogate {recorded!r}, not {de_dir}; rerun calibrate with it "
            "or pass --allow-other-surrogate"
        )


def export_bundle(
    de_dir: Path,
    bvs_path: Path,
    calib_path: Path,
    out: Path,
    model_path=None,
    noise_um=None,
    grade_mm_s=GRADE_TURBO_COMPRESSOR_MM_S,
    alarm_override=None,
    time_budget_s=0.5,
    command="export-bundle",
    allow_other_surrogate=False,
) -> dict:
    """Write the bundle into `out`; returns calibration.json as written."""

    from ..surrogates.deep_ensemble import load_ensemble
    from ..surrogates.onnx_export import deep_ensemble_to_onnx, write_onnx
    from ..uncertainty.experiment import load_calibrators

    spec = load_model(model_path)
    model = load_ensemble(de_dir)
    meta = getattr(model, "metadata", {})
    trained_on = ((meta.get("dataset") or {}).get("model") or {}).get("sha256")
    if trained_on and trained_on != spec.source_sha256:
        raise ValueError(
            f"{de_dir} was trained on model file sha256 {trained_on[:16]}..., not on "
            f"{spec.source_path} ({spec.source_sha256[:16]}...)"
        )
    bvs = load_calibrators(bvs_path)
    try:
        calib = json.loads(Path(calib_path).read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"{calib_path}: not a readable calibration result: {err}") from err
    if calib.get("kind") != "clearance_calibration":
        raise ValueError(f"{calib_path}: not a clearance calibration result (kind = {calib.get('kind')!r})")
    _check_same_surrogate(calib, calib_path, de_dir, meta, allow_other_surrogate)
    calib["_source"] = str(calib_path)
    noise = float(noise_um if noise_um is not None else calib["sensor_noise_um"])
    out.mkdir(parents=True, exist_ok=True)
    onnx_path = write_onnx(
        deep_ensemble_to_onnx(model, list(INPUT_UNITS), [o.output for o in bvs]), out / "ensemble.onnx.tmp"
    )
    arch = model.architecture()
    if arch.get("linear_in_magnitude"):
        # the constants the edge needs to evaluate many magnitudes with one row, as the graph holds them
        arch["magnitude_affine"] = magnitude_affine_from_onnx(onnx_path, list(INPUT_UNITS))
    doc = build_calibration_json(
        spec,
        meta,
        arch,
        bvs,
        calib,
        sha256_of(onnx_path),
        noise,
        grade_mm_s,
        alarm_override,
        time_budget_s,
        command,
    )
    return write_bundle_files(out, onnx_path, doc)


def write_bundle_files(out: Path, onnx_tmp: Path | None, doc: dict) -> dict:
    """Validate calibration.json `doc` (jsonschema and the edge's own validator), then put `onnx_tmp` in place
    as ensemble.onnx (None: the graph already there stays) and write calibration.json, and load the bundle
    back; returns `doc`.

    Nothing already in `out` is replaced before the document passes both validators, so a refused export
    leaves the previous bundle as it was (only the temporary ONNX file is removed)."""
    import jsonschema

    from edge_runtime.schema_check import SchemaError, validate

    try:
        try:
            jsonschema.validate(doc, load_schema())
        except jsonschema.ValidationError as err:
            raise ValueError(f"calibration.json would not match its schema: {err.message} at {list(err.path)}") from err
        try:
            validate(doc, load_schema())
        except SchemaError as err:
            raise ValueError(f"calibration.json would not pass the edge's schema check: {err}") from err
    except ValueError:
        if onnx_tmp is not None:
            onnx_tmp.unlink(missing_ok=True)
        raise
    if onnx_tmp is not None:
        onnx_tmp.replace(out / "ensemble.onnx")
    tmp = out / "calibration.json.tmp"
    tmp.write_text(json.dumps(doc, indent=2))
    tmp.replace(out / "calibration.json")
    load_bundle(out)  # the edge's own checks must pass on what we wrote
    return doc


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="export-bundle",
        description="Write the ONNX graph and calibration.json: of a deep ensemble (--de, with --calibration), or of "
        "a model linear in its state tabulated over speed (--influence-table, e.g. `offline-tools rig-table`).",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--de", help="trained deep-ensemble directory")
    src.add_argument("--influence-table", metavar="FILE",
                     help="influence table (.npz) of a model linear in its state (bundle/influence_table.py)")
    p.add_argument("--bvs", help="BVS calibrators (default <de>/bvs.json, written by `offline-tools uq`)")
    p.add_argument("--calibration", help="clearance calibration result JSON (`offline-tools calibrate`; with --de)")
    p.add_argument("--model", help="rotor model file (default: the embedded six-stage compressor)")
    p.add_argument("--out", help="bundle directory (default exported/<model name>)")
    p.add_argument("--noise-um", type=float, help="sensor noise std, um (default: the calibration's)")
    p.add_argument("--grade", type=float, default=GRADE_TURBO_COMPRESSOR_MM_S, help="ISO 21940-11 grade, mm/s (2.5)")
    p.add_argument("--alarm-kg-m", type=float, help="override the alarm threshold, kg m")
    p.add_argument("--time-budget-s", type=float, default=0.5, help="per-frame time budget on the device, s")
    p.add_argument(
        "--allow-other-surrogate",
        action="store_true",
        help="accept a calibration computed through a different ensemble than --de",
    )
    args = p.parse_args(argv)
    command = " ".join(["export-bundle", *(argv if argv is not None else sys.argv[1:])])
    if args.influence_table:
        return _main_table(p, args, command)
    if not args.calibration:
        p.error("--de needs --calibration")
    try:
        spec = load_model(args.model)
        out = Path(args.out or f"exported/{spec.name}")
        doc = export_bundle(
            Path(args.de),
            Path(args.bvs or Path(args.de) / "bvs.json"),
            Path(args.calibration),
            out,
            args.model,
            args.noise_um,
            args.grade,
            args.alarm_kg_m,
            args.time_budget_s,
            command,
            args.allow_other_surrogate,
        )
    except (ValueError, OSError, KeyError, BundleError) as err:
        print(f"export-bundle: error: {err}", file=sys.stderr)
        return 2
    print(
        json.dumps(
            {
                "out": str(out),
                "onnx_sha256": doc["surrogate"]["sha256"],
                "alarm_kg_m": doc["filter"]["alarm"]["permissible_unbalance_kg_m"],
                "converged": doc["influential_parameters"]["converged"],
            }
        )
    )
    return 0


def _main_table(p: argparse.ArgumentParser, args: argparse.Namespace, command: str) -> int:
    """`export-bundle --influence-table FILE`: the table carries its model identity, stage-2 provenance and alarm."""
    from .influence_table import load_table, write_influence_bundle

    given = [f for f in ("bvs", "calibration", "model", "noise_um", "alarm_kg_m") if getattr(args, f) is not None]
    if given or args.allow_other_surrogate or args.grade != GRADE_TURBO_COMPRESSOR_MM_S:
        p.error("--influence-table takes only --out and --time-budget-s (the table carries the rest)")
    try:
        table = load_table(args.influence_table)
        out = Path(args.out or f"exported/{table.meta['name']}")
        doc = write_influence_bundle(table, out, _tool_version(), command, args.time_budget_s)
    except (ValueError, OSError, KeyError, BundleError) as err:
        print(f"export-bundle: error: {err}", file=sys.stderr)
        return 2
    alarm = doc["filter"]["alarm"]
    print(json.dumps({"out": str(out), "onnx_sha256": doc["surrogate"]["sha256"], "kind": "influence_table",
                      "alarm_kg_m": alarm["permissible_unbalance_kg_m"],
                      "converged": doc["influential_parameters"]["converged"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
