"""The one gcc + ctypes build helper of every compiled artefact, with its on-disk cache.

Two kinds of shared library are built here: CasADi-generated C of a Function
(:func:`compile_function`, loaded as a :class:`CompiledFunction`) and the adaptive
integrator, the generated right-hand side linked with the hand-written driver
``numeric/c/adaptive_driver.c`` (:func:`~formation_verify.numeric.adaptive.compile_adaptive`).
Both go through :func:`shared_library`, which caches the library keyed by a hash of the
sources, the flags and the defines, so unchanged code is compiled once.

The cache holds native code that this process loads, so it must not be plantable:

* Location (:func:`cache_dir`): ``$FORMATION_VERIFY_CACHE`` if set, else the user's cache
  folder (``platformdirs``: ``$XDG_CACHE_HOME`` or ``~/.cache`` on Linux,
  ``~/Library/Caches`` on macOS, ``%LOCALAPPDATA%`` on Windows) ``/formation-verify/<ABI key>``
  (:func:`abi_key`).  Folders it creates get mode 0700.
* Refusal (:func:`cache_problem`): a cache folder that is a symbolic link, is not owned by the
  current user or is group/other-writable, or one of whose parent folders (the resolved
  path up to ``/``) is owned by someone other than the user or root or is group/other-writable
  without the sticky bit (whoever can write a parent can rename the cache folder away and
  put their own in its place), is not used: one note on stderr, and the process compiles
  into a fresh private folder (``mkdtemp``, deleted at exit).  Where ``os.geteuid`` does not
  exist (Windows) owners and modes are not checked (the folder's ACL under
  ``%LOCALAPPDATA%`` is private to the user); the symbolic-link check still applies.
* Integrity: every library's SHA-256 and size are written at compile time into a manifest
  next to it (``<library>.manifest.json``); before a cached library is returned for loading
  its bytes are hashed and compared.  A replaced, truncated or symlinked library, or a
  missing or altered manifest, means the library is rebuilt, never loaded.  This guards
  against corruption and against a library replaced without its manifest; someone who can
  rewrite both in a private folder already runs as the user.
* Atomic writes: a library is compiled in a private temporary folder, then written into the
  cache under a unique temporary name and renamed into place (``os.replace``), first the
  library, then its manifest; concurrent processes on an empty cache each build, and each
  loads a complete, verified library.
"""
from __future__ import annotations

import atexit
import contextlib
import ctypes
import hashlib
import json
import os
import platform
import shutil
import stat
import subprocess
import sys
import tempfile
from importlib import resources
from pathlib import Path
from typing import Any, Sequence

import casadi as ca
import numpy as np
import platformdirs

from formation_verify import __version__
from formation_verify.errors import FormationVerifyError, SpecError

__all__ = ["cache_dir", "cache_problem", "abi_key", "library_suffix", "verify_library", "default_flags", "c_source",
           "generate_c", "shared_library", "CompiledFunction", "compile_function", "NoCompilerError", "find_compiler",
           "note_no_compiler", "EvaluatedFunction", "NO_COMPILER_NOTE"]

#: The one line printed on stderr (once per process) when a run falls back to CasADi's own evaluation.
NO_COMPILER_NOTE = ("formation-verify: note: no C compiler found (gcc/cc on PATH, or $CC); simulating with "
                    "CasADi's own evaluation and scipy's DOP853 instead of compiled code (same equations, slower)")
_NOTED: list[bool] = []


class NoCompilerError(SpecError):
    """No C compiler: neither ``$CC`` (when set) nor ``gcc``/``cc`` on PATH is an executable (key ``CC``)."""

    def __init__(self) -> None:
        cc = os.environ.get("CC")
        super().__init__("CC", f"$CC = {cc!r} is not an executable C compiler" if cc else
                         "no C compiler (gcc/cc) found; install gcc or set CC to a C compiler")


