"""Small helpers shared by test modules (imported as ``from helpers import ...``)."""
from __future__ import annotations

import signal
from contextlib import contextmanager


def json_nodes(obj, path=()):
    """Every node of a JSON tree, pre-order, as ``(path, node)``: ``path`` the tuple of keys and list indices."""
    yield path, obj
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from json_nodes(v, path + (k,))
    elif isinstance(obj, list):
        for k, v in enumerate(obj):
            yield from json_nodes(v, path + (k,))


def json_leaves(obj):
    """The leaves (numbers, strings, booleans, nulls) of a JSON tree as ``(path, value)``, pre-order."""
    return ((p, v) for p, v in json_nodes(obj) if not isinstance(v, (dict, list)))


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


@contextmanager
def dask_cluster(n_workers: int, root, *, timeout: float = 120.0):
    """A real ``dask scheduler`` and ``n_workers`` single-threaded ``dask worker`` processes on localhost.

    Yields ``(address, workers)``: the scheduler's ``tcp://127.0.0.1:PORT`` (a free port chosen
    by the system) and the worker ``subprocess.Popen`` objects (started without a nanny, so
    killing one removes that worker for good).  Workers import the package from ``root``
    (PYTHONPATH).  Everything is stopped on exit, also on failure; starting is bounded by
    ``timeout`` seconds.
    """
    import json
    import os
    import subprocess
    import sys
    import tempfile
    import time
    from pathlib import Path

    procs = []
    folder = Path(tempfile.mkdtemp(prefix="fv-dask-"))
    paths = [str(root), str(Path(root) / "tests"), os.environ.get("PYTHONPATH", "")]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in paths if p)}
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    try:
        sched_file = folder / "scheduler.json"
        procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                                       "--port", "0", "--no-dashboard", "--scheduler-file", str(sched_file)],
                                      env=env, cwd=folder, **quiet))
        deadline = time.monotonic() + timeout
        while not sched_file.exists():
            if time.monotonic() > deadline or procs[0].poll() is not None:
                raise RuntimeError("the dask scheduler did not start")
            time.sleep(0.1)
        time.sleep(0.2)  # the file is written in one go, but give the writer a moment
        address = json.loads(sched_file.read_text())["address"]
        workers = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
                                     "--no-nanny", "--no-dashboard", "--name", f"w{k}", "--death-timeout", "60"],
                                    env=env, cwd=folder, **quiet) for k in range(n_workers)]
        procs.extend(workers)
        if n_workers:
            from distributed import Client
            with Client(address, timeout=30, set_as_default=False) as client:
                client.wait_for_workers(n_workers, timeout=max(1.0, deadline - time.monotonic()))
        yield address, workers
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=15)
        import shutil
        shutil.rmtree(folder, ignore_errors=True)


def needs_compiler(test):
    """Skip ``test`` (with the reason) where no C compiler is found (``$CC``, gcc or cc on PATH): it compiles C
    itself (custom integrator coefficients, the build cache, the C export); simulations fall back without one."""
    import pytest

    from formation_verify.numeric.build import find_compiler
    return pytest.mark.skipif(find_compiler() is None,
                              reason="no C compiler ($CC, gcc or cc on PATH): this test compiles C")(test)
