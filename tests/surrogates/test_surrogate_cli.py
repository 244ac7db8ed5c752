"""The surrogate commands end to end on tiny synthetic datasets: JSON last line, clear errors."""

from __future__ import annotations

import json
import subprocess
import sys

from surrogate_fixtures import synthetic

from offline_tools.physics.dataset import save_dataset
from offline_tools.surrogates.deep_ensemble import load_ensemble


def _run(*args):
    return subprocess.run(
        [sys.executable, "-m", "offline_tools.cli", *args], capture_output=True, text=True, timeout=300
    )


def test_train_de_then_bench_surrogate_tiny(tmp_path):
    tr = save_dataset(synthetic(12, 15, seed=1, name="train_tiny"), tmp_path / "train.npz")
    te = save_dataset(synthetic(4, 15, seed=2, name="test_tiny"), tmp_path / "test.npz")
    tiny = ["--train", str(tr), "--test", str(te), "--members", "2", "--layers", "1", "--width", "8"]
    tiny += ["--max-epochs", "2"]
    r = _run(
        "train-de",
        *tiny,
        "--out",
        str(tmp_path / "de"),
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["architecture"]["n_members"] == 2 and "test_rmse_q1_um" in out
    assert load_ensemble(tmp_path / "de").n_members == 2
    r = _run(
        "bench",
        "surrogate",
        *tiny,
        "--speedup-epochs",
        "1",
        "--gp-max-iter",
        "3",
        "--jitters",
        "0.1",
    )
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    for k in (
        "n_train",
        "de_rmse_q1_um",
        "de_rmse_q2_um",
        "gp_rmse_q1_um",
        "gp_rmse_q2_um",
        "de_query_s",
        "gp_query_s",
        "query_speedup",
        "rmse_ratio_gp_over_de",
    ):
        assert k in res
    assert res["n_train"] == 180 and "de_linear_rmse_q1_um" in res and res["batched_speedup"] > 0


def test_gp_memory_guard_is_a_clear_cli_error(tmp_path):
    tr = save_dataset(synthetic(12, 15, seed=1), tmp_path / "train.npz")
    r = _run("train-gp", "--train", str(tr), "--memory-limit-gib", "0.000001", "--out", str(tmp_path / "gp"))
    assert r.returncode == 2 and "needs about" in r.stderr and "GiB" in r.stderr
    assert "Traceback" not in r.stderr
