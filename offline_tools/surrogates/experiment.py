"""Seed Experiment 1: DE vs exact GP for the 10k / 20k / 50k training sets on the common 10k test set.

For every training set and every repeat r (seed = base seed + r) a DE is trained with the
given settings and a GP is tuned over the jitters (lowest test RMSE); figures are averaged over
the repeats that ran. A GP the memory guard refuses is recorded as such, with the guard's
message (an estimate, not a measurement), and nothing else is reported for it. Writes
`results.jsonl` (one line per training, appended as each finishes, so a rerun resumes),
`table.md` (like the seed's Table 4.6), `fig_q1.png` (like Fig. 4.7: q1 across speed,
simulation vs DE vs GP with 95 % bands) and repeat 0's models under `models/`.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..common import append_record, read_records
from ..physics.dataset import Dataset
from .benchmark import measure_de, measure_gp
from .deep_ensemble import load_ensemble, save_ensemble
from .deep_ensemble_training import TrainSettings
from .gaussian_process import JITTERS, GPSettings, load_gp, save_gp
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


def _context(name: str, train: Dataset, test: Dataset, kind: str, settings, jitters) -> dict:
    """What must match for a stored `kind` record to count as this run's (the repeat's seed offset aside)."""
    ctx = {"train_set": name, "train": train.meta.get("name"), "n_train": len(train), "test": test.meta.get("name")}
    if kind == "de":
        return {**ctx, "de": settings.to_dict()}
    gp_d = {k: v for k, v in settings.to_dict().items() if k not in ("jitter", "memory_limit_bytes")}
    return {**ctx, "gp": gp_d, "jitters": [float(j) for j in jitters]}


def _model_dir(out: Path, kind: str, ctx: dict) -> Path:
    """Where repeat 0's model of this context is kept (named by the context, so runs do not clash)."""
    digest = hashlib.sha256(json.dumps(ctx, sort_keys=True).encode()).hexdigest()[:12]
    return out / "models" / f"{ctx['train_set']}_{kind}_{digest}"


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
    """Run or resume the experiment; returns {"rows", "table", "figure", "results", "ran", "skipped"}.

    gp_repeats (default: repeats) limits the GP trainings per set: the GP costs most here.
    Every finished training is appended to `out/results.jsonl` at once; a rerun with the same
    settings and `out` skips the trainings recorded there (records of other settings are kept,
    not used). Repeat 0's models are saved in `out/models/<set>_<kind>_<settings hash>/` so
    the figure can be redrawn after a resume.
    """
    gp_repeats = repeats if gp_repeats is None else gp_repeats
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = out / "results.jsonl"
    say = log or (lambda m: None)
    stored = read_records(results)
    rows, fig_set, ran, skipped = [], None, 0, 0
    for name, train in trains.items():
        ctx = {k: _context(name, train, test, k, st, jitters) for k, st in (("de", de), ("gp", gp))}
        # a refusal is not reused: the guard is asked again, the memory may have changed
        done = {
            (r["repeat"], r["kind"]): r
            for r in stored
            if r.get("kind") in ctx and r.get("context") == ctx[r["kind"]] and not r.get("refused")
        }
        per = {"de": [], "gp": []}
        gp_refused = None
        for r in range(repeats):
            for kind in ("de", "gp"):
                if kind == "gp" and (gp_refused is not None or r >= gp_repeats):
                    continue
                if (r, kind) in done:
                    per[kind].append(done[(r, kind)])
                    skipped += 1
                    continue
                try:
                    rec = _train_one(kind, train, test, de, gp, jitters, r, _model_dir(out, kind, ctx[kind]), say)
                except InsufficientMemoryError as err:  # only the GP is guarded
                    gp_refused = str(err)
                    say(f"{name}: GP refused by the memory guard: {err}")
                    rec = {"refused": gp_refused}
                rec = {"train_set": name, "n_train": len(train), "repeat": r, "kind": kind, "context": ctx[kind], **rec}
                append_record(results, rec)
                if rec.get("refused"):
                    continue
                ran += 1
                per[kind].append(rec)
                q = rec[f"{kind}_rmse_q1_um"], rec[f"{kind}_rmse_q2_um"]
                say(f"{name} repeat {r}: {kind.upper()} {q[0]:.4f}/{q[1]:.4f} um")
            if fig_set is None and r == 0 and len(per["gp"]) == 1:
                fig_set = (name, ctx)  # drawn at the end from models/: nothing n x n is held meanwhile
        for kind in ("de", "gp"):
            rows.append(_aggregate(name, len(train), kind, per[kind], gp_refused if kind == "gp" else None))
    table = write_table(rows, out / "table.md")
    fig = None
    if fig_set is not None:
        name, ctx = fig_set
        try:
            de_model, gp_model = _repeat0_models(out, ctx)
        except InsufficientMemoryError as err:  # reloading the GP refactorises it; the tables are written already
            say(f"figure not drawn: {err}")
        else:
            if de_model is not None and gp_model is not None:
                fig = plot_query(de_model, gp_model, name, test, out / "fig_q1.png")
            else:
                say(f"figure not drawn: repeat 0's models of {name} are not in {out / 'models'}")
    (out / "table.json").write_text(json.dumps(rows, indent=2))
    return {
        "rows": rows,
        "table": str(table),
        "figure": str(fig) if fig else None,
        "results": str(results),
        "ran": ran,
        "skipped": skipped,
    }


def _train_one(kind: str, train, test, de: TrainSettings, gp: GPSettings, jitters, r: int, where: Path, say) -> dict:
    """Train and measure repeat r's DE or GP; repeat 0's model is saved in `where` for the figure.

    The model is saved before its record is appended, so a resume always finds it; it is not
    returned, so no n x n GP outlives its own measurement.
    """
    if kind == "de":
        model, rec = measure_de(train, test, replace(de, seed=de.seed + r), "de")
        if r == 0:
            save_ensemble(model, where, model.metadata)
    else:
        model, rec = measure_gp(train, test, replace(gp, seed=gp.seed + r), jitters, log=say)
        if r == 0:
            save_gp(model, where)
    return rec


def _repeat0_models(out: Path, ctx: dict) -> tuple:
    """Repeat 0's saved (DE, GP) of a set, None for one that is not there."""
    found = []
    for kind, load, marker in (("de", load_ensemble, "model.json"), ("gp", load_gp, "gp.json")):
        d = _model_dir(out, kind, ctx[kind])
        found.append(load(d) if (d / marker).exists() else None)
    return tuple(found)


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
        refused = " (refused: memory guard)" if r["repeats"] == 0 else " (later repeats refused: memory guard)"
        label = r["kind"].upper() + (refused if r["refused"] else "")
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
