"""The compiled-code cache cannot be planted (issue 12, item 1).

A library in the cache is native code that the next run loads, so: the folder is private
(0700, owned by the user, no symlink, no writable parent), a library is loaded only when its
bytes match the SHA-256 recorded at compile time, and writes are atomic so concurrent runs on
an empty cache both succeed.  The planted library here has a constructor that creates a marker
file when it is loaded; a control run shows that loading it does create the marker.
"""
from __future__ import annotations

import ctypes
import json
import os
import shutil
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from formation_verify.errors import SpecError
from formation_verify.numeric import build

ROOT = Path(__file__).resolve().parents[1]
CC = build.find_compiler()  # the compiler the package builds with ($CC, gcc or cc on PATH)
needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler ($CC, gcc or cc on PATH) on this machine")
POSIX = hasattr(os, "geteuid")
posix_only = pytest.mark.skipif(not POSIX, reason="owner and mode checks exist only where os.geteuid exists")

#: a tiny library: double fv_twice(double)
TWICE = [("twice.c", "double fv_twice(double x) { return 2.0 * x; }\n")]


def _planted_source(marker: Path) -> str:
    return textwrap.dedent(f"""\
        #include <stdio.h>
        __attribute__((constructor)) static void fv_planted(void) {{
            FILE *f = fopen({json.dumps(str(marker))}, "w");
            if (f) {{ fputs("planted code ran\\n", f); fclose(f); }}
        }}
        double fv_twice(double x) {{ return -1.0; }}
        """)


def _compile(source: str, out: Path) -> Path:
    src = out.with_suffix(".c")
    src.write_text(source)
    subprocess.run([CC, "-shared", "-fPIC", "-o", str(out), str(src)], check=True, capture_output=True)
    return out


def _env(cache: Path, **extra: str) -> dict[str, str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT), FORMATION_VERIFY_CACHE=str(cache), **extra)
    return env


def _simulate(out: Path, env: dict[str, str], *more: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "formation_verify", "simulate", "--duration", "1", "--no-plots",
                           "--no-progress", "--out", str(out), *more], env=env, capture_output=True, text=True,
                          timeout=300)


