"""Two checkouts of the repository, one installed editable: each run takes the package from one tree.

Checkout A is installed editable into a fresh venv; the commands are run from checkout B's
folder. ``python -m formation_verify`` (and ``python -c``) from B's folder put B first on
``sys.path``, so ``formation_verify`` comes from B, and ``formation_verify.proofs`` must come
from B too (``proofs/`` sits at the top of the repository; the editable install maps it to A's,
and ``formation_verify._SourceTreeProofs`` binds it to the package's own tree). The venv's
``formation-verify`` console script starts from the venv's ``bin/``, so both come from A.

Each checkout is a ``git clone`` of this repository's HEAD with the working tree's uncommitted
changes (tracked and untracked files) laid over it, so the test checks the code as it is.
Which files a command imported is read from ``PYTHONVERBOSE`` output of the very run.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROBE = ("import formation_verify, formation_verify.proofs as p; "
         "print(formation_verify.__file__); print(p.__file__)")

pytestmark = pytest.mark.slow


def _git(*args: str, cwd: Path = ROOT, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["git", *args], cwd=cwd, check=check, capture_output=True)


def _checkout(dest: Path) -> Path:
    """A clone of HEAD plus the working tree's changes to tracked files and its untracked files."""
    _git("clone", "-q", str(ROOT), str(dest))
    diff = _git("diff", "HEAD", "--binary").stdout
    if diff.strip():
        subprocess.run(["git", "apply", "--whitespace=nowarn", "-"], cwd=dest, input=diff, check=True,
                       capture_output=True)
    for rel in _git("ls-files", "--others", "--exclude-standard", "-z").stdout.decode().split("\0"):
        if rel:
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, dest / rel)
    return dest


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONVERBOSE", "PYTHONHOME")}
    return env | extra


@pytest.fixture(scope="module")
def trees(tmp_path_factory) -> dict[str, Path]:
    if shutil.which("git") is None or _git("rev-parse", "--is-inside-work-tree", check=False).returncode:
        pytest.skip("needs git and a git checkout of the repository")
    base = tmp_path_factory.mktemp("checkouts")
    a, b = _checkout(base / "A"), _checkout(base / "B")
    venv = base / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True)
    subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "--no-deps", "-q", "-e", str(a)],
                   check=True, capture_output=True, env=_env())
    return {"A": a, "B": b, "venv": venv, "base": base}


def _files_of(tree: Path) -> tuple[str, str]:
    return str(tree / "formation_verify" / "__init__.py"), str(tree / "proofs" / "__init__.py")


def _probe(python: Path, cwd: Path) -> list[str]:
    out = subprocess.run([str(python), "-c", PROBE], cwd=cwd, capture_output=True, text=True, env=_env())
    assert out.returncode == 0, out.stderr
    return [str(Path(line).resolve()) for line in out.stdout.split()]


def _prove(command: list[str], cwd: Path) -> subprocess.CompletedProcess:
    """``prove --model kinematic`` with every imported file named on stderr (PYTHONVERBOSE)."""
    return subprocess.run([*command, "prove", "--model", "kinematic"], cwd=cwd, capture_output=True, text=True,
                          env=_env(PYTHONVERBOSE="1"))


def _imported_from(run: subprocess.CompletedProcess, tree: Path, other: Path) -> None:
    assert run.returncode == 0 and "every claim decided" in run.stdout, run.stdout[-2000:]
    missing = [f for f in _files_of(tree) if f not in run.stderr]
    assert not missing, f"not imported by this run: {missing}"
    stray = sorted({line for line in run.stderr.splitlines() if f"{other}{os.sep}" in line})
    assert not stray, f"files of the other checkout were imported: {stray[:5]}"


def test_module_run_from_the_second_checkout_takes_both_from_it(trees):
    a, b, py = trees["A"], trees["B"], trees["venv"] / "bin" / "python"
    assert _probe(py, b) == list(_files_of(b.resolve()))
    _imported_from(_prove([str(py), "-m", "formation_verify"], b), b, a)


def test_console_script_takes_both_from_the_installed_checkout(trees):
    a, b, venv = trees["A"], trees["B"], trees["venv"]
    assert _probe(venv / "bin" / "python", trees["base"]) == list(_files_of(a.resolve()))
    _imported_from(_prove([str(venv / "bin" / "formation-verify")], b), a, b)
