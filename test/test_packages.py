"""Each package declares its public names: `__all__` lists exactly its public modules, subpackages and the
names its __init__ defines, and every one of them imports."""
from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = sorted(".".join(p.parent.relative_to(ROOT).parts) for pkg in ("eha_control", "eha_sim")
                  for p in (ROOT / pkg).rglob("__init__.py"))
WITHOUT_ALL: set[str] = set()


def public_names(package: str) -> set[str]:
    """The public modules and subpackages of `package`, and the names its __init__ assigns."""
    d = ROOT.joinpath(*package.split("."))
    names = {p.stem for p in d.glob("*.py") if not p.stem.startswith("_")}
    names |= {p.parent.name for p in d.glob("*/__init__.py")}
    tree = ast.parse((d / "__init__.py").read_text())
    names |= {t.id for n in tree.body if isinstance(n, ast.Assign) for t in n.targets
              if isinstance(t, ast.Name) and not t.id.startswith("_")}
    return names


def test_packages_found():
    assert {"eha_control", "eha_control.nodes", "eha_control.tools.commands", "eha_sim"} <= set(PACKAGES)


@pytest.mark.parametrize("package", [p for p in PACKAGES if p not in WITHOUT_ALL])
def test_all_lists_the_public_names(package):
    mod = importlib.import_module(package)
    declared = getattr(mod, "__all__", None)
    assert declared is not None, f"{package} has no __all__"
    assert len(declared) == len(set(declared)), f"{package}.__all__ repeats a name"
    assert set(declared) == public_names(package), f"{package}.__all__ differs from its public names"
    for name in declared:  # each one imports (no ROS graph or CAN bus needed for that)
        assert hasattr(mod, name) or importlib.import_module(f"{package}.{name}"), name
