"""The command line starts without the heavy libraries: `formation-verify --help` loads no sympy.

No timing assertion (performance lives in benchmarks/): the test names the modules a start-up
imports, which is what makes it fast or slow.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from formation_verify.cli import COMMANDS, _selected_command, build_parser

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("sympy", "numpy", "casadi", "cvxpy", "clarabel", "matplotlib", "scipy", "flint")

_PROBE = """
import json, sys
from formation_verify.cli import main
try:
    main(sys.argv[1:])
except SystemExit:
    pass
print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))
"""


def _loaded(*args: str) -> set[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", _PROBE, *args], capture_output=True, text=True, env=env,
                         cwd=ROOT, check=True)
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


def test_top_level_help_and_version_load_no_heavy_library():
    for args in (["--help"], ["--version"], []):
        assert not _loaded(*args) & set(HEAVY), args


def test_the_probe_sees_a_command_that_needs_sympy():
    # the same probe on `prove --help` must see sympy (the model names come from the spec):
    # a probe that could not see an import would pass the test above vacuously
    assert "sympy" in _loaded("prove", "--help")


def test_only_the_selected_command_gets_its_arguments():
    full = build_parser()
    sub = next(a for a in full._actions if a.dest == "command").choices
    assert set(sub) == set(COMMANDS)
    assert any("--model" in a.option_strings for a in sub["prove"]._actions)
    lean = next(a for a in build_parser(["certify", "--json"])._actions if a.dest == "command").choices
    assert set(lean) == set(COMMANDS)  # every command is listed in --help either way
    assert any("--model" in a.option_strings for a in lean["certify"]._actions)
    assert not any("--model" in a.option_strings for a in lean["prove"]._actions)


@pytest.mark.parametrize("argv, command", [
    (["prove", "--model", "kinematic"], "prove"),
    (["--version"], None),
    (["simulate", "prove"], "simulate"),          # a CONFIG file called `prove` is simulate's argument
    (["-h", "sweep", "--png", "check"], "sweep"),
    (["nonsense"], None),
])
def test_selected_command_is_the_first_command_token(argv, command):
    assert _selected_command(argv) == command
