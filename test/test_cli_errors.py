"""Bad input on the command line: one clear line on stderr, a non-zero exit, never a traceback."""
from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from eha_control.config import ConfigError, load_params
from eha_control.tools.cli import main

REPO = Path(__file__).resolve().parent.parent


def _fails(argv: list[str], capsys, *needles: str, code: int = 2) -> str:
    """main(argv) exits `code` with one stderr line containing every needle."""
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse
        rc = exc.code
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == code and len(lines) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def _write(tmp_path: Path, text: str) -> str:
    f = tmp_path / "p.yaml"
    f.write_text(text)
    return str(f)


def test_params_file_missing(capsys, tmp_path):
    _fails(["run", "--params", "/nonexistent.yaml", "--record", str(tmp_path / "r.mcap")], capsys,
           "/nonexistent.yaml", "no such parameters file")
    assert list(tmp_path.iterdir()) == []  # nothing was started or created


def test_params_file_unreadable(capsys, tmp_path):
    _fails(["run", "--params", str(tmp_path)], capsys, "is a directory")
    binary = tmp_path / "b.yaml"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    _fails(["cases", "--params", str(binary)], capsys, "not a text file")
    if os.geteuid() != 0:  # root reads any file: the permission case exists for other users only
        f = Path(_write(tmp_path, "/**:\n  ros__parameters: {}\n"))
        f.chmod(0)
        _fails(["run", "--params", str(f)], capsys, "cannot read")


def test_params_file_not_yaml(capsys, tmp_path):
    _fails(["run", "--params", _write(tmp_path, "controller_node: [1, 2\n")], capsys, "not valid YAML", "line")


@pytest.mark.parametrize("text, needle", [
    ("- 1\n- 2\n", "got a list"),
    ("controller_node:\n  K3: 20.0\n", "section 'controller_node' has no ros__parameters"),
    ("controller_node:\n  ros__parameters: [1]\n", "must map names to values"),
    ("controller_node:\n  ros__parameters: {K3: 1.0}\n  K2: 0.0\n", "unexpected key"),
])
def test_params_file_not_in_ros_form(capsys, tmp_path, text, needle):
    _fails(["run", "--params", _write(tmp_path, text)], capsys, needle)


@pytest.mark.parametrize("text, needles", [
    ("controller_node:\n  ros__parameters:\n    K3x: 20.0\n",
     ("controller_node", "unknown parameter 'K3x'", "did you mean 'K3'")),
    ("/**:\n  ros__parameters:\n    alpah: 3.0e+10\n", ("/**", "unknown parameter 'alpah'", "did you mean 'alpha'")),
    ("contoller_node:\n  ros__parameters:\n    K3: 20.0\n",
     ("unknown section 'contoller_node'", "did you mean 'controller_node'")),
])
def test_unknown_name_is_named_with_the_nearest(capsys, tmp_path, text, needles):
    _fails(["run", "--params", _write(tmp_path, text)], capsys, *needles)


@pytest.mark.parametrize("text, needles", [
    ("controller_node:\n  ros__parameters:\n    K3: fast\n", ("K3 must be a number", "'fast'")),
    ("controller_node:\n  ros__parameters:\n    lockstep: 1\n", ("lockstep must be true or false",)),
    ("plant_node:\n  ros__parameters:\n    substeps: 2.5\n", ("substeps must be an integer",)),
    ("controller_node:\n  ros__parameters:\n    K3: -5.0\n", ("K3=-5.0 outside",)),
    ("controller_node:\n  ros__parameters:\n    law: compp\n", ("law='compp' is not one of comp | nocomp | pi",)),
    ("/**:\n  ros__parameters:\n    m: .nan\n", ("m must be finite",)),
])
def test_wrong_type_or_value(capsys, tmp_path, text, needles):
    _fails(["run", "--params", _write(tmp_path, text)], capsys, *needles)


def test_valid_overlay_accepted_and_ints_become_floats(tmp_path):
    p = load_params(_write(tmp_path, "/**:\n  ros__parameters:\n    m: 1\n"
                                     "controller_node:\n  ros__parameters:\n    K3: 20\n    use_sim_time: true\n"
                                     "rig_emulator:\n  ros__parameters:\n    drop_rate: 0.01\n    alpha: 3.0e+10\n"))
    assert p["controller_node"]["K3"] == 20.0 and isinstance(p["controller_node"]["K3"], float)
    assert p["plant_node"]["m"] == 1.0 and isinstance(p["plant_node"]["m"], float)
    assert p["rig_emulator"]["drop_rate"] == 0.01
    with pytest.raises(ConfigError, match="unknown parameter 'drop_rat'"):
        load_params(_write(tmp_path, "rig_emulator:\n  ros__parameters:\n    drop_rat: 0.1\n"))


def test_bag_that_does_not_exist(capsys, tmp_path):
    absent = str(tmp_path / "absent.mcap")
    _fails(["report", absent], capsys, "absent.mcap")
    _fails(["replay", absent], capsys, "no such bag")
    _fails(["replay", absent, "--rerun"], capsys, "absent.mcap")


@pytest.mark.parametrize("argv, needle", [
    (["run", "--case", "7"], "invalid choice: '7'"),
    (["run", "--duration", "-1"], "--duration: -1 must be a finite number > 0"),
    (["run", "--duration", "abc"], "'abc' is not a number"),
    (["run", "--bogus"], "unrecognized arguments: --bogus"),
    (["frobnicate"], "invalid choice: 'frobnicate'"),
    (["rig", "--bus-off", "x"], "'x' is not T:D"),
])
def test_bad_arguments(capsys, argv, needle):
    _fails(argv, capsys, needle, "--help")


def test_eha_sh_help_and_unknown_command():
    for args in (["--help"], ["help"], ["-h"]):
        r = subprocess.run([str(REPO / "eha.sh"), *args], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0 and "usage: ./eha.sh COMMAND" in r.stdout and "run" in r.stdout, r.stderr
    r = subprocess.run([str(REPO / "eha.sh"), "frobnicate"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "unknown command 'frobnicate'" in r.stderr
    r = subprocess.run([str(REPO / "eha.sh"), "run", "--params", "/nonexistent.yaml"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.strip() == "eha.sh run: /nonexistent.yaml: no such parameters file"


@pytest.mark.parametrize("argv, needles, code", [
    (["param", "set", "no_such_node", "K3", "20", "--wait", "1"], ("no node 'no_such_node' answers on ROS_DOMAIN_ID=",),
     1),
    (["param", "frobnicate", "controller_node"], ("invalid choice",), 2),
    (["topic", "hz"], ("the topic is missing",), 1),
    (["topic", "echo", "/no/such/topic", "--count", "1", "--wait", "1"], ("no topic /no/such/topic on ROS_DOMAIN_ID=",),
     1),
    (["live", "--port", "70000"], ("not a port number",), 2),
    (["run", "--live", "--live-port", "http"], ("not a port number",), 2),
])
def test_live_tools_bad_input(capsys, monkeypatch, argv, needles, code):
    """No graph on this test's domain: the tools say where they looked, in one line."""
    monkeypatch.setenv("EHA_DOMAIN_GIVEN", "1")
    _fails(argv, capsys, *needles, code=code)
