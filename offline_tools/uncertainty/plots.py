"""Reliability and Z-score variance plots, raw and corrected on one figure (matplotlib)."""

from __future__ import annotations

import numpy as np

from .metrics import bin_stats, zvar_band

__all__ = ["reliability_and_zvar"]


def reliability_and_zvar(axes, y_true, y_pred, variants: dict[str, np.ndarray], n_bins: int, unit: str = "um"):
    """Draw on two axes: RMSE vs RMV per bin with the identity line, and Var(z) per bin with
    its 95 % chi-square band, one series per entry of `variants` (label -> predicted variance).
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
    ax_z.axhspan(lo_band, hi_band, color="0.85", label=f"95 % band, {k} pts/bin")
    ax_z.set_yscale("log")
    ax_z.set_xlabel("bin (ascending predicted variance)")
    ax_z.set_ylabel("Var(z)")
    ax_z.legend()