def find_compiler() -> str | None:
    """The C compiler to use: ``$CC`` if set (a name on PATH or a path; ``None`` if it is not executable),
    else ``gcc`` or ``cc`` on PATH, else ``None``."""
    cc = os.environ.get("CC")
    if cc:
        return shutil.which(cc)
    return shutil.which("gcc") or shutil.which("cc")


def note_no_compiler() -> None:
    """Print :data:`NO_COMPILER_NOTE` on stderr, once per process."""
    if not _NOTED:
        _NOTED.append(True)
        print(NO_COMPILER_NOTE, file=sys.stderr)

#: Options of CasADi's C code generator for every compiled artefact.
_CODEGEN_OPTIONS = {"casadi_real": "double", "casadi_int": "long long int"}

#: Format tag of a library's manifest.
MANIFEST_FORMAT = "formation-verify-library/1"

#: refused cache folder -> the private temporary folder used instead by this process
_FALLBACK: dict[Path, Path] = {}


def abi_key() -> str:
    """The cache's sub-folder: package version, platform and machine (e.g. ``0.1.0-linux-x86_64``)."""
    return f"{__version__}-{sys.platform}-{platform.machine().lower() or 'unknown'}"


def library_suffix() -> str:
    """``.dll`` on Windows, ``.dylib`` on macOS, ``.so`` elsewhere."""
    return {"win32": ".dll", "cygwin": ".dll", "darwin": ".dylib"}.get(sys.platform, ".so")


def _uid() -> int | None:
    """The effective user id (the owner of the files this process creates), or ``None`` where the
    platform has none (Windows)."""
    geteuid = getattr(os, "geteuid", None)
    return geteuid() if geteuid is not None else None


def _default_root() -> Path:
    return Path(platformdirs.user_cache_dir("formation-verify", appauthor=False)) / abi_key()


def _make_private_dirs(path: Path) -> None:
    """Create ``path`` and its missing parents, each with mode 0700 (existing ones untouched)."""
    missing = []
    p = path
    while not os.path.lexists(p) and p.parent != p:
        missing.append(p)
        p = p.parent
    for p in reversed(missing):
        try:
            os.mkdir(p, 0o700)
        except FileExistsError:  # a concurrent process made it; cache_problem judges it
            continue
        os.chmod(p, 0o700)  # the umask may have removed bits; never adds any


def cache_problem(path: str | Path) -> str | None:
    """Why the folder ``path`` must not hold compiled code (a phrase), or ``None`` when it may.

    Refused: a symbolic link, not a folder, (POSIX) not owned by the current user,
    group/other-writable, or a parent folder of its resolved location that is owned by
    someone other than the user or root, or group/other-writable without the sticky bit.
    """
    path = Path(path)
    try:
        st = os.lstat(path)
    except OSError as err:
        return f"cannot read it ({err.strerror or err})"
    if stat.S_ISLNK(st.st_mode):
        return "it is a symbolic link"
    if not stat.S_ISDIR(st.st_mode):
        return "it is not a folder"
    uid = _uid()
    if uid is None:
        return None
    if st.st_uid != uid:
        return f"it is owned by uid {st.st_uid}, not by the current user (uid {uid})"
    if st.st_mode & 0o022:
        return f"it is writable by group or others (mode {stat.S_IMODE(st.st_mode):04o})"
    parent = Path(os.path.realpath(path.parent))
    for folder in (parent, *parent.parents):
        try:
            pst = os.stat(folder)
        except OSError as err:
            return f"cannot read its parent folder {folder} ({err.strerror or err})"
        if pst.st_uid not in (uid, 0):
            return f"its parent folder {folder} is owned by uid {pst.st_uid} (neither the current user nor root)"
        if pst.st_mode & 0o022 and not pst.st_mode & stat.S_ISVTX:
            return f"its parent folder {folder} is writable by group or others without the sticky bit"
    return None


