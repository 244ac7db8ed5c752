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
