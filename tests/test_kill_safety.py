"""Output folders are replaced atomically (issue 12, item 5).

``simulate``, ``reproduce`` and ``codegen`` write into a hidden temporary folder next to
``--out`` (``.<name>.tmp-*``) that is renamed into place only when complete, so a run that
fails, is interrupted (SIGINT) or killed (SIGKILL) leaves ``--out`` as it was or complete.
A SIGKILL can leave the hidden temporary folder behind (nothing can clean up after it); that
is the one leftover allowed, and it is never named like an output folder.
"""
from __future__ import annotations

import os
import shutil
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from formation_verify.commands import simulate as simulate_command
from formation_verify.commands.simulate import atomic_output_dir
from formation_verify.errors import SpecError

ROOT = Path(__file__).resolve().parents[1]
CC = shutil.which("gcc") or shutil.which("cc")
#: simulated seconds of the run that is killed, on the paper's set-up with the fixed DOP853 step of 0.05 s
#: (the `init` template with ``method = "dop853"``): long enough (about 4 s of wall time after the temporary
#: folder appears, in 20 chunks; 3000 s left only about 1 s) that the kill lands mid-run.  The fixed step, not
#: the adaptive default, so that the run's length does not depend on the adaptive integrator's speed.  (Runs
#: that exited 0 after a SIGINT or SIGTERM in full-suite runs had inherited the signals blocked: see
#: test_a_run_started_with_the_signals_blocked_is_still_interrupted.)
KILLED_DURATION = "20000"


def _snapshot(folder: Path) -> dict[str, bytes] | None:
    """{relative path: bytes} of every file under ``folder`` (None when it does not exist)."""
    if not folder.exists():
        return None
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _hidden_leftovers(parent: Path, name: str) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if p.name.startswith(f".{name}."))


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _old(out: Path) -> dict[str, bytes]:
    out.mkdir(parents=True)
    (out / "old.txt").write_text("the previous run\n")
    (out / "sub").mkdir()
    (out / "sub" / "deep.txt").write_text("deep\n")
    return _snapshot(out)


# -- atomic_output_dir in process ------------------------------------------------------------------
def test_new_folder_appears_complete_with_a_normal_mode(tmp_path):
    out = tmp_path / "out"
    with atomic_output_dir(out, force=False) as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".out.tmp-")
        (tmp / "a.txt").write_text("a")
        assert not out.exists()
    assert _snapshot(out) == {"a.txt": b"a"}
    assert stat.S_IMODE(out.stat().st_mode) == 0o777 & ~_umask()
    assert _hidden_leftovers(tmp_path, "out") == []


@pytest.mark.parametrize("exc", [RuntimeError("boom"), KeyboardInterrupt()])
@pytest.mark.parametrize("existing", [False, True])
def test_failure_leaves_the_folder_as_it_was(tmp_path, exc, existing):
    out = tmp_path / "out"
    before = _old(out) if existing else None
    with pytest.raises(type(exc)):
        with atomic_output_dir(out, force=True) as tmp:
            (tmp / "half.txt").write_text("half")
            raise exc
    assert _snapshot(out) == before
    assert _hidden_leftovers(tmp_path, "out") == []


@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2-exchange", "two-renames"])
def test_force_replaces_the_whole_folder(tmp_path, monkeypatch, exchange):
    if not exchange:
        monkeypatch.setattr(simulate_command, "_exchange", lambda a, b: False)
    out = tmp_path / "out"
    _old(out)
    os.chmod(out, 0o750)
    with atomic_output_dir(out, force=True) as tmp:
        (tmp / "new.txt").write_text("new")
    assert _snapshot(out) == {"new.txt": b"new"}
    assert stat.S_IMODE(out.stat().st_mode) == 0o750  # the replaced folder's mode is kept
    assert _hidden_leftovers(tmp_path, "out") == []


def test_exchange_is_used_on_linux(tmp_path):
    if not sys.platform.startswith("linux"):
        pytest.skip("renameat2 is Linux only")
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    (a / "from_a").touch(), (b / "from_b").touch()
    if not simulate_command._exchange(a, b):
        pytest.skip("this file system or libc has no RENAME_EXCHANGE")
    assert (a / "from_b").exists() and (b / "from_a").exists()


def test_failed_second_rename_restores_the_old_folder(tmp_path, monkeypatch):
    monkeypatch.setattr(simulate_command, "_exchange", lambda a, b: False)
    out = tmp_path / "out"
    before = _old(out)
    real_replace = os.replace

    def replace(src, dst):
        if Path(src).name.startswith(".out.tmp-"):
            raise PermissionError(13, "Permission denied")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(SpecError, match="^--out: cannot replace"):
        with atomic_output_dir(out, force=True) as tmp:
            (tmp / "new.txt").write_text("new")
    assert _snapshot(out) == before
    assert _hidden_leftovers(tmp_path, "out") == []


def test_non_empty_folder_needs_force_and_nothing_is_created(tmp_path):
    out = tmp_path / "out"
    before = _old(out)
    with pytest.raises(SpecError, match="use --force"):
        with atomic_output_dir(out, force=False):
            pytest.fail("the block must not run")
    assert _snapshot(out) == before and _hidden_leftovers(tmp_path, "out") == []
    (tmp_path / "file").write_text("x")
    with pytest.raises(SpecError, match="not a folder"):
        with atomic_output_dir(tmp_path / "file", force=True):
            pass


