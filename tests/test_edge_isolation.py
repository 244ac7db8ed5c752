"""The edge runtime must never pull in torch, scipy or ROSS."""

from __future__ import annotations

import json
import subprocess
import sys

FORBIDDEN = ("torch", "scipy", "ross", "gpytorch", "sklearn", "matplotlib")


def _modules_after(code: str) -> set[str]:
    out = subprocess.run(
        [sys.executable, "-c", code + "\nimport sys, json; print(json.dumps(sorted(sys.modules)))"],
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


def test_edge_runtime_import_is_light():
    mods = _modules_after("import edge_runtime\nimport firmware_protocol")
    heavy = sorted(m for m in mods if m.split(".")[0] in FORBIDDEN)
    assert not heavy, f"edge runtime imported {heavy}"


def test_the_check_would_catch_a_heavy_import():
    mods = _modules_after("import edge_runtime\nimport scipy.linalg")
    assert any(m.split(".")[0] == "scipy" for m in mods)
