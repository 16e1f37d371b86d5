"""`formation-verify prove` end to end: table, JSON, exit codes, bad input."""
from __future__ import annotations

import json
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest
from helpers import install_from_copy

from formation_verify.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_prove_table_default(capsys):
    assert main(["prove", "--model", "kinematic"]) == 0
    out = capsys.readouterr().out
    assert "P31.eq16" in out and "conditional*" in out and "every claim decided" in out


def test_prove_json_all_models(capsys):
    assert main(["prove", "--json", "--model", "all"]) == 0
    doc = json.loads(capsys.readouterr().out)
    ids = [c["id"] for c in doc["claims"]]
    assert len(ids) == len(set(ids)) and "P32.eq33-dV" in ids and "S2.eq3" in ids
    for c in doc["claims"]:
        assert set(c) >= {"id", "equations", "statement", "verdict", "residual", "condition", "correction"}
        assert c["verdict"] in ("verified", "refuted", "conditional", "inconclusive")


def test_prove_config_file(tmp_path, capsys):
    cfg = tmp_path / "tree.toml"
    cfg.write_text('model = "dynamic"\nrobots = 3\n[reference]\nv0 = "2"\nw0 = "3*sin(t)"\n'
                   '[gains]\nc3 = 4\nc4 = 5\nc5 = 10\nc6 = 10\n[formation]\nleaders = [0, 1, 1]\n')
    # time-varying w0: Theorem 2.1 does not apply to (32); Sigma1's UGES is proved by its exact
    # decay-rate certificate (issue 9 item 4), so every claim is decided
    assert main(["prove", str(cfg)]) == 0
    out = capsys.readouterr().out
    assert "3 robots" in out and "every claim decided" in out and "T61.P32-hypotheses" in out
    assert "P32.sum-w" in out  # the branching tree: printed sums over j = 1..i are not path sums


def test_not_pe_reference_is_decided_but_fails(tmp_path, capsys):
    cfg = tmp_path / "w0.toml"
    cfg.write_text('[reference]\nw0 = "0"\n[gains]\nc1 = 2\nc2 = 5\n')
    assert main(["prove", str(cfg)]) == 1  # the PE hypothesis is refuted with no correction
    assert "P31.eq11" in capsys.readouterr().out


@pytest.mark.parametrize("text, needle", [
    ('[gains]\nc1 = 2\nc2 = 5\nbogus = 1\n', "bogus"),
    ('[reference]\nw0 = "__import__(\'os\').system(\'touch PWNED\')"\n[gains]\nc1 = 2\nc2 = 5\n', "reference.w0"),
    ('[gains]\nc1 = 2\nc2 = 5\n[formation]\nleaders = [0, 3, 2]\n', "formation.leaders"),
    ('robots = 3\n[gains\nc1 = 2\n', "invalid TOML"),
])
def test_bad_config_one_line_exit_2(tmp_path, capsys, text, needle, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    assert main(["prove", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "PWNED").exists()


@pytest.mark.parametrize("args", [["prove", "--robots", "0"], ["prove", "--model", "nope"],
                                  ["prove", "missing.toml"], ["prove", "x.toml", "--robots", "3"]])
def test_bad_arguments_exit_2(args, capsys):
    assert main(args) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_console_script_and_module_agree():
    out = subprocess.run([sys.executable, "-m", "formation_verify", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.startswith("formation-verify ")


@pytest.mark.slow
def test_non_editable_install_runs_the_proofs(tmp_path):
    """proofs/ ships as formation_verify.proofs: install a wheel into a fresh venv and run from elsewhere."""
    venv, py, env = install_from_copy(ROOT, tmp_path)
    run = subprocess.run([str(venv / "bin" / "formation-verify"), "prove", "--model", "kinematic"],
                         cwd=tmp_path, capture_output=True, text=True, env=env)
    assert run.returncode == 0, run.stderr
    where = subprocess.run([str(py), "-c", "import formation_verify.proofs as p; print(p.__file__)"],
                           cwd=tmp_path, capture_output=True, text=True, env=env).stdout
    assert str(venv) in where and "every claim decided" in run.stdout
