"""Experiment 1 on tiny synthetic sets: table, figure, and a GP the memory guard refuses."""

from __future__ import annotations

import json

import pytest
from surrogate_fixtures import synthetic

from offline_tools.surrogates.deep_ensemble_training import TrainSettings
from offline_tools.surrogates.experiment import run_experiment
from offline_tools.surrogates.gaussian_process import GPSettings
from offline_tools.surrogates.gp_memory import gp_memory_bytes

pytestmark = pytest.mark.usefixtures("torch_one_thread")


def _tiny(out, **kw):
    small, big = synthetic(6, 15, seed=1, name="train_s"), synthetic(12, 15, seed=2, name="train_b")
    test = synthetic(4, 15, seed=3, name="test")
    # a limit between the two sets' estimates: the bigger GP is refused, its DE still runs
    limit = (gp_memory_bytes(len(small), len(small)) + gp_memory_bytes(len(big), len(big))) // 2
    settings = {"repeats": 2, "jitters": (0.1,), "gp_repeats": 1, **kw}
    de = TrainSettings(n_members=2, hidden=(8,), max_epochs=2)
    gp = GPSettings(max_iter=3, memory_limit_bytes=limit)
    return run_experiment({"train_s": small, "train_b": big}, test, out, de, gp, **settings)


def test_tiny_experiment_writes_table_and_figure(tmp_path):
    res = _tiny(tmp_path)
    rows = {(r["train_set"], r["kind"]): r for r in res["rows"]}
    assert rows["train_s", "de"]["repeats"] == 2 and rows["train_s", "gp"]["repeats"] == 1
    assert rows["train_b", "gp"]["refused"] and rows["train_b", "gp"]["rmse_q1_um"] is None
    assert rows["train_b", "de"]["rmse_q1_um"] > 0
    table = (tmp_path / "table.md").read_text()
    assert "refused: memory guard" in table and "| train_s | DE | 2 |" in table
    assert (tmp_path / "fig_q1.png").stat().st_size > 1000
    lines = (tmp_path / "results.jsonl").read_text().splitlines()
    assert len(lines) == 6 and json.loads(lines[0])["kind"] == "de"  # 5 trainings + the refusal
    assert res["ran"] == 5 and res["skipped"] == 0


def test_experiment_resumes_and_keeps_other_settings_records(tmp_path):
    first = _tiny(tmp_path)
    results = tmp_path / "results.jsonl"
    lines = results.read_text().splitlines()
    # interrupted during the last training (train_b DE repeat 1), mid-write of its line
    results.write_text("\n".join(lines[:-1]) + "\n" + lines[-1][:20])
    (tmp_path / "fig_q1.png").unlink()
    again = _tiny(tmp_path)
    assert again["ran"] == 1 and again["skipped"] == 4
    assert (tmp_path / "fig_q1.png").stat().st_size > 1000  # redrawn from models/ (repeat 0 not retrained)
    for a, b in zip(first["rows"], again["rows"], strict=True):
        assert a["repeats"] == b["repeats"] and a["refused"] == b["refused"]
        if a["kind"] == "gp" and a["train_set"] == "train_s":
            assert a["rmse_q1_um"] == b["rmse_q1_um"]  # the stored record, not a retraining
    # other settings: nothing reused, nothing already recorded removed
    n_before = len(results.read_text().splitlines())
    other = _tiny(tmp_path, jitters=(0.5,))
    assert other["skipped"] == 4 and other["ran"] == 1  # same DE settings: only the GP reruns
    assert len(results.read_text().splitlines()) == n_before + 2  # its GP and the refusal, appended


def test_table_says_when_only_later_repeats_were_refused(tmp_path):
    from offline_tools.surrogates.experiment import _aggregate, write_table

    rec = {"gp_rmse_q1_um": 0.2, "gp_rmse_q2_um": 0.3}
    rows = [_aggregate("train_b", 20, "gp", [rec], "no memory"), _aggregate("train_c", 30, "gp", [], "no memory")]
    table = write_table(rows, tmp_path / "t.md").read_text()
    assert "| train_b | GP (later repeats refused: memory guard) | 1 | 0.2000 | 0.3000 |" in table
    assert "| train_c | GP (refused: memory guard) | 0 | - |" in table