def _private_folder(refused: Path, reason: str) -> Path:
    """The private temporary folder of this process that replaces the refused cache ``refused``."""
    if refused not in _FALLBACK:
        tmp = Path(tempfile.mkdtemp(prefix="formation-verify-cache-"))
        atexit.register(shutil.rmtree, tmp, True)
        _FALLBACK[refused] = tmp
        print(f"formation-verify: note: not using the compiled-code cache {refused}: {reason}; "
              f"compiling into the private folder {tmp} for this run", file=sys.stderr)
    return _FALLBACK[refused]


def cache_dir() -> Path:
    """The folder of cached shared libraries (created with mode 0700 if missing, checked).

    ``$FORMATION_VERIFY_CACHE`` if set, else ``<user cache folder>/formation-verify/<abi_key()>``.
    A folder refused by :func:`cache_problem` (or that cannot be created) is replaced, for
    this process, by a fresh private temporary folder, with one note on stderr.
    """
    root = os.environ.get("FORMATION_VERIFY_CACHE")
    path = Path(os.path.abspath(Path(root).expanduser() if root else _default_root()))
    if path in _FALLBACK:
        return _FALLBACK[path]
    try:
        _make_private_dirs(path)
    except OSError as err:
        return _private_folder(path, f"cannot create it ({err.strerror or err})")
    problem = cache_problem(path)
    return path if problem is None else _private_folder(path, problem)


def _manifest_path(library: Path) -> Path:
    return library.with_name(library.name + ".manifest.json")


def verify_library(library: str | Path) -> bool:
    """Whether ``library`` is a regular file whose size and SHA-256 match its manifest."""
    library = Path(library)
    try:
        if not stat.S_ISREG(os.lstat(library).st_mode):
            return False
        manifest = json.loads(_manifest_path(library).read_text())
        data = library.read_bytes()
        return (isinstance(manifest, dict) and manifest.get("format") == MANIFEST_FORMAT
                and manifest.get("library") == library.name and manifest.get("size") == len(data)
                and manifest.get("sha256") == hashlib.sha256(data).hexdigest())
    except (OSError, ValueError):
        return False


def _write_atomic(path: Path, data: bytes, mode: int) -> None:
    """Write ``data`` to ``path`` under a unique temporary name in its folder, then rename."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def default_flags() -> tuple[str, ...]:
    """gcc flags: ``-O3 -fno-thread-jumps``, plus AVX2/FMA when this CPU has them (part of the cache key).

    ``-fno-thread-jumps`` keeps CasADi's input reads (``arg[i] ? arg[i][k] : 0``) from splitting
    a ``cos(a)`` and ``sin(a)`` pair into different branches, so gcc merges them into one
    ``sincos`` call (about 9 % of a right-hand-side evaluation of a long chain); no effect on
    IEEE semantics."""
    try:
        cpu = Path("/proc/cpuinfo").read_text().split()
    except OSError:
        cpu = []
    base = ("-O3", "-fno-thread-jumps")
    return base + ("-mavx2", "-mfma") if "avx2" in cpu and "fma" in cpu else base


def c_source(name: str) -> str:
    """A C file shipped with the package in ``formation_verify/numeric/c/`` (e.g. ``adaptive_driver.c``)."""
    return resources.files("formation_verify.numeric").joinpath("c", name).read_text()


def generate_c(function: ca.Function, filename: str) -> str:
    """CasADi's generated C of ``function`` (double, ``long long int`` indices), as text."""
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(filename, dict(_CODEGEN_OPTIONS))
        cg.add(function)
        cg.generate(tmp + os.sep)
        return Path(tmp, filename).read_text()


