"""End to end on small data: dataset -> train-de -> uq -> calibrate, through the CLI."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("torch")


def _cli(*args):
    r = subprocess.run([sys.executable, "-m", "offline_tools.cli", *args], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_dataset_train_uq_calibrate(tmp_path):
    data = tmp_path / "data"
    _cli("dataset", "--sets", "train_10k,test_10k,correction_10k", "--points", "1000", "--out", str(data))
    de = tmp_path / "de"
    _cli(
        "train-de",
        "--train",
        str(data / "train_10k.npz"),
        "--members",
        "3",
        "--layers",
        "2",
        "--width",
        "16",
        "--max-epochs",
        "5",
        "--out",
        str(de),
    )
    rep = _cli(
        "uq",
        "--de",
        str(de),
        "--correction",
        str(data / "correction_10k.npz"),
        "--test",
        str(data / "test_10k.npz"),
        "--eval-bins",
        "10",
        "--max-bins",
        "5",
        "--out",
        str(tmp_path / "uq"),
    )
    assert set(rep["outputs"]) == {"q1", "q2"} and (de / "bvs.json").exists()
    assert all((tmp_path / "uq" / f).exists() for f in ("bin_sweep.png", "reliability_zvar.png", "uq_report.json"))
    out = tmp_path / "calib"
    rep = _cli(
        "calibrate",
        "--de",
        str(de),
        "--n-burn",
        "60",
        "--n-keep",
        "60",
        "--noise",
        "0.05",
        "--modes",
        "noise,bvs",
        "--out",
        str(out),
    )
    assert set(rep["runs"]) == {"noise0.05_noise", "noise0.05_bvs"}
    result = json.loads((out / "noise0.05_bvs.json").read_text())
    assert result["parameters"] == ["c_left", "c_right"] and len(result["posterior_cov"]) == 2
    assert result["converged"] is False  # 60 draws cannot converge: it must say so
    assert (out / "posterior_noise0.05.png").exists()
    assert result["sampler"]["start_candidates"] == 1000 and len(result["starts"]) == 4
    md = (out / "report.md").read_text()
    assert "noise0.05_bvs" in md and "max R-hat" in md and "**NO**" in md  # not converged, said so
    merged = tmp_path / "merged.md"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "offline_tools.cli",
            "calibration-report",
            str(out),
            str(out),
            "--out",
            str(merged),
            "--figures",
            str(tmp_path / "figs"),
        ],
        check=True,
    )
    assert merged.read_text() == md
    assert (tmp_path / "figs" / "posterior_noise0.05.png").exists()
    assert np.load(out / "noise0.05_bvs_draws.npz")["draws"].shape == (4, 60, 4)
    modes = _cli(
        "calibration-modes",
        "--de",
        str(de),
        "--noise",
        "0.05",
        "--modes",
        "bvs",
        "--n-draws",
        "200",
        "--out",
        str(tmp_path / "modes.json"),
    )
    runs = json.loads((tmp_path / "modes.json").read_text())["runs"]
    assert set(runs) == {"noise0.05_bvs"} and modes["logp_gap_min"] == runs["noise0.05_bvs"]["logp_gap"]
    gap = runs["noise0.05_bvs"]
    assert gap["main"]["best_draw"]["location"] < gap["split_location_m"] <= gap["minor"]["best_draw"]["location"]
    assert gap["main"]["optimum_logp"] >= gap["main"]["best_draw_logp"]  # the local search only climbs
