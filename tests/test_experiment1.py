"""Experiment 1 on tiny synthetic sets: table, figure, and a GP the memory guard refuses."""

from __future__ import annotations

import json

import pytest
from surrogate_fixtures import synthetic

from offline_tools.deep_ensemble_training import TrainSettings
from offline_tools.experiment1 import run_experiment
from offline_tools.gaussian_process import GPSettings
from offline_tools.gp_memory import gp_memory_bytes

pytestmark = pytest.mark.usefixtures("torch_one_thread")


def test_tiny_experiment_writes_table_and_figure(tmp_path):
    small, big = synthetic(6, 15, seed=1, name="train_s"), synthetic(12, 15, seed=2, name="train_b")
    test = synthetic(4, 15, seed=3, name="test")
    # a limit between the two sets' estimates: the bigger GP is refused, its DE still runs
    limit = (gp_memory_bytes(len(small), len(small)) + gp_memory_bytes(len(big), len(big))) // 2
    res = run_experiment(
        {"train_s": small, "train_b": big},
        test,
        tmp_path,
        TrainSettings(n_members=2, hidden=(8,), max_epochs=2),
        GPSettings(max_iter=3, memory_limit_bytes=limit),
        repeats=2,
        jitters=(0.1,),
        gp_repeats=1,
    )
    rows = {(r["train_set"], r["kind"]): r for r in res["rows"]}
    assert rows["train_s", "de"]["repeats"] == 2 and rows["train_s", "gp"]["repeats"] == 1
    assert rows["train_b", "gp"]["refused"] and rows["train_b", "gp"]["rmse_q1_um"] is None
    assert rows["train_b", "de"]["rmse_q1_um"] > 0
    table = (tmp_path / "table.md").read_text()
    assert "refused: memory guard" in table and "| train_s | DE | 2 |" in table
    assert (tmp_path / "fig_q1.png").stat().st_size > 1000
    lines = (tmp_path / "results.jsonl").read_text().splitlines()
    assert len(lines) == 5 and json.loads(lines[0])["kind"] == "de"
