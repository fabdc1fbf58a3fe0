"""Size figures of the package tree (docs/code_health.md): modules, the largest one, functions over 60 lines,
and whether the import graph has a cycle.

    .venv/bin/python test/code_health.py [--root DIR]      (DIR: another checkout, e.g. an older commit's)
"""
from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import test_layout  # its import graph and cycle search, for the tree given by --root

PACKAGES = ("eha_control", "eha_sim")
LONG_FUNCTION_LINES = 60  # a function longer than this is listed (def line to last line, docstring included)


def modules(root: Path) -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (root / pkg).rglob("*.py"))


def long_functions(root: Path) -> list[tuple[str, int]]:
    """(path:line name, lines) of every function or method longer than LONG_FUNCTION_LINES, longest first."""
    out = []
    for p in modules(root):
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = (node.end_lineno or node.lineno) - node.lineno + 1
                if n > LONG_FUNCTION_LINES:
                    out.append((f"{p.relative_to(root)}:{node.lineno} {node.name}", n))
    return sorted(out, key=lambda e: (-e[1], e[0]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=test_layout.ROOT)
    root = ap.parse_args(argv).root.resolve()
    mods = modules(root)
    sizes = sorted(((len(p.read_text().splitlines()), str(p.relative_to(root))) for p in mods), reverse=True)
    print(f"modules: {len(mods)} ({', '.join(PACKAGES)}); largest: {sizes[0][1]} ({sizes[0][0]} lines)")
    longs = long_functions(root)
    print(f"functions over {LONG_FUNCTION_LINES} lines: {len(longs)}")
    for where, n in longs:
        print(f"  {n:4d}  {where}")
    test_layout.ROOT = root
    cycle = test_layout.find_cycle(test_layout.import_graph())
    print("import cycle: " + (" -> ".join(cycle) if cycle else "none"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
