"""The FE matrices stored beside the model file: keyed to it, equal to ROSS's, and no REFPROP noise."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from offline_tools.physics.matrix_cache import load_matrices, matrices_path, save_matrices
from offline_tools.physics.rotor_model import load_model
from offline_tools.rig.forward import rig_model_path

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(params=["default", "rk4_rig"])
def shipped(request, spec):
    """Each shipped model file (the default compressor, the RK-4 rig)."""
    return spec if request.param == "default" else load_model(rig_model_path())


def test_shipped_models_ship_their_matrices(shipped):
    """Stored matrices also make a model's results the same in every process: ROSS's own assembly differs
    by rounding with the string-hash seed (measured on the rig: three different likelihoods in six
    processes), which an MCMC chain turns into another chain (docs/rig.md, stage 2)."""
    m = load_matrices(shipped)
    assert m is not None, (f"{matrices_path(shipped)} missing or stale: "
                           f"PYTHONHASHSEED=0 python -m offline_tools.physics.matrix_cache --model FILE")
    assert m.M.shape == m.K.shape == (m.number_dof * m.n_nodes,) * 2


def test_matrices_of_another_model_file_are_ignored(spec, tmp_path):
    m = load_matrices(spec)
    path = save_matrices(spec, m, tmp_path / "x.matrices.npz")
    assert load_matrices(spec, path) is not None
    assert load_matrices(replace(spec, source_sha256="0" * 64), path) is None
    assert load_matrices(replace(spec, source_path=str(tmp_path / "none.toml"))) is None


@pytest.mark.ross
def test_stored_matrices_equal_ross(shipped):
    pytest.importorskip("ross")
    from offline_tools.physics.ross_model import rotor_matrices

    stored, ross = load_matrices(shipped), rotor_matrices(shipped)
    for k in ("M", "K", "C", "G", "phi"):  # ROSS's own assembly differs by rounding (1 ulp) from run to run
        a, b = getattr(stored, k), getattr(ross, k)
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13 * np.abs(b).max(), err_msg=k)
    assert (stored.number_dof, stored.n_nodes) == (ross.number_dof, ross.n_nodes)


@pytest.mark.ross
def test_importing_ross_prints_nothing():
    pytest.importorskip("ross")
    code = "from offline_tools.physics.ross_model import import_ross; import_ross(); print('ok')"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout == "ok\n" and "REFPROP" not in r.stderr, (r.stdout, r.stderr)


@pytest.mark.parametrize("model", ["", "offline_tools.rig.forward.rig_model_path()"])
def test_solver_for_a_shipped_model_does_not_import_ross(model):
    code = (
        "import sys, offline_tools.rig.forward; from offline_tools.physics.rotor_model import load_model;"
        f"from offline_tools.physics.solver import ImbalanceSolver; ImbalanceSolver(load_model({model}));"
        "print('ross' in sys.modules)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"
