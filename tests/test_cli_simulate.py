"""CLI tests of ``simulate`` and ``codegen``: outputs, bad input (exit 2, one line), --force, atomicity."""
from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from formation_verify.cli import main
from formation_verify.errors import SpecError

GOOD_TOML = """
model = "kinematic"
robots = 3
[gains]
c1 = 2
c2 = 5
[formation]
offsets = [[0, 0, 0], [0, 1, 0], [0, 1, 0]]
[simulation]
duration = 6
[disturbance]
signals = [{robot = 2, channel = "v"}]
"""


def _existing(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.txt").write_text("precious")
    return out


def _untouched(out, tmp_path):
    assert sorted(p.name for p in out.iterdir()) == ["mine.txt"]
    assert (out / "mine.txt").read_text() == "precious"
    assert [p.name for p in tmp_path.iterdir() if ".tmp-" in p.name or ".old-" in p.name] == []


def test_simulate_default_is_the_paper_setup(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "paper-kinematic: 5 robots" in text and "phase 1 [70, 120]" in text
    assert sorted(p.name for p in out.iterdir()) == ["errors.png", "paths.png", "summary.csv", "summary.json",
                                                     "trajectory.npz"]
    summary = json.loads((out / "summary.json").read_text())
    assert all(p["formation_time"] < 10 for p in summary["phases"])
    with np.load(out / "trajectory.npz") as z:
        assert z["states"].shape == (2401, 6, 3) and z["errors"].shape == (2401, 5, 3)


def test_simulate_config_chain_and_dynamic(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text(GOOD_TOML)
    assert main(["simulate", str(cfg), "--out", str(tmp_path / "a"), "--no-plots", "--estimate-error"]) == 0
    assert "integration error estimate" in capsys.readouterr().out
    with np.load(tmp_path / "a" / "trajectory.npz") as z:
        assert np.count_nonzero(z["disturbance"][:, 1, 3]) > 0 and np.max(np.abs(z["disturbance"])) <= 0.5
    assert main(["simulate", "--model", "dynamic", "--robots", "7", "--duration", "2", "--no-plots",
                 "--out", str(tmp_path / "b")]) == 0
    with np.load(tmp_path / "b" / "trajectory.npz") as z:
        assert z["states"].shape == (41, 8, 5)


def _bad_cases(tmp_path):
    cfg_robot = tmp_path / "robot.toml"
    cfg_robot.write_text(GOOD_TOML.replace("robot = 2", "robot = 9"))
    cfg_nan = tmp_path / "nan.toml"
    cfg_nan.write_text(GOOD_TOML.replace("duration = 6", "duration = nan"))
    cfg_toml = tmp_path / "broken.toml"
    cfg_toml.write_text("model = ")
    blocker = tmp_path / "file"
    blocker.write_text("x")
    return {
        "negative duration": (["--duration", "-5"], "--duration"),
        "nan duration": (["--duration", "nan"], "--duration"),
        "nan in config": ([str(cfg_nan)], "simulation.duration"),
        "missing robot": ([str(cfg_robot)], "disturbance.signals[0].robot"),
        "broken toml": ([str(cfg_toml)], "invalid TOML"),
        "zero robots": (["--robots", "0"], "--robots"),
        "unknown model": (["--model", "hybrid"], "simulate"),
        "config and robots": ([str(cfg_robot), "--robots", "3"], "--robots"),
        "unwritable out": (["--out", str(blocker / "sub" / "out")], "--out"),
    }


@pytest.mark.parametrize("case", ["negative duration", "nan duration", "nan in config", "missing robot",
                                  "broken toml", "zero robots", "unknown model", "config and robots",
                                  "unwritable out"])
def test_bad_input_exits_2_with_one_line_and_keeps_the_folder(case, tmp_path, capsys):
    out = _existing(tmp_path)
    argv, needle = _bad_cases(tmp_path)[case]
    if "--out" not in argv:
        argv = argv + ["--out", str(out)]
    assert main(["simulate", *argv, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("formation-verify: error: ") and needle in err
    _untouched(out, tmp_path)


def test_existing_folder_needs_force(tmp_path, capsys):
    out = _existing(tmp_path)
    assert main(["simulate", "--duration", "2", "--no-plots", "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    _untouched(out, tmp_path)
    assert main(["simulate", "--duration", "2", "--no-plots", "--out", str(out), "--force"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["summary.csv", "summary.json", "trajectory.npz"]


def test_failure_during_the_run_leaves_the_folder_untouched(tmp_path, capsys, monkeypatch):
    import formation_verify.simulation as sim

    def boom(*args, **kwargs):
        raise SpecError("simulation", "the simulation diverged (test)")
    monkeypatch.setattr(sim, "save_npz", boom)
    out = _existing(tmp_path)
    assert main(["simulate", "--duration", "2", "--no-plots", "--out", str(out), "--force"]) == 2
    assert "diverged" in capsys.readouterr().err
    _untouched(out, tmp_path)


def test_codegen_writes_the_c_export(tmp_path, capsys):
    out = tmp_path / "c"
    assert main(["codegen", "--out", str(out)]) == 0
    assert {"fv.h", "fv.c", "fv_casadi.c", "fv_casadi.h", "main.c"} <= {p.name for p in out.iterdir()}
    assert "gcc -std=c99" in capsys.readouterr().out
    existing = _existing(tmp_path)
    assert main(["codegen", "--out", str(existing)]) == 2
    _untouched(existing, tmp_path)
    assert main(["codegen", "--out", str(existing), "--prefix", "9bad", "--force"]) == 2
    _untouched(existing, tmp_path)
    assert main(["codegen", "--out", str(existing), "--force"]) == 0
    assert (existing / "fv.h").exists() and not (existing / "mine.txt").exists()


@pytest.mark.slow
def test_wheel_ships_the_numeric_packages_and_the_c_driver(tmp_path):
    """The adaptive driver is package data (numeric/c/adaptive_driver.c): a built wheel carries it."""
    root = Path(__file__).resolve().parents[1]
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(root)],
                   check=True, capture_output=True)
    wheel, = tmp_path.glob("formation_verify-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for need in ("formation_verify/numeric/c/adaptive_driver.c", "formation_verify/numeric/build.py",
                 "formation_verify/simulation/run.py", "formation_verify/defaults.py"):
        assert need in names, need
    source = zipfile.ZipFile(wheel).read("formation_verify/numeric/c/adaptive_driver.c").decode()
    assert "int fv_adaptive(" in source
