"""The ROS install contract: `colcon build` of the git-tracked package gives a working install tree.

One module-scoped colcon build into a private workspace under tmp (only `git ls-files`, so runs/,
.venv and other untracked files never enter it), then: the ament index marker, package.xml,
every config/ file under share/, an executable with a shebang in lib/eha_control for every
console_scripts entry point of setup.py (discovered with `ast`, not hard-coded), the Python
packages in the install's site-packages, local_setup.sh exporting them, and an installed node
that starts from the install and rejects an out-of-range parameter.
"""
from __future__ import annotations

import ast
import json
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PKG = "eha_control"
BUILD_TIMEOUT = 120  # seconds; the build takes about 2 s
NODE_TIMEOUT = 30

# Variables that would let the build or the node see something other than the private workspace.
_SCRUB = ("PYTHONPATH", "AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH", "CMAKE_PREFIX_PATH",
          "COLCON_CURRENT_PREFIX", "COLCON_DEFAULTS_FILE", "COLCON_LOG_PATH")


def _colcon() -> str | None:
    exe = REPO / ".venv" / "bin" / "colcon"
    if exe.is_file() and os.access(exe, os.X_OK):
        return str(exe)
    return shutil.which("colcon")


def _clean_env(tmp: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in _SCRUB}
    env["COLCON_HOME"] = str(tmp / "colcon_home")  # no user defaults.yaml / mixins
    return env


def _tracked_files() -> list[str]:
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True,
                             timeout=30).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        pytest.fail(f"`git ls-files` failed in {REPO} (the test copies only tracked files): {exc}")
    return [f for f in out.decode().split("\0") if f]


def console_scripts(setup_py: Path) -> list[tuple[str, str]]:
    """(name, module) of every console_scripts entry point in setup.py, read with ast (no import)."""
    tree = ast.parse(setup_py.read_text(), filename=str(setup_py))
    found = None
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == "console_scripts":
                    try:
                        found = ast.literal_eval(value)
                    except ValueError:
                        pytest.fail(f"{setup_py}: console_scripts must be a literal list of strings "
                                    f"(line {value.lineno})")
    assert found, f"no console_scripts entry points in {setup_py}"
    out = []
    for spec in found:
        name, _, target = (s.strip() for s in spec.partition("="))
        assert name and ":" in target, f"malformed console_scripts entry {spec!r}"
        out.append((name, target.split(":")[0].strip()))
    return out


@pytest.fixture(scope="module")
def colcon_ws(tmp_path_factory):
    colcon = _colcon()
    if colcon is None:
        pytest.skip("colcon not found (.venv/bin/colcon or PATH); install requirements.txt "
                    "(colcon-common-extensions)")
    tmp = tmp_path_factory.mktemp("colcon")
    src = tmp / "ws" / "src" / PKG
    for rel in _tracked_files():
        s = REPO / rel
        if not s.exists() and not s.is_symlink():  # tracked but deleted in the working tree
            continue
        d = src / rel
        d.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(s, d, follow_symlinks=False)
    build, install, log = tmp / "build", tmp / "install", tmp / "log"
    cmd = [colcon, "--log-base", str(log), "build", "--base-paths", "src",
           "--build-base", str(build), "--install-base", str(install),
           "--event-handlers", "console_direct+"]
    env = _clean_env(tmp)
    try:
        res = subprocess.run(cmd, cwd=tmp / "ws", env=env, capture_output=True, text=True,
                             timeout=BUILD_TIMEOUT)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"colcon build did not finish in {BUILD_TIMEOUT} s: {exc.stdout!r}")
    if res.returncode != 0:
        logs = "".join(f"\n--- {p.relative_to(log)}\n{p.read_text(errors='replace')[-3000:]}"
                       for p in sorted(log.glob("latest_build/*/std*.log")))
        pytest.fail(f"colcon build failed ({res.returncode}):\n{res.stdout[-4000:]}\n{res.stderr[-4000:]}{logs}")
    return {"src": src, "install": install, "prefix": install / PKG, "env": env, "tmp": tmp}


def test_install_layout(colcon_ws):
    src, install, prefix = colcon_ws["src"], colcon_ws["install"], colcon_ws["prefix"]
    # Default (isolated) layout: one prefix per package under the install base.
    assert (install / ".colcon_install_layout").read_text().strip() == "isolated"
    assert prefix.is_dir(), sorted(p.name for p in install.iterdir())
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / PKG).is_file()
    assert (prefix / "share" / PKG / "package.xml").read_bytes() == (src / "package.xml").read_bytes()
    config = sorted(p.relative_to(src / "config") for p in (src / "config").rglob("*") if p.is_file())
    assert config, "config/ is empty"
    missing = [str(c) for c in config if not (prefix / "share" / PKG / "config" / c).is_file()]
    assert not missing, f"config files not installed to share/{PKG}/config: {missing}"
    for c in config:
        assert (prefix / "share" / PKG / "config" / c).read_bytes() == (src / "config" / c).read_bytes()
    # colcon's environment hooks (what `source install/setup.bash` runs).
    for hook in ("ament_prefix_path.dsv", "pythonpath.dsv"):
        assert (prefix / "share" / PKG / "hook" / hook).is_file(), hook


