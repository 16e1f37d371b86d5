"""Exit 3: an exception escaping a command is one line naming it, never a raw traceback (issue 12, item 2)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from formation_verify import cli
from formation_verify.commands import prove as prove_command
from formation_verify.errors import FormationVerifyError, SpecError

ROOT = Path(__file__).resolve().parents[1]


def _raiser(exc: BaseException):
    def run(args):
        raise exc
    return run


@pytest.mark.parametrize("exc", [ZeroDivisionError("division by zero"), RecursionError("maximum recursion depth"),
                                 FormationVerifyError("compiled fv_run returned status 1"),
                                 KeyError("missing"), OverflowError("a\nmulti-line\n  message")])
def test_internal_error_is_one_line_and_exit_3(monkeypatch, capsys, exc):
    monkeypatch.setattr(prove_command, "run", _raiser(exc))
    assert cli.main(["prove"]) == cli.EXIT_INTERNAL == 3
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 1 and "Traceback" not in captured.err
    assert lines[0].startswith(f"formation-verify: internal error: {type(exc).__name__}: ")
    assert lines[0].endswith("(run with --debug for the traceback; please report it)")


@pytest.mark.parametrize("argv", [["--debug", "prove"], ["prove", "--debug"]])
def test_debug_prints_the_traceback(monkeypatch, capsys, argv):
    monkeypatch.setattr(prove_command, "run", _raiser(ZeroDivisionError("planted bug")))
    assert cli.main(argv) == 3
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err and "ZeroDivisionError: planted bug" in err
    assert err.rstrip().splitlines()[-1].startswith("formation-verify: internal error: ZeroDivisionError")


def test_the_other_exits_are_unchanged(monkeypatch, capsys):
    monkeypatch.setattr(prove_command, "run", _raiser(SpecError("gains.c1", "expected a positive number")))
    assert cli.main(["prove"]) == 2
    assert capsys.readouterr().err == "formation-verify: error: gains.c1: expected a positive number\n"
    monkeypatch.setattr(prove_command, "run", _raiser(KeyboardInterrupt()))
    assert cli.main(["prove"]) == 130
    monkeypatch.setattr(prove_command, "run", lambda args: 1)
    assert cli.main(["prove"]) == 1
    assert cli.main(["prove", "--no-such-option"]) == 2  # usage errors stay exit 2


def test_long_message_is_shortened():
    line = cli.internal_error_line(ValueError("x" * 10_000))
    assert len(line) < 500 and "\n" not in line


def test_internal_error_from_a_real_process():
    """A real failure below a command, end to end: a library that cannot be loaded."""
    code = ("import sys\n"
            "from formation_verify import cli\n"
            "from formation_verify.commands import prove\n"
            "def run(args):\n"
            "    import ctypes\n"
            "    ctypes.CDLL('/nonexistent/fv_missing.so')\n"
            "prove.run = run\n"
            "sys.exit(cli.main(sys.argv[1:]))\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-c", code, "prove"], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 3, proc.stderr
    assert proc.stderr.startswith("formation-verify: internal error: OSError: ") and proc.stderr.count("\n") == 1
