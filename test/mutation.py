"""Mutation check of the ROS-free core: mutate eha_control/control/ and eha_control/model/, run the offline
core tests against each mutant, report which ones the tests catch.

    nice -n 19 .venv/bin/python test/mutation.py [--jobs 2] [--json OUT.json] [--only FILE] [--ids 3,17]
                                                 [--tests test/test_x.py::name ...]

Mutants, one operator at a time: + <-> -, * <-> / (also in +=, -=, *=, /=) and every comparison negated
(< >=, <= >, == !=). Each mutant is a text edit of one operator token, in a copy of the tree under a
temporary directory (the checkout is never written); its tests run in a fresh process with PYTHONPATH on
the copy, `-x`, the mutated module's own test files first. A mutant is caught when pytest fails (or times
out, or cannot even collect); one whose line the unmutated tests never execute (coverage, if installed)
is reported as not covered without a run. Written for this tree (no mutation tool is a dependency): a
tokenizer-exact edit keeps every other byte, so line numbers and the numba cache keys stay meaningful.
"""
from __future__ import annotations

import argparse
import ast
import concurrent.futures
import io
import json
import math
import os
import queue
import shutil
import subprocess
import sys
import tempfile
import time
import tokenize
from dataclasses import asdict, dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TARGETS = ("eha_control/control", "eha_control/model")
COPIED = ("eha_control", "eha_sim", "config", "test", "pyproject.toml", "setup.cfg")
# The offline core tests, fastest first; a mutant's own module's files go to the front.
CORE_TESTS = ("test/test_reference.py", "test/test_adaptation.py", "test/test_observer.py", "test/test_plant.py",
              "test/test_robustness.py", "test/test_cases.py", "test/test_controller.py", "test/test_design.py")
OWN_TESTS = {
    "controller.py": ("test/test_controller.py", "test/test_adaptation.py"),
    "design.py": ("test/test_design.py", "test/test_controller.py"),
    "observer.py": ("test/test_observer.py",),
    "dob_response.py": ("test/test_observer.py",),
    "flow_adaptation.py": ("test/test_adaptation.py",),
    "reference.py": ("test/test_reference.py",),
    "paper_cases.py": ("test/test_cases.py",),
    "eha.py": ("test/test_plant.py",),
}
SWAP = {"+": "-", "-": "+", "*": "/", "/": "*", "+=": "-=", "-=": "+=", "*=": "/=", "/=": "*=",
        "<": ">=", ">=": "<", ">": "<=", "<=": ">", "==": "!=", "!=": "=="}
BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/"}
CMPOPS = {ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">=", ast.Eq: "==", ast.NotEq: "!="}
# A mutant running this many times the unmutated run's time (measured under coverage, itself ~2x slower)
# counts as caught: a hang
TIMEOUT_FACTOR = 1.5


@dataclass
class Mutant:
    id: int
    file: str  # relative to the tree
    line: int
    col: int  # character column of the operator
    old: str
    new: str
    last_line: int  # the mutated expression's last line (coverage: covered if any of its lines ran)
    status: str = ""  # caught | survived | not covered | timeout | error
    test: str = ""  # the first failing test
    seconds: float = 0.0

    def source_line(self) -> str:
        return (ROOT / self.file).read_text().splitlines()[self.line - 1].strip()


def _char_col(line: str, byte_col: int) -> int:
    return len(line.encode()[:byte_col].decode())