def _libraries(cache: Path) -> list[Path]:
    return sorted(p for p in cache.iterdir() if p.name.startswith("fv_") and p.name.endswith(build.library_suffix()))


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A fresh (not yet existing) cache folder selected by $FORMATION_VERIFY_CACHE."""
    path = tmp_path / "cache"
    monkeypatch.setenv("FORMATION_VERIFY_CACHE", str(path))
    return path


@pytest.fixture
def planted(tmp_path):
    """(planted library, its marker file); the control load shows that it would run its constructor."""
    marker = tmp_path / "PLANTED_CODE_RAN"
    lib = _compile(_planted_source(marker), tmp_path / f"planted{build.library_suffix()}")
    subprocess.run([sys.executable, "-c", f"import ctypes; ctypes.CDLL({str(lib)!r})"], check=True)
    assert marker.exists(), "control: loading the planted library must create the marker"
    marker.unlink()
    return lib, marker


def _twice(path: Path) -> float:
    f = ctypes.CDLL(str(path)).fv_twice
    f.argtypes, f.restype = [ctypes.c_double], ctypes.c_double
    return f(21.0)


# -- planted / replaced / truncated libraries ---------------------------------------------------
@pytest.mark.slow
@needs_cc
def test_planted_library_is_never_loaded_by_a_run(tmp_path, planted):
    """Replace every cached library of a first ``simulate`` by the planted one: the second run
    rebuilds them (marker absent) and writes the same trajectory."""
    lib, marker = planted
    cache = tmp_path / "cache"
    env = _env(cache)
    first = _simulate(tmp_path / "a", env)
    assert first.returncode == 0, first.stderr
    cached = _libraries(cache)
    assert cached, "the first run cached no library"
    for path in cached:
        shutil.copyfile(lib, path)  # same name, manifest untouched: the attack of the issue
    second = _simulate(tmp_path / "b", env)
    assert not marker.exists(), "the planted library was loaded"
    assert second.returncode == 0, second.stderr
    planted_bytes = lib.read_bytes()
    for path in cached:
        assert path.read_bytes() != planted_bytes and build.verify_library(path)
    a, b = np.load(tmp_path / "a" / "trajectory.npz"), np.load(tmp_path / "b" / "trajectory.npz")
    assert set(a.files) == set(b.files)
    for name in a.files:
        np.testing.assert_array_equal(a[name], b[name])


@needs_cc
def test_planted_library_with_a_stale_manifest_is_rebuilt(cache, planted):
    lib, marker = planted
    path, _ = build.shared_library("fv_twice", TWICE, ("-O2",))
    good = path.read_bytes()
    os.replace(lib, path)
    assert not build.verify_library(path)
    again, _ = build.shared_library("fv_twice", TWICE, ("-O2",))
    assert again == path and again.read_bytes() == good
    assert _twice(again) == 42.0
    assert not marker.exists()


@needs_cc
def test_truncated_library_is_rebuilt(cache):
    path, key = build.shared_library("fv_twice", TWICE, ("-O2",))
    good = path.read_bytes()
    with open(path, "r+b") as fh:
        fh.truncate(len(good) // 2)
    assert not build.verify_library(path)
    again, key2 = build.shared_library("fv_twice", TWICE, ("-O2",))
    assert (again, key2) == (path, key) and again.read_bytes() == good and build.verify_library(again)
    assert _twice(again) == 42.0


@needs_cc
@pytest.mark.parametrize("damage", ["missing", "altered hash", "not JSON", "other library"])
def test_missing_or_altered_manifest_means_rebuild(cache, damage):
    path, _ = build.shared_library("fv_twice", TWICE, ("-O2",))
    manifest = path.with_name(path.name + ".manifest.json")
    data = json.loads(manifest.read_text())
    if damage == "missing":
        manifest.unlink()
    elif damage == "altered hash":
        manifest.write_text(json.dumps(dict(data, sha256="0" * 64)))
    elif damage == "not JSON":
        manifest.write_text("{")
    else:
        manifest.write_text(json.dumps(dict(data, library="fv_other.so")))
    assert not build.verify_library(path)
    inode = os.stat(path).st_ino
    again, _ = build.shared_library("fv_twice", TWICE, ("-O2",))
    assert os.stat(again).st_ino != inode, "the library was not rewritten"
    assert json.loads(manifest.read_text()) == data and build.verify_library(again)


@needs_cc
def test_symlinked_library_is_rebuilt(cache, tmp_path):
    path, _ = build.shared_library("fv_twice", TWICE, ("-O2",))
    elsewhere = tmp_path / "elsewhere.so"
    shutil.copyfile(path, elsewhere)  # same bytes, so only the symlink check can reject it
    path.unlink()
    path.symlink_to(elsewhere)
    assert not build.verify_library(path)
    again, _ = build.shared_library("fv_twice", TWICE, ("-O2",))
    assert not again.is_symlink() and build.verify_library(again)


@needs_cc
def test_manifest_records_the_sha256_and_size(cache):
    import hashlib
    path, key = build.shared_library("fv_twice", TWICE, ("-O2",))
    data = json.loads(path.with_name(path.name + ".manifest.json").read_text())
    assert data["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert data["size"] == path.stat().st_size and data["library"] == path.name and data["key"] == key
    assert [p.name for p in cache.iterdir() if p.name.startswith(".")] == []  # no temporary left


# -- the folder ----------------------------------------------------------------------------
@posix_only
def test_created_folders_are_private(tmp_path, monkeypatch):
    deep = tmp_path / "a" / "b" / "c"
    monkeypatch.setenv("FORMATION_VERIFY_CACHE", str(deep))
    old = os.umask(0o002)
    try:
        assert build.cache_dir() == deep
    finally:
        os.umask(old)
    for p in (tmp_path / "a", tmp_path / "a" / "b", deep):
        assert stat.S_IMODE(p.stat().st_mode) == 0o700, p


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="XDG_CACHE_HOME is the Linux convention")
def test_default_location_honours_xdg_cache_home(tmp_path, monkeypatch):
    monkeypatch.delenv("FORMATION_VERIFY_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    expected = tmp_path / "xdg" / "formation-verify" / build.abi_key()
    assert build.cache_dir() == expected and expected.is_dir()
    assert stat.S_IMODE(expected.stat().st_mode) == 0o700
    monkeypatch.setenv("FORMATION_VERIFY_CACHE", str(tmp_path / "override"))
    assert build.cache_dir() == tmp_path / "override"


def test_abi_key_and_library_suffix(monkeypatch):
    from formation_verify import __version__
    assert build.abi_key().startswith(f"{__version__}-{sys.platform}-")
    for platform_name, suffix in (("win32", ".dll"), ("darwin", ".dylib"), ("linux", ".so")):
        monkeypatch.setattr(sys, "platform", platform_name)
        assert build.library_suffix() == suffix


def _refused(problem_dir: Path, capsys, monkeypatch) -> tuple[Path, str]:
    monkeypatch.setenv("FORMATION_VERIFY_CACHE", str(problem_dir))
    used = build.cache_dir()
    err = capsys.readouterr().err
    return used, err


@posix_only
@pytest.mark.parametrize("mode, phrase", [(0o770, "writable by group or others"),
                                          (0o707, "writable by group or others")])
def test_group_or_other_writable_folder_is_refused(tmp_path, capsys, monkeypatch, mode, phrase):
    bad = tmp_path / f"bad{mode:o}"
    bad.mkdir()
    os.chmod(bad, mode)
    used, err = _refused(bad, capsys, monkeypatch)
    assert used != bad and used.is_dir() and stat.S_IMODE(used.stat().st_mode) == 0o700
    assert err.count("\n") == 1 and "not using the compiled-code cache" in err and phrase in err
    assert build.cache_dir() == used and capsys.readouterr().err == ""  # one note per process


def test_symlinked_folder_is_refused(tmp_path, capsys, monkeypatch):
    real = tmp_path / "real"
    real.mkdir(mode=0o700)
    link = tmp_path / "link"
    link.symlink_to(real, target_is_directory=True)
    used, err = _refused(link, capsys, monkeypatch)
    assert used not in (link, real) and "symbolic link" in err and err.count("\n") == 1


@posix_only
def test_folder_owned_by_someone_else_is_refused(tmp_path, capsys, monkeypatch):
    if os.geteuid() != 0:
        pytest.skip("creating a folder owned by another user needs root")
    other = tmp_path / "other"
    other.mkdir(mode=0o700)
    os.chown(other, 65534, 65534)
    used, err = _refused(other, capsys, monkeypatch)
    assert used != other and "owned by uid 65534" in err


@posix_only
def test_parent_folders_are_checked(tmp_path):
    parent = tmp_path / "shared"
    parent.mkdir(mode=0o700)
    cache = parent / "cache"
    cache.mkdir(mode=0o700)
    assert build.cache_problem(cache) is None
    os.chmod(parent, 0o777)  # anyone could rename `cache` away and put their own there
    assert "parent folder" in build.cache_problem(cache)
    os.chmod(parent, 0o777 | stat.S_ISVTX)  # like /tmp: others cannot rename our entries
    assert build.cache_problem(cache) is None
    os.chmod(parent, 0o700)
    if os.geteuid() == 0:
        os.chown(parent, 65534, 65534)
        assert "owned by uid 65534" in build.cache_problem(cache)


def test_without_getuid_only_the_symlink_check_applies(tmp_path, monkeypatch):
    """The Windows path: no os.geteuid, so no owner or mode check (the ACL of %LOCALAPPDATA% is private)."""
    monkeypatch.delattr(os, "geteuid", raising=False)
    folder = tmp_path / "open"
    folder.mkdir()
    os.chmod(folder, 0o777)
    assert build.cache_problem(folder) is None
    link = tmp_path / "link"
    link.symlink_to(folder, target_is_directory=True)
    assert build.cache_problem(link) == "it is a symbolic link"


def test_uncreatable_folder_falls_back(tmp_path, capsys, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    used, err = _refused(blocker / "cache", capsys, monkeypatch)
    assert used.is_dir() and "cannot create it" in err


@pytest.mark.slow
@needs_cc
@posix_only
@pytest.mark.parametrize("kind", ["group-writable", "symlink"])
def test_refused_cache_run_still_succeeds(tmp_path, kind):
    """A whole ``simulate`` with a refused cache: one note, exit 0, nothing written into the folder."""
    real = tmp_path / "real"
    real.mkdir(mode=0o700)
    if kind == "group-writable":
        os.chmod(real, 0o775)
        cache = real
    else:
        cache = tmp_path / "link"
        cache.symlink_to(real, target_is_directory=True)
    proc = _simulate(tmp_path / "out", _env(cache))
    assert proc.returncode == 0, proc.stderr
    notes = [line for line in proc.stderr.splitlines() if "not using the compiled-code cache" in line]
    assert len(notes) == 1 and str(cache) in notes[0]
    assert list(real.iterdir()) == []
    assert (tmp_path / "out" / "trajectory.npz").is_file()


# -- concurrency -------------------------------------------------------------------------
@pytest.mark.slow
@needs_cc
def test_concurrent_runs_on_an_empty_cache_both_succeed(tmp_path):
    cache = tmp_path / "cache"
    env = _env(cache)
    cmd = [sys.executable, "-m", "formation_verify", "simulate", "--duration", "1", "--no-plots", "--no-progress"]
    procs = [subprocess.Popen([*cmd, "--out", str(tmp_path / name)], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for name in ("p1", "p2")]
    results = [p.communicate(timeout=300) for p in procs]
    for p, (_, err) in zip(procs, results):
        assert p.returncode == 0, err
    # reference: the same run alone, on its own fresh cache
    ref = _simulate(tmp_path / "ref", _env(tmp_path / "cache-ref"))
    assert ref.returncode == 0, ref.stderr
    want = np.load(tmp_path / "ref" / "trajectory.npz")
    for name in ("p1", "p2"):
        got = np.load(tmp_path / name / "trajectory.npz")
        for key in want.files:
            np.testing.assert_array_equal(got[key], want[key])
    libs = _libraries(cache)
    assert libs and all(build.verify_library(p) for p in libs)
    assert [p.name for p in cache.iterdir() if p.name.startswith(".")] == []


_WORKER = """
import ctypes, sys
from formation_verify.numeric import build
path, _ = build.shared_library("fv_twice", [("twice.c", "double fv_twice(double x) { return 2.0 * x; }\\n")], ("-O2",))
f = ctypes.CDLL(str(path)).fv_twice
f.argtypes, f.restype = [ctypes.c_double], ctypes.c_double
assert build.verify_library(path)
print(f(21.0))
"""


@needs_cc
def test_four_concurrent_builds_of_one_library(tmp_path):
    env = _env(tmp_path / "cache")
    procs = [subprocess.Popen([sys.executable, "-c", _WORKER], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(4)]
    for p in procs:
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0 and out.strip() == "42.0", err


def test_no_compiler_is_a_keyed_error(cache, monkeypatch):
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setattr(build.shutil, "which", lambda name: None)
    with pytest.raises(SpecError, match="^CC: no C compiler"):
        build.shared_library("fv_never_cached", [("x.c", "int fv_x;\n")], ("-O2",))
