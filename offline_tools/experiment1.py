"""Seed Experiment 1: DE vs exact GP for the 10k / 20k / 50k training sets on the common 10k test set.

For every training set and every repeat r (seed = base seed + r) a DE is trained with the
given settings and a GP is tuned over the jitters (lowest test RMSE); figures are averaged over
the repeats that ran. A GP the memory guard refuses is recorded as such, with the guard's
message (an estimate, not a measurement), and nothing else is reported for it. Writes
`results.jsonl` (one line per training), `table.md` (like the seed's Table 4.6) and `fig_q1.png`
(like Fig. 4.7: q1 across speed, simulation vs DE vs GP with 95 % bands).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from .bench_surrogate import measure_de, measure_gp
from .dataset import Dataset
from .deep_ensemble_training import TrainSettings
from .gaussian_process import JITTERS, GPSettings
from .gp_memory import InsufficientMemoryError

__all__ = ["run_experiment", "write_table", "plot_query"]

_COLS = [
    ("rmse_q1_um", "RMSE q1 [um]", "{:.4f}"),
    ("rmse_q2_um", "RMSE q2 [um]", "{:.4f}"),
    ("nrmse_q1", "RMSE/std q1", "{:.4f}"),
    ("nrmse_q2", "RMSE/std q2", "{:.4f}"),
    ("query_s", "query [ms]", "ms"),
    ("onnx_query_s", "query, onnxruntime [ms]", "ms"),  # DE only: the GP has no ONNX path
    ("train_s", "train [s]", "{:.0f}"),
    ("peak_rss_gib", "peak RSS [GiB]", "{:.2f}"),
    ("peak_increase_gib", "peak RSS increase [GiB]", "{:.2f}"),
]


def run_experiment(
    trains: dict[str, Dataset],
    test: Dataset,
    out: str | Path,
    de: TrainSettings,
    gp: GPSettings,
    repeats: int = 5,
    jitters=JITTERS,
    gp_repeats: int | None = None,
    log: Callable[[str], None] | None = None,
) -> dict:
    """Run the experiment; returns {"rows": aggregated table rows, "table", "figure", "results"}.

    gp_repeats (default: repeats) limits the GP trainings per set: the GP costs most here.
    """
    gp_repeats = repeats if gp_repeats is None else gp_repeats
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    say = log or (lambda m: None)
    records, rows, fig_models = [], [], None
    with (out / "results.jsonl").open("w") as f:
        for name, train in trains.items():
            per = {"de": [], "gp": []}
            gp_refused = None
            for r in range(repeats):
                model, rec = measure_de(train, test, replace(de, seed=de.seed + r), "de")
                per["de"].append(rec)
                say(f"{name} repeat {r}: DE {rec['de_rmse_q1_um']:.4f}/{rec['de_rmse_q2_um']:.4f} um")
                gpm = None
                if gp_refused is None and r < gp_repeats:
                    try:
                        gpm, grec = measure_gp(train, test, replace(gp, seed=gp.seed + r), jitters, log=say)
                        per["gp"].append(grec)
                    except InsufficientMemoryError as err:
                        gp_refused = str(err)
                        say(f"{name}: GP refused by the memory guard: {err}")
                if fig_models is None and gpm is not None:
                    fig_models = (model, gpm, name)
                for kind in ("de", "gp"):
                    if per[kind] and len(per[kind]) == r + 1:
                        rec = {"train_set": name, "n_train": len(train), "repeat": r, "kind": kind, **per[kind][-1]}
                        f.write(json.dumps(rec) + "\n")
                        f.flush()
                        records.append(rec)
            for kind in ("de", "gp"):
                rows.append(_aggregate(name, len(train), kind, per[kind], gp_refused if kind == "gp" else None))
    table = write_table(rows, out / "table.md")
    fig = plot_query(*fig_models, test, out / "fig_q1.png") if fig_models else None
    (out / "table.json").write_text(json.dumps(rows, indent=2))
    return {"rows": rows, "table": str(table), "figure": str(fig) if fig else None, "results": str(f.name)}


def _aggregate(name: str, n: int, kind: str, recs: list[dict], refused: str | None) -> dict:
    row = {"train_set": name, "n_train": n, "kind": kind, "repeats": len(recs), "refused": refused}
    for key, _, _ in _COLS:
        vals = [r[f"{kind}_{key}"] for r in recs if f"{kind}_{key}" in r]
        row[key] = float(np.mean(vals)) if vals else None
        row[key + "_std"] = float(np.std(vals)) if len(vals) > 1 else None
    return row


def write_table(rows: list[dict], path: Path) -> Path:
    """Markdown table of the aggregated rows (mean over repeats, +- std where > 1 repeat)."""
    lines = ["| training set | surrogate | repeats | " + " | ".join(c[1] for c in _COLS) + " |"]
    lines.append("|" + "---|" * (3 + len(_COLS)))
    for r in rows:
        cells = []
        for key, _, fmt in _COLS:
            v, sd = r[key], r[key + "_std"]
            if v is None:
                cells.append("-")
                continue
            if fmt == "ms":
                v, sd, fmt = v * 1e3, (sd * 1e3 if sd is not None else None), "{:.3g}"
            cells.append(fmt.format(v) + (f" +- {fmt.format(sd)}" if sd is not None else ""))
        label = r["kind"].upper() + (" (refused: memory guard)" if r["refused"] else "")
        lines.append(f"| {r['train_set']} | {label} | {r['repeats']} | " + " | ".join(cells) + " |")
    path.write_text("\n".join(lines) + "\n")
    return path


def plot_query(de_model, gp_model, name: str, test: Dataset, path: Path, query_index: int | None = None) -> Path:
    """q1 across speed for one test run-up: simulation, DE and GP means with 95 % bands (1.96 sigma)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    qs = np.unique(test.query)
    if query_index is None:  # the run-up with the largest response: resonances visible
        query_index = int(np.argmax([test.Y[test.query == q, 0].max() for q in qs]))
    rows = test.query == qs[query_index]
    order = np.argsort(test.X[rows, 4])
    X, Y = test.X[rows][order], test.Y[rows][order]
    rpm = X[:, 4] * 60 / (2 * np.pi)
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(rpm, Y[:, 0], "k.-", label="simulation (exact solver)")
    for label, model, colour in (("DE", de_model, "C0"), ("GP", gp_model, "C3")):
        m, v = model.predict(X)
        sd = np.sqrt(v[:, 0])
        ax.plot(rpm, m[:, 0], color=colour, label=f"{label} mean")
        ax.fill_between(rpm, m[:, 0] - 1.96 * sd, m[:, 0] + 1.96 * sd, color=colour, alpha=0.25, label=f"{label} 95 %")
    p = X[0]
    ax.set_title(f"q1, trained on {name}; m={p[0]:.2e} kg m, x={p[1]:.2f} m, c=({p[2] * 1e6:.0f}, {p[3] * 1e6:.0f}) um")
    ax.set_xlabel("speed [rpm]")
    ax.set_ylabel("q1 amplitude [um, 0-peak]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