def shared_library(stem: str, sources: Sequence[tuple[str, str]], flags: Sequence[str],
                   defines: Sequence[str] = (), libraries: Sequence[str] = ()) -> tuple[Path, str]:
    """Compile C ``sources`` (``(file name, text)`` pairs) into one cached, verified shared library.

    Returns ``(path, key)``: ``key`` hashes the texts, the flags, the defines and the ``libraries`` (linker
    arguments after the sources, e.g. ``-lmvec``; ``-lm`` always); the
    library is ``<cache>/<stem>_<key><suffix>`` (:func:`cache_dir`, :func:`library_suffix`).
    A cached library is returned only when :func:`verify_library` accepts it; otherwise
    it is compiled, written atomically with its manifest, and returned.  If the cache
    cannot be written, the library stays in a private temporary folder of this process.

    Raises
    ------
    NoCompilerError
        When the library is not cached and no C compiler is found (:func:`find_compiler`; key ``CC``).
    FormationVerifyError
        When compilation fails.
    """
    key = hashlib.sha256(("".join(text for _, text in sources) + " ".join(flags) + "".join(defines)
                          + (" ".join(("|",) + tuple(libraries)) if libraries else "")).encode()).hexdigest()[:24]
    cache = cache_dir()
    library = cache / f"{stem}_{key}{library_suffix()}"
    if verify_library(library):
        return library, key
    cc = find_compiler()
    if cc is None:
        raise NoCompilerError()
    tmp = Path(tempfile.mkdtemp(prefix="formation-verify-build-"))
    keep = False
    try:
        for name, text in sources:
            (tmp / name).write_text(text)
        built = tmp / library.name
        # relative names, run inside the private folder: nothing of its path ends up in the library
        proc = subprocess.run([cc, *flags, *defines, "-shared", "-fPIC", "-o", built.name,
                               *(name for name, _ in sources), *libraries, "-lm"], capture_output=True, text=True,
                              cwd=tmp)
        if proc.returncode:
            raise FormationVerifyError(f"compiling {stem} failed: {' '.join(proc.stderr.split())[:500]}")
        data = built.read_bytes()
        manifest = {"format": MANIFEST_FORMAT, "library": library.name, "size": len(data),
                    "sha256": hashlib.sha256(data).hexdigest(), "key": key}
        try:
            _write_atomic(library, data, 0o700)
            _write_atomic(_manifest_path(library), (json.dumps(manifest, indent=1) + "\n").encode(), 0o600)
        except OSError:  # read-only cache, or (Windows) the old library is loaded: use the private copy
            keep = True
            atexit.register(shutil.rmtree, tmp, True)
            return built, key
        return library, key
    finally:
        if not keep:
            shutil.rmtree(tmp, ignore_errors=True)


class CompiledFunction:
    """A CasADi Function compiled from its generated C, called on numpy buffers.

    Every input and output is dense and passed as a Fortran-ordered float64 array of
    the Function's shape; no CasADi data types are involved in a call, so no
    conversion cost.  The C code is reentrant: :meth:`__call__` may run in several
    threads at once (ctypes releases the GIL during the call).

    Attributes
    ----------
    function : casadi.Function
        The Function that was compiled.
    library : pathlib.Path
        The shared object.
    external : casadi.Function
        The same library loaded by ``casadi.external`` (for ``map(..., "thread", k)``).
    """

    def __init__(self, function: ca.Function, library: Any):
        self.function, self.library = function, library
        self._np = np
        lib = ctypes.CDLL(str(library))
        name = function.name()
        self._f = getattr(lib, name)
        work = getattr(lib, f"{name}_work")
        ci = ctypes.c_longlong
        sizes = [ci(0) for _ in range(4)]
        work(*[ctypes.byref(s) for s in sizes])
        self._sz = [int(s.value) for s in sizes]
        self._dptr = ctypes.POINTER(ctypes.c_double)
        self._f.argtypes = [ctypes.POINTER(self._dptr), ctypes.POINTER(self._dptr), ctypes.POINTER(ci),
                            self._dptr, ctypes.c_int]
        self._f.restype = ctypes.c_int
        self._ctypes, self._lib = ctypes, lib
        self._shapes_in = [function.size_in(i) for i in range(function.n_in())]
        self._shapes_out = [function.size_out(i) for i in range(function.n_out())]
        self.external = ca.external(name, str(library))

    def __call__(self, *args: Any) -> list[Any]:
        """Evaluate on array-likes of the input shapes; returns a list of output arrays."""
        np, ct = self._np, self._ctypes
        if len(args) != len(self._shapes_in):
            raise TypeError(f"{self.function.name()} takes {len(self._shapes_in)} inputs, got {len(args)}")
        ins = []
        for a, shape in zip(args, self._shapes_in):
            arr = np.asfortranarray(np.asarray(a, dtype=float).reshape(shape, order="F"))
            ins.append(arr)
        outs = [np.zeros(shape, order="F") for shape in self._shapes_out]
        arg = (self._dptr * max(self._sz[0], len(ins)))()
        res = (self._dptr * max(self._sz[1], len(outs)))()
        for k, a in enumerate(ins):
            arg[k] = a.ctypes.data_as(self._dptr)
        for k, o in enumerate(outs):
            res[k] = o.ctypes.data_as(self._dptr)
        iw = (ct.c_longlong * max(self._sz[2], 1))()
        w = np.zeros(max(self._sz[3], 1))
        status = self._f(arg, res, iw, w.ctypes.data_as(self._dptr), 0)
        if status:
            raise FormationVerifyError(f"compiled {self.function.name()} returned status {status}")
        return outs




