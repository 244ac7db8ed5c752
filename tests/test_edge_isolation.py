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
    # every module of both packages, not only their __init__
    mods = _modules_after(
        "import importlib, pkgutil, edge_runtime, firmware_protocol\n"
        "for pkg in (edge_runtime, firmware_protocol):\n"
        "    for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + '.'):\n"
        "        importlib.import_module(m.name)"
    )
    assert "edge_runtime.variance_scaling" in mods and "firmware_protocol.codec" in mods
    heavy = sorted(m for m in mods if m.split(".")[0] in FORBIDDEN)
    assert not heavy, f"edge runtime imported {heavy}"


def test_the_check_would_catch_a_heavy_import():
    mods = _modules_after("import edge_runtime\nimport scipy.linalg")
    assert any(m.split(".")[0] == "scipy" for m in mods)


def test_edge_runtime_never_names_the_default_machine_or_its_parameters():
    # roles come from the bundle (filter.state, influential_parameters, outputs[].measures): no code
    # path may key off the default bundle's names; only bundle.py names the default bundle's directory
    import ast
    from pathlib import Path

    import edge_runtime

    cal = json.loads((Path(edge_runtime.__file__).parents[1] / "exported/six_stage_compressor/calibration.json")
                     .read_text())
    names = {i["name"] for i in cal["inputs"]} | {o["name"] for o in cal["outputs"]}
    names -= {"speed"}  # generic; the runtime finds the speed input by its unit
    bad = []
    for path in Path(edge_runtime.__file__).parent.glob("*.py"):
        text = path.read_text()
        if path.name != "bundle.py" and ("compressor" in text.lower() or "clearance" in text.lower()):
            bad.append(f"{path.name}: names the machine or its clearances")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in names:
                bad.append(f"{path.name}:{node.lineno}: string literal {node.value!r}")
    assert not bad, bad
