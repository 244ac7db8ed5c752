"""Shared fixtures: the default model, its solver (built once per session), the test rig."""

from __future__ import annotations

from pathlib import Path

import pytest

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="session")
def spec():
    from offline_tools.physics.rotor_model import load_model

    return load_model()


@pytest.fixture(scope="session")
def solver(spec):
    from offline_tools.physics.solver import ImbalanceSolver

    return ImbalanceSolver(spec)


@pytest.fixture(scope="session")
def rig_spec():
    from offline_tools.physics.rotor_model import load_model

    return load_model(DATA / "two_disk_rig.toml")


@pytest.fixture(scope="session")
def rig_solver(rig_spec):
    from offline_tools.physics.solver import ImbalanceSolver

    return ImbalanceSolver(rig_spec)


@pytest.fixture(scope="module")
def torch_one_thread():
    """One torch thread for a module: tiny matmuls on a busy 2-core machine spin-wait otherwise."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


_ISOLATED = """
import sys, json, importlib.abc
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split('.')[0] in ('torch', 'scipy', 'ross', 'offline_tools'):
            raise ImportError('blocked: ' + name)
sys.meta_path.insert(0, Block())
import numpy as np
from edge_runtime.bundle import load_bundle
"""


@pytest.fixture(scope="session")
def run_isolated():
    """``run(body, env=None) -> dict``: ``body`` in a fresh Python where torch, scipy, ROSS and offline_tools
    cannot be imported (numpy, json and load_bundle are there, as the edge device has them); the JSON of its
    last stdout line."""
    import json
    import subprocess
    import sys

    def run(body: str, env: dict | None = None) -> dict:
        r = subprocess.run([sys.executable, "-c", _ISOLATED + body], capture_output=True, text=True, timeout=120,
                           env=env)
        assert r.returncode == 0, r.stderr
        return json.loads(r.stdout.strip().splitlines()[-1])

    return run
