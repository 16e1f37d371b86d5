"""The compiled reconstruction of global states from errors: a C loop along the tree around one generated link.

:func:`~formation_verify.numeric.error_coordinates.formation_from_errors_wide` composes the tree in CasADi:
its generated code regroups the records' (robot-major) errors into per-robot blocks and back, and CasADi's
nested ``mapaccum`` copies every robot's outputs once per level of nesting (3 levels for 1000 robots), so
most of a long chain's reconstruction was copies (measured with perf: the sincos of the poses 20 % of the
samples, the copies and regrouping about 30 %).  Here the composition is a small hand-written loop
(``numeric/c/reconstruct_driver.c``, shipped as package data; it holds no equation) around the generated
inverse map of one robot at ``width`` times
(:func:`~formation_verify.numeric.error_coordinates.wide_reconstruct_link`, the same Function that the
CasADi composition calls, so the numbers are bit-identical): per block of ``width`` times and robot in tree
order it gathers the robot's errors from the records, calls the link with its leader's sent pose and
velocities, and writes the states straight into the output (any stride between times).  Compiled with the
link into one cached library by :func:`~formation_verify.numeric.build.shared_library`; called through
ctypes (the GIL is released, so blocks of times may go in parallel threads).
"""
from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

from formation_verify.errors import FormationVerifyError
from formation_verify.numeric.build import NoCompilerError, c_source, default_flags, generate_c, shared_library
from formation_verify.numeric.compose import _levels, parameter_names, state_names
from formation_verify.numeric.error_coordinates import (error_state_size, wide_reconstruct_link,
                                                        wide_split_reconstruct_links)
from formation_verify.numeric.model_view import NumericModel

__all__ = ["DRIVER_FILE", "ReconstructionKernel", "compile_reconstruction"]

#: The driver's C source, a file of the package (``formation_verify/numeric/c/``).
DRIVER_FILE = "reconstruct_driver.c"
#: Compiler flags and libraries of the vectorized cos and sin (glibc's libmvec through OpenMP's ``declare simd``;
#: no OpenMP runtime); where they fail to build, the scalar ones.
SIMD_TRIG_FLAGS = ("-fopenmp-simd",)
SIMD_TRIG_LIBRARIES = ("-lmvec",)


class ReconstructionKernel:
    """Global states from R0's poses, the reference velocities and the errors, for one tree and model.

    ``kernel(R0, V, E, p, out)``: ``R0`` (3, T), ``V`` (2, T), ``E`` (n_e n, T), each with unit stride along
    its first axis (``R0`` and ``V`` contiguous columns), ``p`` (npar n) the parameters of all ``T`` times;
    ``out`` (n_s n, T), float64, unit stride along its first axis (e.g. rows of a Fortran-ordered array),
    receives the robots' states (robot-major, as the integrators' records)."""

    def __init__(self, library: Path, leaders: tuple[int, ...], ne: int, ns: int, npar: int, width: int):
        self.library, self.n, self.ne, self.ns, self.npar, self.width = library, len(leaders), ne, ns, npar, width
        lib = ctypes.CDLL(str(library))
        f = lib.fv_reconstruct
        I = ctypes.c_longlong
        dp, ip = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(I)
        f.argtypes = [I, ip, ip, I, I, I, I, I, dp, dp, dp, I, dp, dp, I]
        f.restype = ctypes.c_int
        self._lib, self._f, self._dp, self._ip = lib, f, dp, ip
        self._order = np.array([i - 1 for level in _levels(leaders) for i in level], dtype=np.int64)
        self._lead = np.array([l - 1 for l in leaders], dtype=np.int64)

    @staticmethod
    def _columns(a: np.ndarray, rows: int, name: str) -> int:
        """The stride between ``a``'s columns, in doubles (``a``: float64, (rows, T), unit stride along axis 0)."""
        if a.dtype != np.float64 or a.ndim != 2 or a.shape[0] != rows or (rows > 1 and a.strides[0] != 8) \
                or (a.shape[1] > 1 and (a.strides[1] % 8 or a.strides[1] < 8 * rows)):
            raise ValueError(f"{name} must be a float64 ({rows}, T) array with unit stride along axis 0")
        return a.strides[1] // 8 if a.shape[1] > 1 else rows

    def __call__(self, R0: np.ndarray, V: np.ndarray, E: np.ndarray, p: np.ndarray, out: np.ndarray) -> None:
        T = E.shape[1]
        R0, V = np.asfortranarray(R0, float), np.asfortranarray(V, float)
        p = np.ascontiguousarray(p, float).ravel()
        if R0.shape != (3, T) or V.shape != (2, T) or out.shape[1] != T or p.size != self.npar * self.n:
            raise ValueError("R0, V, E and out must have the same number of columns, p npar n entries")
        lde = self._columns(E, self.ne * self.n, "E")
        ldx = self._columns(out, self.ns * self.n, "out")
        if not T:
            return
        dp = self._dp
        status = self._f(self.n, self._order.ctypes.data_as(self._ip), self._lead.ctypes.data_as(self._ip),
                         self.ne, self.ns, self.npar, self.width, T, R0.ctypes.data_as(dp), V.ctypes.data_as(dp),
                         E.ctypes.data_as(dp), lde, p.ctypes.data_as(dp), out.ctypes.data_as(dp), ldx)
        if status:
            raise FormationVerifyError(f"the reconstruction of global states failed (status {status})")


def compile_reconstruction(leaders: tuple[int, ...], model: NumericModel, width: int) -> ReconstructionKernel:
    """Generate the link :func:`~formation_verify.numeric.error_coordinates.wide_reconstruct_link` at ``width``
    times as C, compile it with the driver :data:`DRIVER_FILE` (:func:`~formation_verify.numeric.build.default_flags`),
    load.  Raises :class:`~formation_verify.numeric.build.NoCompilerError` without a C compiler (and no
    cached library).  Not cached in memory (the caller's cache holds the kernel; the library is cached on disk)."""
    ne, ns = error_state_size(model), len(state_names(model))
    sizes = (f"-DFV_NE={ne}", f"-DFV_NS={ns}", f"-DFV_W={width}")
    sources = [("fv_reconstruct_driver.c", c_source(DRIVER_FILE))]
    split = wide_split_reconstruct_links(model, width)
    library = None
    if split is not None:  # the heading's cos and sin of all the times in one vectorized loop (libmvec)
        head, rest = split
        cg = [("fv_reconstruct_head.c", generate_c(head, "fv_reconstruct_head.c")),
              ("fv_reconstruct_gen.c", generate_c(rest, "fv_reconstruct_gen.c"))]
        try:
            library, _ = shared_library("fv_reconstruct", cg + sources, default_flags() + SIMD_TRIG_FLAGS,
                                        (f"-DFV_LINK={rest.name()}", f"-DFV_HEAD={head.name()}", "-DFV_SIMD_TRIG",
                                         *sizes), SIMD_TRIG_LIBRARIES)
        except NoCompilerError:
            raise
        except FormationVerifyError:  # no vector math library here: the same loop with the scalar cos and sin
            library, _ = shared_library("fv_reconstruct", cg + sources, default_flags(),
                                        (f"-DFV_LINK={rest.name()}", f"-DFV_HEAD={head.name()}", *sizes))
    if library is None:
        link = wide_reconstruct_link(model, width)
        library, _ = shared_library("fv_reconstruct", [("fv_reconstruct_gen.c", generate_c(link, "fv_reconstruct_gen.c"))]
                                    + sources, default_flags(), (f"-DFV_LINK={link.name()}", *sizes))
    return ReconstructionKernel(library, leaders, ne, ns, len(parameter_names(model)), width)