def test_every_entry_point_is_an_installed_executable(colcon_ws):
    prefix = colcon_ws["prefix"]
    scripts = console_scripts(colcon_ws["src"] / "setup.py")
    libexec = prefix / "lib" / PKG
    problems = []
    for name, _ in scripts:
        exe = libexec / name
        if not exe.is_file():
            problems.append(f"{name}: not installed in lib/{PKG}")
            continue
        if not exe.stat().st_mode & stat.S_IXUSR or not os.access(exe, os.X_OK):
            problems.append(f"{name}: not executable")
        first = exe.read_bytes().split(b"\n", 1)[0]
        interp = first[2:].decode(errors="replace").strip().split(" ")[0]
        if not first.startswith(b"#!") or not os.access(interp, os.X_OK):
            problems.append(f"{name}: bad shebang {first!r}")
    assert not problems, "\n".join(problems)
    installed = sorted(p.name for p in libexec.iterdir())
    assert installed == sorted(n for n, _ in scripts), "lib/eha_control differs from setup.py's console_scripts"


def _site_packages(prefix: Path) -> Path:
    found = sorted(prefix.glob("lib/python3*/site-packages"))
    assert len(found) == 1, f"expected one lib/python3.X/site-packages under {prefix}, found {found}"
    return found[0]


def test_entry_point_modules_are_installed(colcon_ws):
    """Each entry point's module is in the install's site-packages (e.g. a module forgotten by `git add`)."""
    site = _site_packages(colcon_ws["prefix"])
    assert (site / PKG / "__init__.py").is_file()
    assert (site / "eha_sim" / "__init__.py").is_file()
    missing = []
    for name, module in console_scripts(colcon_ws["src"] / "setup.py"):
        rel = Path(*module.split("."))
        if not (site / rel.with_suffix(".py")).is_file() and not (site / rel / "__init__.py").is_file():
            missing.append(f"{name} -> {module} (is {rel.with_suffix('.py')} tracked by git?)")
    assert not missing, "entry points whose module is not installed:\n" + "\n".join(missing)


def _sourced_env(colcon_ws) -> dict[str, str]:
    """The environment after `. install/local_setup.sh`, as a user's shell would have it."""
    install = colcon_ws["install"]
    dump = "import json, os; print(json.dumps(dict(os.environ)))"
    res = subprocess.run(["sh", "-c", '. "$1/local_setup.sh" && exec "$2" -c "$3"', "sh", str(install),
                          sys.executable, dump], env=colcon_ws["env"], capture_output=True, text=True,
                         timeout=NODE_TIMEOUT)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_installed_node_starts_from_install(colcon_ws):
    prefix = colcon_ws["prefix"]
    site = _site_packages(prefix)
    env = _sourced_env(colcon_ws)
    assert env.get("PYTHONPATH", "").split(os.pathsep)[0] == str(site)
    assert env.get("AMENT_PREFIX_PATH", "").split(os.pathsep)[0] == str(prefix)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = os.environ.get("ROS_DOMAIN_ID", str(120 + os.getpid() % 80))

    plant = prefix / "lib" / PKG / "plant_node"
    interp = plant.read_bytes().split(b"\n", 1)[0][2:].decode().strip().split(" ")[0]
    # The installed script's interpreter resolves the package from the install, not from the
    # source tree (the venv's editable install would otherwise hide a broken install).
    probe = ("import importlib.metadata as md, eha_control.nodes.plant_node as m, eha_sim.plant as p\n"
             "from eha_control.config import default_params_file as f\n"
             "print(m.__file__); print(p.__file__); print(md.distribution('eha-control').locate_file(''))\n"
             "print(f())")
    res = subprocess.run([interp, "-c", probe], env=env, capture_output=True, text=True, timeout=NODE_TIMEOUT,
                         cwd=colcon_ws["tmp"])
    assert res.returncode == 0, res.stderr
    node_file, sim_file, dist_dir, params = res.stdout.strip().splitlines()[-4:]
    for path in (node_file, sim_file, dist_dir):
        assert Path(path).resolve().is_relative_to(site.resolve()), f"{path} is not from {site}"
    assert Path(params) == prefix / "share" / PKG / "config" / "eha.yaml"

    try:
        res = subprocess.run([str(plant), "--ros-args", "-p", "rate_hz:=-1.0"], env=env, capture_output=True,
                             text=True, timeout=NODE_TIMEOUT, cwd=colcon_ws["tmp"])
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"plant_node with rate_hz:=-1.0 still running after {NODE_TIMEOUT} s: {exc.stderr!r}")
    out = res.stdout + res.stderr
    assert res.returncode != 0, out
    assert "rate_hz" in out, out
    assert "range" in out or "outside" in out, out
    for bad in ("ModuleNotFoundError", "ImportError", "FileNotFoundError", "PackageNotFoundError"):
        assert bad not in out, out
