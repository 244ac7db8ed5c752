"""A step at a grid bundle's node: the re-acquisition starts during the run of outliers (tracker._grid_restart).

Measured before the restart (the mode check after the run only): within 5 % of the new truth 6-7
frames after the step's first frame and the alarm 6-7 frames after the crossing (seeds 0-5); with
it 4 and 4.
"""

from __future__ import annotations

import pytest

from edge_runtime.bundle import load_bundle
from offline_tools.online.comparison import run_pipeline
from offline_tools.online.scenario import load_scenario


@pytest.mark.parametrize("seed", [0, 3])
def test_a_step_is_reacquired_during_the_run_of_outliers(spec, solver, seed):
    recs = run_pipeline(load_scenario("step", spec), solver, load_bundle(), seed)
    first = next(i for i, r in enumerate(recs) if r.truth[0] > 1.01e-4)
    assert not any(r.alarm for r in recs[:first])  # the step crosses the limit in one frame
    close = [abs(r.mean[0] / 5e-4 - 1) < 0.05 for r in recs]
    back = next(i for i in range(first, len(recs)) if all(close[i:]))
    assert back - first <= 5, back - first
    rise = next(i for i, r in enumerate(recs) if r.alarm)
    assert first < rise <= first + 5 and all(r.alarm for r in recs[rise:])
    # the interval at the end holds the new truth
    assert recs[-1].lo95[0] <= 5e-4 <= recs[-1].hi95[0]