def mutants_of(rel: str, first_id: int) -> list[Mutant]:
    """Every operator mutant of one file, in source order."""
    src = (ROOT / rel).read_text()
    lines = src.splitlines(keepends=True)
    ops = [(t.start, t.string) for t in tokenize.generate_tokens(io.StringIO(src).readline) if t.type == tokenize.OP]

    def token_between(a: tuple[int, int], b: tuple[int, int], sym: str) -> tuple[int, int]:
        """The one `sym` token after a and before b ((line, byte col) of the AST)."""
        lo = (a[0], _char_col(lines[a[0] - 1], a[1]))
        hi = (b[0], _char_col(lines[b[0] - 1], b[1]))
        found = [pos for pos, s in ops if lo <= pos < hi and s == sym]
        if len(found) != 1:
            raise RuntimeError(f"{rel}:{a[0]}: {len(found)} '{sym}' tokens where one was expected")
        return found[0]

    out: list[Mutant] = []
    tree = ast.parse(src)
    in_fstring = {id(n) for j in ast.walk(tree) if isinstance(j, ast.JoinedStr) for n in ast.walk(j)}
    for node in ast.walk(tree):
        if id(node) in in_fstring:  # message text (and 3.11 gives no token positions inside f-strings)
            continue
        sites: list[tuple[tuple[int, int], str]] = []
        if isinstance(node, ast.BinOp) and type(node.op) in BINOPS:
            sym = BINOPS[type(node.op)]
            sites.append((token_between((node.left.end_lineno, node.left.end_col_offset),
                                        (node.right.lineno, node.right.col_offset), sym), sym))
        elif isinstance(node, ast.AugAssign) and type(node.op) in BINOPS:
            sym = BINOPS[type(node.op)] + "="
            sites.append((token_between((node.target.end_lineno, node.target.end_col_offset),
                                        (node.value.lineno, node.value.col_offset), sym), sym))
        elif isinstance(node, ast.Compare):
            left = node.left
            for op, right in zip(node.ops, node.comparators):
                if type(op) in CMPOPS:
                    sym = CMPOPS[type(op)]
                    sites.append((token_between((left.end_lineno, left.end_col_offset),
                                                (right.lineno, right.col_offset), sym), sym))
                left = right
        for (line, col), sym in sites:
            out.append(Mutant(first_id + len(out), rel, line, col, sym, SWAP[sym], node.end_lineno or line))
    out.sort(key=lambda m: (m.line, m.col))
    for i, m in enumerate(out):
        m.id = first_id + i
    return out


def all_mutants(only: str | None) -> list[Mutant]:
    files = sorted(str(p.relative_to(ROOT)) for t in TARGETS for p in (ROOT / t).glob("*.py"))
    out: list[Mutant] = []
    for rel in files:
        out += mutants_of(rel, len(out))
    return [m for m in out if only is None or m.file == only or m.file.endswith("/" + only)]


def mutated_text(m: Mutant) -> str:
    lines = (ROOT / m.file).read_text().splitlines(keepends=True)
    text = lines[m.line - 1]
    assert text[m.col:m.col + len(m.old)] == m.old, (m, text)
    lines[m.line - 1] = text[:m.col] + m.new + text[m.col + len(m.old):]
    return "".join(lines)


def make_copy(dest: Path) -> Path:
    for name in COPIED:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        else:
            shutil.copy2(src, dest / name)
    return dest


def run_tests(tree: Path, tests: list[str], timeout: float, env_extra: dict[str, str] | None = None,
              cover: Path | None = None) -> tuple[int, str, float]:
    """pytest -x over `tests` in `tree`: (returncode, output, seconds); returncode -9 on a timeout."""
    env = {**os.environ, "PYTHONPATH": str(tree), **(env_extra or {})}
    env.pop("PYTEST_XDIST_WORKER", None)
    pre = [sys.executable, "-m", "coverage", "run", f"--data-file={cover}", "--include=eha_control/*"] if cover \
        else [sys.executable]
    cmd = [*pre, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-p", "no:randomly", "-n", "0",
           "--no-header", "-rfE", *tests]
    t0 = time.monotonic()
    try:
        r = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return -9, "", time.monotonic() - t0
    return r.returncode, r.stdout + r.stderr, time.monotonic() - t0


def first_failure(output: str) -> str:
    for line in output.splitlines():
        if line.startswith(("FAILED ", "ERROR ")):
            return line.split(" ")[1]
    return ""


def order_for(m: Mutant, tests: list[str] | None) -> list[str]:
    if tests:
        return tests
    own = OWN_TESTS.get(Path(m.file).name, ())
    return [*own, *(t for t in CORE_TESTS if t not in own)]


