"""`offline-tools uq` and `offline-tools bench uq`: seed Experiment 2.1 on a trained surrogate.

Given predictions on the correction set and the test set, per output:
- error moments per variance bin (seed Table 5.1), raw;
- the BVS bin count chosen by sweeping 1..max_bins with cross-validation inside the
  correction set (Figs. 5.4-5.5; the test set never takes part in the choice), the fitted
  factors (Table 5.2), ENCE and ZVE on the test set raw vs BVS vs the comparators S_NLL,
  S_UCE, isotonic (Fig. 5.6);
- the floors a perfectly calibrated model would score: Gaussian (exact) and with the test
  errors' own standardised shape (resampled), and the number of bins whose Var(z) lies
  outside the 95 % chi-square band (and outside the band of the data's error shape);
- reliability and Z-variance plots raw vs corrected (Figs. 5.7-5.8);
- one test run-up across speed with 95 % bands from raw and corrected variances (Fig. 5.9).
The fitted calibrators are written as `bvs.json` (the export bundle's input).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from edge_runtime.variance_scaling import BinwiseVarianceScaler

from .calibrators import GlobalScaler, IsotonicScaler, choose_bin_count, sweep_on_test
from .metrics import bin_stats, ence, error_moments, gaussian_floors, resampled_floors, zvar_band, zve
from .plots import reliability_and_zvar

__all__ = ["evaluate", "write_figures", "save_calibrators", "load_calibrators"]

Predict = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def _positive(var: np.ndarray) -> np.ndarray:
    """Members that agree exactly (e.g. at speed 0 with structure) give variance 0: floor it."""
    return np.maximum(var, 1e-12)


def evaluate(
    corr: tuple[np.ndarray, np.ndarray, np.ndarray],
    test: tuple[np.ndarray, np.ndarray, np.ndarray],
    outputs: list[str],
    eval_bins: int = 40,
    max_bins: int = 40,
    corr_groups: np.ndarray | None = None,
    test_groups: np.ndarray | None = None,
    rng: np.random.Generator | None = None,
    n_folds: int = 5,
    floor_draws: int = 200,
) -> tuple[dict, list[BinwiseVarianceScaler], dict]:
    """corr/test = (y (n, P), mean (n, P), var (n, P)). Returns (report, calibrators, sweeps).

    corr_groups: (n_corr,) run-up id of each correction row, so that cross-validation keeps a
    run-up in one fold. test_groups: (n_test,) run-up ids of the test rows; when given, the
    floors are also resampled by whole run-ups (`floor_resampled_runups`). rng: draws the
    folds and the resampled floors (default seed 0).
    """
    rng = np.random.default_rng(0) if rng is None else rng
    fold_seed = int(rng.integers(2**63))  # the same folds for every output, whatever the floors draw
    n_test = test[0].shape[0]
    k = n_test // eval_bins
    g_ence, g_zve = gaussian_floors(k)
    band = zvar_band(k)
    report: dict = {
        "eval_bins": eval_bins,
        "points_per_bin": k,
        "bin_choice": f"{n_folds}-fold cross-validation inside the correction set"
        + (" (run-ups kept whole)" if corr_groups is not None else "")
        + ", one-standard-error rule",
        "floor_gaussian": {"ence": g_ence, "zve": g_zve},
        "zvar_band_chi2": list(band),
        "outputs": {},
    }
    cals, sweeps = [], {}
    for j, name in enumerate(outputs):
        c = (corr[0][:, j], corr[1][:, j], _positive(corr[2][:, j]))
        t = (test[0][:, j], test[1][:, j], _positive(test[2][:, j]))
        sweep = choose_bin_count(
            c,
            max_bins=max_bins,
            points_per_eval_bin=k,
            n_folds=n_folds,
            groups=corr_groups,
            rng=np.random.default_rng(fold_seed),
        )
        te, tz = sweep_on_test(c, t, sweep.counts, eval_bins)
        sweep = replace(sweep, test_ence=te, test_zve=tz)
        bvs = BinwiseVarianceScaler(n_bins=sweep.chosen, output=name).fit(*c)
        variants = {
            "raw": t[2],
            "bvs": bvs.transform(t[2]),
            "s_nll": GlobalScaler("nll").fit(*c).transform(t[2]),
            "s_uce": GlobalScaler("uce", n_bins=eval_bins).fit(*c).transform(t[2]),
            "isotonic": IsotonicScaler().fit(*c).transform(t[2]),
        }
        floor = resampled_floors(t[0], t[1], variants["bvs"], eval_bins, rng, n_draws=floor_draws)
        floor_runups = (
            None
            if test_groups is None
            else resampled_floors(t[0], t[1], variants["bvs"], eval_bins, rng, n_draws=floor_draws, groups=test_groups)
        )
        outside = {}
        for key in ("raw", "bvs"):
            vz = bin_stats(t[0], t[1], variants[key], eval_bins).var_z
            outside[key] = {
                "chi2": int(np.sum((vz < band[0]) | (vz > band[1]))),
                "data_shape": int(np.sum((vz < floor["zvar_band"][0]) | (vz > floor["zvar_band"][1]))),
            }
        report["outputs"][name] = {
            "rmse_um": float(np.sqrt(np.mean((t[0] - t[1]) ** 2))),
            "moments_raw": error_moments(*t, eval_bins),
            "bins": sweep.chosen,
            "bvs_factors": bvs.factors.tolist(),
            "bvs_bin_max_var_um2": bvs.bin_max_var.tolist(),
            "ence": {k_: ence(t[0], t[1], v, eval_bins) for k_, v in variants.items()},
            "zve": {k_: zve(t[0], t[1], v, eval_bins) for k_, v in variants.items()},
            "floor_resampled": floor,
            "floor_resampled_runups": floor_runups,
            "zvar_bins_outside_band": outside,
            "sweep_cv": {
                "rule": "one standard error over folds",
                "ence": sweep.ence.tolist(),
                "ence_se": sweep.ence_se.tolist(),
                "zve": sweep.zve.tolist(),
                "ln_zve_se": sweep.zve_se.tolist(),
                "eval_bins": sweep.eval_bins,
            },
            "sweep_test_display_only": {"ence": te.tolist(), "zve": tz.tolist()},
        }
        cals.append(bvs)
        sweeps[name] = sweep
    return report, cals, sweeps


def save_calibrators(path: Path, cals: list[BinwiseVarianceScaler], meta: dict) -> Path:
    """`bvs.json`: one calibrator per output, in output order, plus provenance."""
    path.write_text(
        json.dumps(
            {"kind": "bvs_calibrators", "format_version": 1, "calibrators": [c.to_dict() for c in cals], **meta},
            indent=2,
        )
    )
    return path


def load_calibrators(path: Path) -> list[BinwiseVarianceScaler]:
    """Read `bvs.json`; ValueError naming the file when it is not one."""
    try:
        doc = json.loads(Path(path).read_text())
        return [BinwiseVarianceScaler.from_dict(d) for d in doc["calibrators"]]
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{path} is not a BVS calibrator file: {err}") from err


def write_figures(out: Path, corr, test, report, cals, sweeps, outputs, runup=None) -> list[Path]:
    """Figures 5.4-5.9 of the seed as PNGs in `out`; `runup` = (speeds, y_true, mean, var) of one query."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    paths = []
    eb = report["eval_bins"]
    fig, axes = plt.subplots(1, len(outputs), figsize=(6 * len(outputs), 4), squeeze=False)
    for j, name in enumerate(outputs):
        sw = sweeps[name]
        ax = axes[0, j]
        ax.plot(sw.counts, sw.ence, "o-", ms=3, label=f"ENCE, {sw.n_folds}-fold CV on correction set")
        ax2 = ax.twinx()
        ax2.plot(sw.counts, sw.zve, "s-", ms=3, color="C1", label="ZVE, CV (chooses)")
        if sw.test_ence is not None:
            ax.plot(sw.counts, sw.test_ence, ":", color="C0", label="ENCE on test (display only)")
            ax2.plot(sw.counts, sw.test_zve, ":", color="C1", label="ZVE on test (display only)")
        ax.axvline(sw.chosen, color="k", ls="--", lw=1)
        ax.set_xlabel("BVS bins")
        ax.set_ylabel("ENCE")
        ax2.set_ylabel("ZVE")
        ax.legend(loc="upper left", fontsize=7)
        ax2.legend(loc="upper right", fontsize=7)
        ax.set_title(f"{name}: chosen {sw.chosen} bins (by CV)")
    fig.tight_layout()
    paths.append(out / "bin_sweep.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    keys = list(report["outputs"][outputs[0]]["ence"])
    width = 0.8 / len(outputs)
    for j, name in enumerate(outputs):
        r = report["outputs"][name]
        x = np.arange(len(keys)) + j * width
        axes[0].bar(x, [r["ence"][k] for k in keys], width, label=name)
        axes[1].bar(x, [r["zve"][k] for k in keys], width, label=name)
    for ax, lab in zip(axes, ("ENCE (0 ideal)", "ZVE (1 ideal)"), strict=True):
        ax.set_xticks(np.arange(len(keys)) + width * (len(outputs) - 1) / 2, keys)
        ax.set_ylabel(lab)
        ax.legend()
    axes[1].set_yscale("log")
    fig.tight_layout()
    paths.append(out / "ence_zve.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(len(outputs), 2, figsize=(12, 4 * len(outputs)), squeeze=False)
    for j, name in enumerate(outputs):
        t = (test[0][:, j], test[1][:, j], _positive(test[2][:, j]))
        shape_band = report["outputs"][name]["floor_resampled"]["zvar_band"]
        reliability_and_zvar(
            axes[j], t[0], t[1], {"raw": t[2], "BVS": cals[j].transform(t[2])}, eb, shape_band=shape_band
        )
        axes[j, 0].set_title(f"{name}: reliability")
        axes[j, 1].set_title(f"{name}: Z-score variance")
    fig.tight_layout()
    paths.append(out / "reliability_zvar.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    if runup is not None:
        speeds, y, mu, var = runup
        fig, axes = plt.subplots(1, len(outputs), figsize=(6 * len(outputs), 4), squeeze=False)
        for j, name in enumerate(outputs):
            ax = axes[0, j]
            v_raw = _positive(var[:, j])
            v_bvs = cals[j].transform(v_raw)
            ax.plot(speeds, y[:, j], "k.", ms=4, label="simulation")
            ax.plot(speeds, mu[:, j], "C0-", label="DE mean")
            for v, color, alpha, label in ((v_raw, "C0", 0.2, "95 % raw"), (v_bvs, "C3", 0.3, "95 % BVS")):
                half = 1.96 * np.sqrt(v)
                ax.fill_between(speeds, mu[:, j] - half, mu[:, j] + half, color=color, alpha=alpha, label=label)
            ax.set_xlabel("speed [rad/s]")
            ax.set_ylabel(f"{name} [um]")
            ax.legend(fontsize=8)
        fig.tight_layout()
        paths.append(out / "runup_bands.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths
