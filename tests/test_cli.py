"""The offline-tools command line: datasets end to end, clear errors."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from offline_tools.physics.dataset import load_dataset


def _run(*args, check=False):
    return subprocess.run(
        [sys.executable, "-m", "offline_tools.cli", *args], capture_output=True, text=True, timeout=600, check=check
    )


def test_dataset_command_writes_loadable_sets(tmp_path):
    r = _run("dataset", "--sets", "test_10k,correction_10k", "--points", "500", "--out", str(tmp_path), check=True)
    report = json.loads(r.stdout.strip().splitlines()[-1])
    assert set(report["sets"]) == {"test_10k", "correction_10k"}
    a = load_dataset(tmp_path / "test_10k.npz")
    b = load_dataset(tmp_path / "correction_10k.npz")
    assert len(a) == len(b) == 500
    assert not np.array_equal(a.X, b.X)  # independent seeds
    assert len(report["critical_speeds_rad_s"]) >= 2


def test_bad_model_file_is_a_clear_error(tmp_path):
    bad = tmp_path / "m.toml"
    bad.write_text("[model]\nname = 'x'\n")
    r = _run("model", "--model", str(bad))
    assert r.returncode == 2
    assert "m.toml" in r.stderr and "materials" in r.stderr
    assert "Traceback" not in r.stderr


def test_unknown_set_is_named(tmp_path):
    r = _run("dataset", "--sets", "train_7k", "--out", str(tmp_path))
    assert r.returncode != 0 and "train_7k" in r.stderr
