"""The map from test files to the package modules they exercise, as a markdown table (docs/tests.md).

    .venv/bin/python test/module_map.py

A test file covers the eha_control and eha_sim modules it imports (anywhere in the file, function-level
imports included); the module it is named after, where there is one, comes first. Modules that no test
file imports are listed after the table (they are reached only through others, or by subprocess).
"""
from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("eha_control", "eha_sim")


def module_file(dotted: str) -> str | None:
    """The repository path of a dotted module name, or None if it is not a module of ours (packages'
    __init__ files included: `from pkg import module` names the module itself)."""
    if dotted.split(".")[0] not in PACKAGES:
        return None
    f = (ROOT / Path(*dotted.split("."))).with_suffix(".py")
    return str(f.relative_to(ROOT)) if f.is_file() else None


def imported_modules(test_file: Path) -> list[str]:
    """Every module of ours the file imports, function-level imports included."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(test_file.read_text())):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        out.update(f for f in map(module_file, names) if f)
    return sorted(out)


def named_after(test_file: Path, modules: list[str]) -> list[str]:
    stem = test_file.stem.removeprefix("test_")
    return sorted(modules, key=lambda m: (Path(m).stem != stem, m))


def table() -> str:
    rows = ["| test file | modules it covers (imports) |", "|---|---|"]
    seen: set[str] = set()
    for f in sorted((ROOT / "test").glob("test_*.py")):
        mods = named_after(f, imported_modules(f))
        seen.update(mods)
        rows.append(f"| {f.name} | {', '.join(m.removesuffix('.py') for m in mods) or '(subprocesses only)'} |")
    every = sorted(str(p.relative_to(ROOT)) for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")
                   if p.name != "__init__.py")
    rest = [m.removesuffix(".py") for m in every if m not in seen]
    return "\n".join(rows) + "\n\nNo test file imports: " + (", ".join(rest) or "none") + "\n"


if __name__ == "__main__":
    sys.stdout.write(table())
