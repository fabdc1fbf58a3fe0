"""The package layout: no import cycles, and the rig side never depends on the simulator."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("eha_control", "eha_sim")
# Code that runs on the rig PC: none of it may import the simulator (eha_sim), at any depth.
RIG_SIDE = ("eha_control.model", "eha_control.control", "eha_control.canbus", "eha_control.rt", "eha_control.bag",
            "eha_control.config", "eha_control.param_specs", "eha_control.nodes")
SIM_NODES = ("eha_control.nodes.plant_node",)  # the simulated plant's node is the simulator's


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """{module: the project modules it imports}, imports inside functions included."""
    mods = {module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in mods.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [f"{node.module}.{a.name}" for a in node.names] + [node.module]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            deps |= {t for t in targets if t in mods}
        deps.discard(name)
        graph[name] = {d for d in deps if not name.startswith(d + ".")}  # a package's own __init__ is no edge
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str]:
    """One import cycle as a list of modules, or []."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str]:
        state[n] = 1
        stack.append(n)
        for d in sorted(graph.get(n, ())):
            if state.get(d) == 1:
                return [*stack[stack.index(d):], d]
            if d not in state and (c := visit(d)):
                return c
        stack.pop()
        state[n] = 2
        return []

    for n in sorted(graph):
        if n not in state and (c := visit(n)):
            return c
    return []


def reachable(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for d in graph.get(todo.pop(), ()):
            if d not in seen:
                seen.add(d)
                todo.append(d)
    return seen


def test_no_import_cycles():
    assert find_cycle(import_graph()) == []


def test_rig_side_never_imports_the_simulator():
    g = import_graph()
    for mod in g:
        if mod.startswith(RIG_SIDE) and mod not in SIM_NODES:
            sim = sorted(d for d in reachable(g, mod) if d.startswith("eha_sim"))
            assert not sim, f"{mod} reaches {sim}"


def test_chain_node_on_the_rig_imports_no_simulator():
    """chain_node loads its members by name (`MEMBER_CLASSES`, which the import graph above cannot see): with
    eha_sim unavailable the rig's members load and the simulated plant does not."""
    import subprocess
    import sys

    code = ("import sys; sys.modules['eha_sim'] = None\n"
            "from eha_control.nodes.chain_node import MEMBER_CLASSES, member_class\n"
            "for m in ('can_bridge_node', 'dob_node', 'controller_node', 'reference_node'): member_class(m)\n"
            "assert not any(k.startswith('eha_sim.') for k in sys.modules)\n"
            "try:\n    member_class('plant_node')\nexcept ImportError:\n    print('no simulator')\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0 and r.stdout.strip() == "no simulator", r.stderr


def test_every_module_says_what_it_is_for():
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            doc = ast.get_docstring(ast.parse(path.read_text()))
            assert doc and len(doc.strip()) > 10, f"{path.relative_to(ROOT)} has no module docstring"


def test_find_cycle_finds_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) == []
