"""Small helpers shared by test modules (imported as ``from helpers import ...``)."""
from __future__ import annotations

import signal
from contextlib import contextmanager


@contextmanager
def time_limit(seconds: int):
    """Fail (not hang) when the body runs longer than ``seconds`` (SIGALRM, main thread)."""
    def expired(signum, frame):
        raise AssertionError(f"did not finish within {seconds} s")
    old = signal.signal(signal.SIGALRM, expired)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def install_from_copy(root, tmp_path):
    """Install the package (no deps) from a copy of ``root`` into a fresh venv; returns (venv, python, env).

    Built from a copy: a build in the tree itself leaves build/lib behind, whose stale modules
    (files since moved or deleted) a later wheel would ship. ``env`` drops PYTHONPATH, so what
    runs comes from the installed package.
    """
    import os
    import shutil
    import subprocess
    import sys

    src = tmp_path / "src"
    shutil.copytree(root, src, ignore=shutil.ignore_patterns(".git", "build", "dist", "*.egg-info", "__pycache__",
                                                             ".pytest_cache"))
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True)
    py = venv / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "--no-deps", "-q", str(src)], check=True, capture_output=True)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return venv, py, env


def needs_compiler(test):
    """Skip ``test`` (with the reason) where no C compiler is found (``$CC``, gcc or cc on PATH): it compiles C
    itself (custom integrator coefficients, the build cache, the C export); simulations fall back without one."""
    import pytest

    from formation_verify.numeric.build import find_compiler
    return pytest.mark.skipif(find_compiler() is None,
                              reason="no C compiler ($CC, gcc or cc on PATH): this test compiles C")(test)
