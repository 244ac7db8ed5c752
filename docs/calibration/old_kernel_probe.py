"""Count the second-stage tries of the old `bench dram` reference (main 7759bed), per phase.

Run in the pymcmcstat environment with main's pymcmcstat_reference.py on a problem.npz that
`bench dram --keep-files DIR` wrote (docs/calibration.md, "Reference comparison"):

    OPENBLAS_NUM_THREADS=1 <venv-pymcmcstat>/bin/python docs/calibration/old_kernel_probe.py \
        <main>/offline_tools/calibration/pymcmcstat_reference.py DIR/problem.npz result.npz

It wraps pymcmcstat's Metropolis step, delayed-rejection step and adaptation with counters and
prints one JSON line. Each pymcmcstat run has nsimu - 1 = n_burn + n_keep - 1 iterations.
"""

from __future__ import annotations

import importlib.util
import json
import sys

import numpy as np
from pymcmcstat.samplers import Adaptation, DelayedRejection, Metropolis


def main(reference: str, problem: str, result: str) -> None:
    p = np.load(problem)
    n_burn, n_total, chains = int(p["n_burn"]), int(p["n_burn"]) + int(p["n_keep"]), int(p["starts"].shape[0])
    calls = {"iterations": 0, "dr_burn": 0, "dr_kept": 0, "adapt_after_burn": 0}

    def isimu() -> int:
        return (calls["iterations"] - 1) % (n_total - 1) + 1  # the iteration within the current chain

    def wrap(cls, name, before):
        orig = getattr(cls, name)

        def counted(self, *args, **kwargs):
            before(**kwargs)  # pymcmcstat calls these with keyword arguments only
            return orig(self, *args, **kwargs)

        setattr(cls, name, counted)

    wrap(
        Metropolis.Metropolis,
        "run_metropolis_step",
        lambda **k: calls.__setitem__("iterations", calls["iterations"] + 1),
    )
    wrap(
        DelayedRejection.DelayedRejection,
        "run_delayed_rejection",
        lambda **k: calls.__setitem__(key := "dr_kept" if isimu() > n_burn else "dr_burn", calls[key] + 1),
    )
    wrap(
        Adaptation.Adaptation,
        "run_adaptation",
        lambda **k: calls.__setitem__("adapt_after_burn", calls["adapt_after_burn"] + (k["isimu"] > n_burn)),
    )
    spec = importlib.util.spec_from_file_location("old_reference", reference)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.main(problem, result)
    kept = chains * (n_total - 1 - n_burn)
    calls["second_stage_tries_per_burn_in_iteration"] = calls["dr_burn"] / (chains * n_burn)
    calls["second_stage_tries_per_kept_iteration"] = calls["dr_kept"] / kept
    print(json.dumps(calls))


if __name__ == "__main__":
    main(*sys.argv[1:4])