def covered_lines(data_file: Path, tree: Path) -> dict[str, set[int]]:
    import coverage

    data = coverage.CoverageData(basename=str(data_file))
    data.read()
    out = {}
    for f in data.measured_files():
        rel = str(Path(f).resolve().relative_to(tree.resolve()))
        out[rel] = set(data.lines(f) or ())
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=1, help="mutants run at once (each in its own copy)")
    ap.add_argument("--json", type=Path, default=None, help="every mutant and its result")
    ap.add_argument("--only", default=None, help="one target file (e.g. controller.py)")
    ap.add_argument("--ids", default=None, help="comma-separated mutant ids only")
    ap.add_argument("--tests", nargs="*", default=None, help="test files or ids instead of the core set")
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    ap.add_argument("--covered", type=Path, default=None,
                    help="JSON {file: [lines]} the unmutated tests execute: read if it exists (no unmutated run, "
                         "give --timeout), else written by the unmutated run")
    ap.add_argument("--timeout", type=float, default=None, help="per mutant [s] (default: from the unmutated run)")
    ap.add_argument("--report", type=Path, nargs="+", default=None,
                    help="print the summary of these .jsonl results (a stopped run's) and exit")
    ap.add_argument("--resume", type=Path, default=None,
                    help="a previous run's .jsonl: its mutants (same file, line, column, edit) are not run again")
    args = ap.parse_args(argv)
    if args.jobs < 1:
        print("mutation: --jobs must be >= 1", file=sys.stderr)
        return 2
    if args.report:
        missing = [str(f) for f in args.report if not f.is_file()]
        if missing:
            print(f"mutation: --report: no such file {', '.join(missing)}", file=sys.stderr)
            return 2
        by_key = {(m.file, m.line, m.col, m.new): m for m in all_mutants(None)}
        done = {}
        for f in args.report:
            for r in (json.loads(t) for t in f.read_text().splitlines() if t.strip()):
                m = by_key.get((r["file"], r["line"], r["col"], r["new"]))
                if m is not None:
                    m.status, m.test, m.seconds = r["status"], r["test"], r["seconds"]
                    done[m.id] = m
        print(f"{len(done)} of {len(by_key)} mutants\n")
        print(summary(list(done.values())))
        return 0
    if args.resume and not args.resume.is_file():
        print(f"mutation: --resume {args.resume}: no such file", file=sys.stderr)
        return 2
    muts = all_mutants(args.only)
    if not muts:
        print(f"mutation: no mutants in {args.only!r} (a file of {', '.join(TARGETS)})", file=sys.stderr)
        return 2
    if args.ids:
        try:
            want = {int(v) for v in args.ids.split(",")}
        except ValueError:
            print(f"mutation: --ids '{args.ids}' is not a comma-separated list of integers", file=sys.stderr)
            return 2
        muts = [m for m in muts if m.id in want]
    if args.list:
        for m in muts:
            print(f"{m.id:4d} {m.file}:{m.line}:{m.col} {m.old} -> {m.new}   {m.source_line()}")
        return 0
    previous: list[Mutant] = []
    if args.resume:
        rows = [json.loads(r) for r in args.resume.read_text().splitlines() if r.strip()]
        by_key = {(m.file, m.line, m.col, m.new): m for m in muts}
        for r in rows:
            m = by_key.pop((r["file"], r["line"], r["col"], r["new"]), None)
            if m is not None:
                m.status, m.test, m.seconds = r["status"], r["test"], r["seconds"]
                previous.append(m)
        muts = list(by_key.values())
    with tempfile.TemporaryDirectory(prefix="eha-mutation-") as tmp:
        trees: queue.Queue[Path] = queue.Queue()
        for j in range(args.jobs):
            trees.put(make_copy(Path(tmp) / f"w{j}"))
        lines: dict[str, set[int]] | None = None
        if args.covered and args.covered.exists():
            if args.timeout is None:
                print("mutation: --covered from a file needs --timeout (no unmutated run to measure)", file=sys.stderr)
                return 2
            lines = {k: set(v) for k, v in json.loads(args.covered.read_text()).items()}
            base_s = math.nan
        else:
            base_tree = trees.get()
            base_tests = args.tests or list(CORE_TESTS)
            cover: Path | None = Path(tmp) / "coverage"
            try:
                import coverage  # noqa: F401
            except ImportError:
                cover = None
            code, out, base_s = run_tests(base_tree, base_tests, 3600.0, cover=cover)
            trees.put(base_tree)
            if code != 0:
                print(f"mutation: the unmutated tests fail (exit {code}):\n{out[-3000:]}", file=sys.stderr)
                return 1
            lines = covered_lines(cover, base_tree) if cover else None
            if lines is not None and args.covered:
                args.covered.write_text(json.dumps({k: sorted(v) for k, v in lines.items()}))
            print(f"unmutated: {base_tests} pass in {base_s:.1f} s", flush=True)
        print(f"{len(muts)} mutants to run, {len(previous)} from {args.resume}", flush=True)
        timeout = args.timeout or max(60.0, TIMEOUT_FACTOR * base_s)

        def one(m: Mutant) -> Mutant:
            if lines is not None and not (set(range(m.line, m.last_line + 1)) & lines.get(m.file, set())):
                m.status = "not covered"
                return m
            tree = trees.get()
            target = tree / m.file
            original = target.read_text()
            try:
                target.write_text(mutated_text(m))
                extra = {}
                if m.file.startswith("eha_control/model/"):  # the compiled kernel inlines model.eha.rhs
                    extra["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(dir=tmp)
                code, out, m.seconds = run_tests(tree, order_for(m, args.tests), timeout, extra)
            finally:
                target.write_text(original)
                trees.put(tree)
            m.status = {0: "survived", 1: "caught", -9: "timeout"}.get(code, "error")
            m.test = first_failure(out) if code == 1 else (f"exit {code}" if code not in (0, -9) else "")
            return m

        done: list[Mutant] = list(previous)
        log = args.json.with_suffix(".jsonl").open("a" if args.resume == args.json.with_suffix(".jsonl") else "w") \
            if args.json else None
        with concurrent.futures.ThreadPoolExecutor(max_workers=args.jobs) as ex:
            for m in ex.map(one, interleaved(muts)):  # every module early: a stopped run is a fair sample
                done.append(m)
                print(f"{m.id:4d} {m.status:11s} {m.file}:{m.line} {m.old} -> {m.new}  {m.test}", flush=True)
                if log:
                    log.write(json.dumps(asdict(m)) + "\n")
                    log.flush()
    if args.json:
        args.json.write_text(json.dumps(sorted((asdict(m) for m in done), key=lambda d: d["id"]), indent=1))
    print(summary(done))
    return 0


def interleaved(muts: list[Mutant]) -> list[Mutant]:
    """Round robin over the files, each file in source order."""
    by_file: dict[str, list[Mutant]] = {}
    for m in muts:
        by_file.setdefault(m.file, []).append(m)
    lists = list(by_file.values())
    return [ms[i] for i in range(max(map(len, lists), default=0)) for ms in lists if i < len(ms)]


def summary(done: list[Mutant]) -> str:
    """Markdown: per file the mutants made, caught (failing test, timeout or error), survived, not covered."""
    rows = ["| module | mutants run or judged | caught | timed out | survived | not covered |",
            "|---|---|---|---|---|---|"]
    for f in [*sorted({m.file for m in done}), "total"]:
        ms = [m for m in done if f in ("total", m.file)]
        n = {k: sum(m.status == k for m in ms) for k in ("timeout", "survived", "not covered")}
        caught = sum(m.status in ("caught", "error") for m in ms)
        rows.append(f"| {f} | {len(ms)} | {caught} | {n['timeout']} | {n['survived']} | {n['not covered']} |")
    surv = [f"- {m.id} {m.file}:{m.line} `{m.old}` -> `{m.new}` ({m.status}): `{m.source_line()}`"
            for m in sorted(done, key=lambda m: m.id) if m.status in ("survived", "not covered", "timeout")]
    return "\n".join([*rows, "", *surv])


if __name__ == "__main__":
    sys.exit(main())
