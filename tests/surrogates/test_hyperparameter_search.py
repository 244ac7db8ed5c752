"""The resumable grid search on a tiny grid."""

from __future__ import annotations

import json

import pytest
from surrogate_fixtures import synthetic

from offline_tools.common import read_records
from offline_tools.surrogates.deep_ensemble_training import TrainSettings
from offline_tools.surrogates.hyperparameter_search import Grid, run_search

pytestmark = pytest.mark.usefixtures("torch_one_thread")


def test_tiny_grid_runs_and_resumes(tmp_path):
    train, test = synthetic(12, 15, seed=1, name="tr"), synthetic(6, 15, seed=2, name="te")
    grid = Grid(layers=(1, 2), widths=(8,), batches=(64,), members=(2, 3))
    base = TrainSettings(max_epochs=2, seed=0)
    path = tmp_path / "results.jsonl"
    first = run_search(train, test, path, grid, base)
    assert first["ran"] == 4 and first["skipped"] == 0
    recs = read_records(path)
    assert [r["stage"] for r in recs] == ["architecture"] * 2 + ["ensemble"] * 2
    assert first["best_ensemble"]["layers"] == first["best_architecture"]["layers"]
    # an interrupted write leaves a torn line: ignored; finished configurations are skipped
    with path.open("a") as f:
        f.write('{"stage": "ensem')
    again = run_search(train, test, path, grid, base)
    assert again["ran"] == 0 and again["skipped"] == 4 and again["best_ensemble"] == first["best_ensemble"]
    # different settings do not reuse the stored records
    other = run_search(train, test, path, Grid((1,), (8,), (64,), (2,)), TrainSettings(max_epochs=1))
    assert other["ran"] == 2
    assert "| architecture | 1 | 8 | 64 | 1 |" in (tmp_path / "results.md").read_text()
    assert json.loads(path.read_text().splitlines()[0])["context"]["train"] == "tr"
