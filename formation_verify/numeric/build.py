"""The one gcc + ctypes build helper of every compiled artefact, with its on-disk cache.

Two kinds of shared library are built here: CasADi-generated C of a Function
(:func:`compile_function`, loaded as a :class:`CompiledFunction`) and the adaptive
integrator, the generated right-hand side linked with the hand-written driver
``numeric/c/adaptive_driver.c`` (:func:`~formation_verify.numeric.adaptive.compile_adaptive`).
Both go through :func:`shared_library`: the library is cached under
``$FORMATION_VERIFY_CACHE`` (default: a ``formation-verify-<uid>`` folder in the temp
dir), keyed by a hash of the sources, the flags and the defines, so unchanged code is
compiled once; a library is written under a private name and renamed into place.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from importlib import resources
from pathlib import Path
from typing import Any, Sequence

import casadi as ca
import numpy as np

from formation_verify.errors import FormationVerifyError

__all__ = ["cache_dir", "default_flags", "c_source", "generate_c", "shared_library", "CompiledFunction",
           "compile_function"]

#: Options of CasADi's C code generator for every compiled artefact.
_CODEGEN_OPTIONS = {"casadi_real": "double", "casadi_int": "long long int"}


def cache_dir() -> Path:
    """The folder of cached shared libraries (created if missing)."""
    root = os.environ.get("FORMATION_VERIFY_CACHE")
    path = Path(root) if root else Path(tempfile.gettempdir()) / f"formation-verify-{os.getuid()}"
    path.mkdir(parents=True, exist_ok=True)
    return path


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
                   defines: Sequence[str] = ()) -> tuple[Path, str]:
    """Compile C ``sources`` (``(file name, text)`` pairs) into one cached shared library.

    Returns ``(path, key)``: ``key`` hashes the texts, the flags and the defines; the
    library is ``<cache>/<stem>_<key>.so`` and is compiled only when missing.

    Raises
    ------
    FormationVerifyError
        When no C compiler is found (set ``CC``) or compilation fails.
    """
    key = hashlib.sha256(("".join(text for _, text in sources) + " ".join(flags) + "".join(defines))
                         .encode()).hexdigest()[:24]
    cache = cache_dir()
    library = cache / f"{stem}_{key}.so"
    if library.exists():
        return library, key
    cc = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        raise FormationVerifyError("no C compiler (gcc/cc) found; set CC")
    with tempfile.TemporaryDirectory() as tmp:
        files = []
        for name, text in sources:
            Path(tmp, name).write_text(text)
            files.append(str(Path(tmp, name)))
        partial = cache / f".{stem}_{key}.{os.getpid()}.so"
        proc = subprocess.run([cc, *flags, *defines, "-shared", "-fPIC", "-o", str(partial), *files, "-lm"],
                              capture_output=True, text=True)
        if proc.returncode:
            raise FormationVerifyError(f"compiling {stem} failed: {proc.stderr.strip()[:500]}")
        os.replace(partial, library)
    return library, key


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




_COMPILED: dict[str, CompiledFunction] = {}


def compile_function(function: ca.Function, *, flags: Sequence[str] = ("-O2",)) -> CompiledFunction:
    """Generate C for ``function`` (CasADi's code generator), compile it with gcc, load it.

    Cached by :func:`shared_library` (and in memory); non-dense outputs are densified first.

    Raises
    ------
    FormationVerifyError
        When no C compiler is found or compilation fails.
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
    library, _ = shared_library(name, [(f"{name}.c", source)], flags)
    compiled = CompiledFunction(function, library)
    _COMPILED[key] = compiled
    return compiled
