"""Shared fixtures: the default model, its solver (built once per session), the test rig."""

from __future__ import annotations

from pathlib import Path

import pytest

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="session")
def spec():
    from offline_tools.rotor_model import load_model

    return load_model()


@pytest.fixture(scope="session")
def solver(spec):
    from offline_tools.solver import ImbalanceSolver

    return ImbalanceSolver(spec)


@pytest.fixture(scope="session")
def rig_spec():
    from offline_tools.rotor_model import load_model

    return load_model(DATA / "two_disk_rig.toml")


@pytest.fixture(scope="session")
def rig_solver(rig_spec):
    from offline_tools.solver import ImbalanceSolver

    return ImbalanceSolver(rig_spec)
