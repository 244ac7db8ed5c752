"""A growing imbalance at one steady speed: what an ambiguous node shows must follow the state.

At one speed two 1X amplitudes fit more than one (magnitude, location), so the node stays
ambiguous and its records show the grid mixture. That grid is a static model's posterior: kept as
it was, it showed the first fix's magnitude for the whole run (coverage 0, the alarm never rose
while the truth grew x12 through the ISO limit). Now it is rebuilt from the last accepted frames
once the filter has moved (pipeline._follow_ambiguity).
"""

from __future__ import annotations

import numpy as np
import pytest

from edge_runtime.bundle import load_bundle
from edge_runtime.estimate import alarm_config
from edge_runtime.surrogate import SurrogateModel
from offline_tools.online.comparison import run_pipeline
from offline_tools.online.scenario import load_scenario


@pytest.fixture(scope="module")
def records(spec, solver):
    bundle = load_bundle()
    sc = load_scenario("growth", spec)
    model = SurrogateModel(bundle)
    threshold = alarm_config(bundle.config, model.state_names, np.random.default_rng(0)).threshold
    return run_pipeline(sc, solver, bundle, 0), threshold


def test_the_shown_magnitude_follows_a_growing_imbalance(records):
    recs, _ = records
    assert len(recs) > 100
    mag = np.array([r.truth[0] for r in recs])
    assert mag[-1] > 10 * mag[0]  # the scenario grows through the alarm threshold
    inside = [r.lo95[0] <= r.truth[0] <= r.hi95[0] for r in recs[5:]]
    assert np.mean(inside) >= 0.9  # measured 0.95; the kept grid gave 0.00
    # and the shown mean moves with it: over the last third it is no longer the first fix's
    assert recs[-1].mean[0] > 5 * recs[10].mean[0]


def test_the_alarm_rises_after_the_crossing_and_not_before(records):
    recs, threshold = records
    crossing = next(i for i, r in enumerate(recs) if r.truth[0] > threshold)
    assert not any(r.alarm for r in recs[:crossing])
    assert any(r.alarm for r in recs[crossing:])  # measured: 24 frames after it (P(exceed) over both modes)