class EvaluatedFunction:
    """A CasADi Function evaluated by CasADi itself, with the call interface of :class:`CompiledFunction`.

    What :func:`compile_function` returns when no C compiler is found (slower, same numbers up
    to rounding).  ``external`` is the Function itself (``map(..., "thread", k)`` works on it)."""

    def __init__(self, function: ca.Function):
        self.function = self.external = function
        self.library = None

    def __call__(self, *args: Any) -> list[Any]:
        """Evaluate on array-likes of the input shapes; returns a list of (Fortran-ordered) output arrays."""
        if len(args) != self.function.n_in():
            raise TypeError(f"{self.function.name()} takes {self.function.n_in()} inputs, got {len(args)}")
        ins = [ca.DM(np.asarray(a, dtype=float).reshape(self.function.size_in(k), order="F"))
               for k, a in enumerate(args)]
        return [np.asfortranarray(np.array(o, dtype=float).reshape(self.function.size_out(k)))
                for k, o in enumerate(self.function.call(ins))]


_COMPILED: dict[str, CompiledFunction] = {}


def compile_function(function: ca.Function, *, flags: Sequence[str] = ("-O2",)) -> CompiledFunction | EvaluatedFunction:
    """Generate C for ``function`` (CasADi's code generator), compile it with gcc, load it.

    Cached by :func:`shared_library` (and in memory); non-dense outputs are densified first.
    Without a C compiler (and no cached library) the Function is evaluated by CasADi instead
    (:class:`EvaluatedFunction`, one note on stderr: :func:`note_no_compiler`).

    Raises
    ------
    FormationVerifyError
        When compilation fails.
    """
    if not all(function.sparsity_out(i).is_dense() for i in range(function.n_out())):
        ins = [ca.MX.sym(function.name_in(i), function.sparsity_in(i)) for i in range(function.n_in())]
        outs = [ca.densify(o) for o in function.call(ins)]
        function = ca.Function(function.name(), ins, outs, function.name_in(), function.name_out())
    name = function.name()
    source = generate_c(function, f"{name}.c")
    key = hashlib.sha256((source + " ".join(flags)).encode()).hexdigest()[:24]
    if key in _COMPILED:
        return _COMPILED[key]
    try:
        library, _ = shared_library(name, [(f"{name}.c", source)], flags)
    except NoCompilerError:
        note_no_compiler()
        return EvaluatedFunction(function)
    compiled = CompiledFunction(function, library)
    _COMPILED[key] = compiled
    return compiled
