"""The layout is the architecture: a stage of offline_tools imports only itself and earlier stages.

Read from the source (no imports run): every `import` / `from ... import` of every module, relative
ones resolved, so a late import inside a function counts as much as one at the top.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "offline_tools"
# the method's order; `common` sits below every stage, `cli` above all of them
STAGES = ["physics", "surrogates", "uncertainty", "calibration", "bundle", "online", "rig"]


def _imported_modules(path: Path, root: Path = ROOT) -> set[str]:
    """Absolute dotted names of the modules `path` (a file under `root`, the package) imports."""
    package = ".".join(path.relative_to(root.parent).parts[:-1])
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{alias.name}" for alias in node.names)  # `from . import solver`
    return out


def _stage(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] != "offline_tools" or len(parts) < 2:
        return None
    return parts[1]


def _modules_of(stage: str) -> list[Path]:
    return sorted((ROOT / stage).rglob("*.py"))


def test_every_module_is_in_a_stage():
    loose = {p.name for p in ROOT.glob("*.py")}
    assert loose == {"__init__.py", "cli.py", "common.py"}, f"modules outside the stage packages: {loose}"
    for stage in STAGES:
        assert (ROOT / stage / "commands.py").is_file(), f"{stage} has no commands.py"


@pytest.mark.parametrize("stage", STAGES)
def test_stage_imports_only_earlier_stages(stage):
    allowed = set(STAGES[: STAGES.index(stage) + 1]) | {"common"}
    bad = []
    for path in _modules_of(stage):
        for mod in _imported_modules(path):
            other = _stage(mod)
            if other is not None and other not in allowed and other in STAGES + ["cli"]:
                bad.append(f"{path.relative_to(ROOT.parent)} imports {mod}")
    assert not bad, "a stage imports a later stage or the CLI:\n" + "\n".join(bad)


def test_common_imports_no_stage():
    mods = _imported_modules(ROOT / "common.py")
    assert not {m for m in mods if _stage(m) in STAGES + ["cli"]}


def test_only_the_ross_adapter_imports_ross():
    users = [
        str(p.relative_to(ROOT.parent))
        for p in ROOT.rglob("*.py")
        if any(m == "ross" or m.startswith("ross.") for m in _imported_modules(p))
    ]
    assert users == ["offline_tools/physics/ross_model.py"]


def test_the_checker_sees_a_violation(tmp_path):
    """The reader resolves relative imports, so a reverse import cannot slip through unseen."""
    fake = tmp_path / "offline_tools" / "physics"
    fake.mkdir(parents=True)
    (fake / "bad.py").write_text("from ..surrogates.deep_ensemble import DeepEnsemble\nfrom . import solver\n")
    mods = _imported_modules(fake / "bad.py", tmp_path / "offline_tools")
    assert "offline_tools.surrogates.deep_ensemble" in mods and "offline_tools.physics.solver" in mods
