"""Reliability and Z-score variance plots, raw and corrected on one figure (matplotlib)."""

from __future__ import annotations

import numpy as np

from .metrics import bin_stats, zvar_band

__all__ = ["reliability_and_zvar"]


def reliability_and_zvar(
    axes, y_true, y_pred, variants: dict[str, np.ndarray], n_bins: int, unit: str = "um", shape_band=None
):
    """Draw on two axes: RMSE vs RMV per bin with the identity line, and Var(z) per bin with
    its 95 % chi-square band (Gaussian errors), one series per entry of `variants` (label ->
    predicted variance). `shape_band` (lo, hi), if given, is drawn as dashed lines: the 95 %
    band of a calibrated model with the data's own error shape (`metrics.resampled_floors`).
    """
    ax_rel, ax_z = axes
    k = len(np.ravel(y_true)) // n_bins
    lo_band, hi_band = zvar_band(k)
    top = 0.0
    for label, var in variants.items():
        s = bin_stats(y_true, y_pred, var, n_bins)
        ax_rel.plot(s.rmv, s.rmse, "o-", ms=3, label=label)
        ax_z.plot(np.arange(1, n_bins + 1), s.var_z, "o-", ms=3, label=label)
        top = max(top, s.rmv.max(), s.rmse.max())
    ax_rel.plot([0, top], [0, top], "k--", lw=1, label="ideal")
    ax_rel.set_xlabel(f"RMV per bin [{unit}]")
    ax_rel.set_ylabel(f"RMSE per bin [{unit}]")
    ax_rel.legend()
    ax_z.axhline(1.0, color="k", lw=1)
    ax_z.axhspan(lo_band, hi_band, color="0.85", label=f"95 % chi-square band, {k} pts/bin")
    if shape_band is not None:
        for i, v in enumerate(shape_band):
            ax_z.axhline(v, color="0.4", ls="--", lw=1, label="95 % band, data's error shape" if i == 0 else None)
    ax_z.set_yscale("log")
    ax_z.set_xlabel("bin (ascending predicted variance)")
    ax_z.set_ylabel("Var(z)")
    ax_z.legend()