def test_symlinked_out_replaces_its_target(tmp_path):
    target = tmp_path / "target"
    _old(target)
    link = tmp_path / "link"
    link.symlink_to(target, target_is_directory=True)
    with atomic_output_dir(link, force=True) as tmp:
        (tmp / "new.txt").write_text("new")
    assert link.is_symlink() and _snapshot(target) == {"new.txt": b"new"}
    assert _hidden_leftovers(tmp_path, "target") == [] and _hidden_leftovers(tmp_path, "link") == []


# -- a real run, killed ------------------------------------------------------------------------
def _command(config: Path, out: Path, *more: str) -> list[str]:
    return [sys.executable, "-m", "formation_verify", "simulate", str(config), "--duration", KILLED_DURATION,
            "--no-plots", "--no-progress", "--out", str(out), *more]


def _fixed_step_config(path: Path) -> Path:
    """The `init` template (the paper's set-up) integrated with the fixed DOP853 step of 0.05 s."""
    from formation_verify.cli import main

    assert main(["init", str(path)]) == 0
    lines = path.read_text().splitlines()
    lines = ['method = "dop853"' if ln.startswith("method =") else ("step = 0.05" if ln.startswith("# step =") else ln)
             for ln in lines]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def warm(tmp_path_factory):
    """(environment with a warm private cache, a complete output of the run that gets killed)."""
    if CC is None:
        pytest.skip("no C compiler (gcc/cc) on this machine")
    base = tmp_path_factory.mktemp("kill")
    env = dict(os.environ, PYTHONPATH=str(ROOT), FORMATION_VERIFY_CACHE=str(base / "cache"))
    config = _fixed_step_config(base / "fixed.toml")
    done = base / "complete"
    proc = subprocess.run(_command(config, done), env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert _is_complete(done, done)
    assert '"method": "dop853"' in (done / "summary.json").read_text()
    return env, done, config


def _is_complete(out: Path, reference: Path) -> bool:
    """``out`` holds the files of the complete reference run, with the same trajectory."""
    if _snapshot(out) is None or set(_snapshot(out)) != set(_snapshot(reference)):
        return False
    got, want = np.load(out / "trajectory.npz"), np.load(reference / "trajectory.npz")
    return set(got.files) == set(want.files) and all(np.array_equal(got[k], want[k]) for k in want.files)


@pytest.mark.slow
@pytest.mark.parametrize("existing", [False, True], ids=["new-out", "force-over-existing"])
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT, signal.SIGTERM], ids=["SIGKILL", "SIGINT", "SIGTERM"])
def test_killed_run_leaves_out_as_it_was(tmp_path, warm, sig, existing):
    env, complete, config = warm
    parent = tmp_path / "runs"
    parent.mkdir()
    out = parent / "D"
    before = _old(out) if existing else None
    proc = subprocess.Popen(_command(config, out, "--force"), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    deadline = time.monotonic() + 120
    while not _hidden_leftovers(parent, "D"):
        assert proc.poll() is None, f"the run ended before its temporary folder was seen: {proc.communicate()}"
        assert time.monotonic() < deadline, "no temporary folder appeared"
        time.sleep(0.02)
    time.sleep(0.5)  # mid-run: the kernel is integrating into the temporary folder
    assert proc.poll() is None, "the run finished before the kill; raise KILLED_DURATION"
    os.kill(proc.pid, sig)
    _, err = proc.communicate(timeout=120)
    after = _snapshot(out)
    if sig == signal.SIGKILL:
        assert proc.returncode == -signal.SIGKILL
    elif sig == signal.SIGINT:
        assert proc.returncode == 130 and "interrupted" in err and "Traceback" not in err, err
    else:
        assert proc.returncode == 143 and "terminated" in err and "Traceback" not in err, err
    assert after == before or _is_complete(out, complete), "the output folder is neither as it was nor complete"
    assert after == before, "killed 0.5 s into a run of several seconds, the folder must still be the old one"
    leftovers = _hidden_leftovers(parent, "D")
    if sig in (signal.SIGINT, signal.SIGTERM):
        assert leftovers == [], "an interrupted or terminated run must delete its temporary folder"
    else:
        assert all(name.startswith(".D.tmp-") for name in leftovers)
    visible = sorted(p.name for p in parent.iterdir() if not p.name.startswith("."))
    assert visible == (["D"] if existing else [])


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(signal, "pthread_sigmask"), reason="no pthread_sigmask on this platform")
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_run_started_with_the_signals_blocked_is_still_interrupted(tmp_path, warm, sig):
    """A blocked signal mask is inherited through fork and exec: started from a thread that had SIGINT and
    SIGTERM blocked (as a library had left a pytest-xdist worker), the run ignored both, ran to the end and
    exited 0 (the flaky failure of the test above in full-suite runs).  The CLI unblocks them at start."""
    env, _, config = warm
    parent = tmp_path / "runs"
    parent.mkdir()
    out = parent / "D"
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        proc = subprocess.Popen(_command(config, out), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)
    deadline = time.monotonic() + 120
    while not _hidden_leftovers(parent, "D"):
        assert proc.poll() is None, f"the run ended before its temporary folder was seen: {proc.communicate()}"
        assert time.monotonic() < deadline, "no temporary folder appeared"
        time.sleep(0.02)
    time.sleep(0.5)
    assert proc.poll() is None, "the run finished before the kill; raise KILLED_DURATION"
    os.kill(proc.pid, sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == (130 if sig == signal.SIGINT else 143), err
    assert not out.exists() and _hidden_leftovers(parent, "D") == []
