"""Adaptive integration: DOP853 with error control and dense output, driven by a small C loop.

CasADi cannot express a data-dependent loop, so the pieces are split:

* the right-hand side is the generated closed loop
  :func:`~formation_verify.numeric.formation_rhs`, generated as C by CasADi (the only
  place where the equations are);
* the integrator numerics (``numeric/c/adaptive_driver.c``, shipped as package data) are
  hand-written C and contain no
  equation of the paper: the Runge-Kutta stage combinations with DOP853's coefficients
  (passed in as data, read from SciPy's table ``dop853_coefficients`` by
  :func:`~formation_verify.numeric.runge_kutta.method_coefficients`), DOP853's error norm (as
  :func:`~formation_verify.numeric.runge_kutta.embedded_runge_kutta_step` and SciPy's ``DOP853``), its
  7th-order dense output, and the standard controller of Hairer, Norsett & Wanner
  (*Solving ODEs I*, II.4) as SciPy's ``DOP853`` implements it: accept when ``err <= 1``;
  next step ``h * min(10, max(0.2, 0.9 err^(-1/8)))`` (no growth right after a
  rejection); non-finite error = rejection with factor 0.2.

Both are compiled with gcc into one shared library by the one build helper
(:func:`~formation_verify.numeric.build.shared_library`, cached on disk) and called through ctypes (the
GIL is released during the call, so several runs may go in parallel threads).

The run is split into *segments* whose ends are the output times, the schedule
switches and the disturbance sample times.  *Events* - segment ends where the
parameters or the disturbance change, and the end of the run - are hit exactly (the
last step before one is shortened) and the integrator restarts there (the first stage
is re-evaluated), so no step crosses a jump.  Output times that are not events are
not stepped to: the steps run across them and the state there is DOP853's dense
output (3 extra stages per step that contains an output time; SciPy's interpolant).
"""
from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Sequence

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp

from formation_verify.defaults import EXPAND_UP_TO, MAX_ADAPTIVE_STEPS
from formation_verify.errors import FormationVerifyError
from formation_verify.expr import parse_expression
from formation_verify.numeric.build import (NoCompilerError, c_source, default_flags, generate_c, note_no_compiler,
                                            shared_library)
from formation_verify.numeric.compose import ModelLike, formation_rhs
from formation_verify.numeric.model_view import NumericModel, numeric_model
from formation_verify.numeric.runge_kutta import method_coefficients

__all__ = ["DRIVER_FILE", "AdaptiveKernel", "ScipyKernel", "compile_adaptive", "adaptive_kernel", "closed_loop_kernel",
           "STATUS", "STATS_NAMES"]

#: The driver's C source, a file of the package (``formation_verify/numeric/c/``).
DRIVER_FILE = "adaptive_driver.c"

#: Return codes of the driver.
STATUS = {0: "ok", 1: "evaluation failed", 2: "step size underflow (the problem is too stiff or diverges)",
          3: "too many steps", 4: "out of memory"}

#: Number of doubles the driver writes into ``stats``.
N_STATS = 8
STATS_NAMES = ("accepted_steps", "rejected_steps", "rhs_evaluations", "min_step", "max_step_taken",
               "last_step", "segments", "interpolated_outputs")


@dataclass
class AdaptiveKernel:
    """The compiled adaptive integrator of one closed loop (see :func:`compile_adaptive`).

    ``coefficients`` is the method's table as the driver reads it (``stages``, ``extra``
    stages and ``dense_rows`` of the interpolant); ``dense`` selects dense output."""

    library: Path
    nx: int
    npar: int
    nd: int
    stages: int = 12
    extra: int = 3
    dense_rows: int = 4
    coefficients: np.ndarray | None = None
    dense: bool = True

    def __post_init__(self) -> None:
        lib = ctypes.CDLL(str(self.library))
        f = lib.fv_adaptive
        I, D = ctypes.c_longlong, ctypes.c_double
        dp, ip = ctypes.POINTER(D), ctypes.POINTER(I)
        f.argtypes = [I, I, I, D, dp, I, dp, ip, ip, ip, dp, dp, D, D, dp, D, I, dp, dp, I, I, I, dp, ctypes.c_int, I]
        f.restype = ctypes.c_int
        self._lib, self._f = lib, f
        self.coefficients = np.ascontiguousarray(self.coefficients, float)

    def run(self, t0: float, x0: np.ndarray, seg_end: np.ndarray, seg_p: np.ndarray, seg_d: np.ndarray,
            seg_rec: np.ndarray, P: np.ndarray, D: np.ndarray, *, rtol: float, atol: float, h0: float,
            hmax: float, max_steps: int = MAX_ADAPTIVE_STEPS, dense: bool | None = None, out: np.ndarray | None = None
            ) -> tuple[np.ndarray, float, dict[str, float]]:
        """Integrate from ``(t0, x0)`` over the segments; returns (records (nx, R), next step, stats).

        ``P`` (npar, k) and ``D`` (nd, m) hold the parameter and disturbance columns that
        ``seg_p`` and ``seg_d`` index.  ``dense`` (default: the kernel's) interpolates at
        segment ends that are not events; ``False`` steps to every segment end.  ``out``
        (optional, float64, shape (nx, R), unit stride along its first axis, e.g. rows 1: of a
        Fortran-ordered ``[t; x]`` array) receives the records in place and is returned.  Raises
        FormationVerifyError on a driver failure.
        """
        dp = ctypes.POINTER(ctypes.c_double)
        ip = ctypes.POINTER(ctypes.c_longlong)
        x0 = np.ascontiguousarray(x0, float)
        seg_end = np.ascontiguousarray(seg_end, float)
        seg_p, seg_d, seg_rec = (np.ascontiguousarray(a, np.int64) for a in (seg_p, seg_d, seg_rec))
        P = np.asfortranarray(P, float)
        D = np.asfortranarray(D, float) if D.size else np.zeros((max(self.nd, 1), 1), order="F")
        R = int(np.count_nonzero(seg_rec))
        if out is None:
            X, ldx = np.zeros((R, self.nx)), self.nx
        else:
            if out.dtype != np.float64 or out.shape != (self.nx, R) or (R and out.strides[0] != 8) \
                    or (R > 1 and out.strides[1] < 8 * self.nx):
                raise ValueError(f"out must be a float64 ({self.nx}, {R}) array with unit stride along axis 0")
            X, ldx = out, (out.strides[1] // 8 if R > 1 else self.nx)
        h = ctypes.c_double(h0)
        stats = np.zeros(N_STATS)
        coef = self.coefficients
        status = self._f(self.nx, self.npar, self.nd, float(t0), x0.ctypes.data_as(dp), len(seg_end),
                         seg_end.ctypes.data_as(dp), seg_p.ctypes.data_as(ip), seg_d.ctypes.data_as(ip),
                         seg_rec.ctypes.data_as(ip), P.ctypes.data_as(dp), D.ctypes.data_as(dp),
                         float(rtol), float(atol), ctypes.byref(h), float(hmax), int(max_steps),
                         X.ctypes.data_as(dp), stats.ctypes.data_as(dp), self.stages, self.extra,
                         self.dense_rows, coef.ctypes.data_as(dp), int(self.dense if dense is None else dense), ldx)
        if status:
            raise FormationVerifyError(f"adaptive integration failed: {STATUS.get(status, status)}")
        return (X.T if out is None else out), h.value, dict(zip(STATS_NAMES, map(float, stats)))


class ScipyKernel:
    """:class:`AdaptiveKernel` without a C compiler: scipy's ``DOP853`` on CasADi's own evaluation of the rhs.

    Same method (DOP853 with its embedded error estimate and 7th-order dense output), same
    tolerances, largest step and events (a restart at every change of the parameters or the
    disturbance and at the end; other output times from the dense output); scipy's step-size
    controller instead of the C driver's (the same Hairer-Norsett-Wanner controller in scipy's
    implementation), so results agree to the tolerances, not bit for bit.  ``rejected_steps``
    is -1 here, "not counted" (scipy does not count them); a trajectory's ``integrator`` record then
    has no ``rejected_steps`` but ``rejected_steps_counted = False``."""

    def __init__(self, rhs: ca.Function):
        self.rhs = rhs
        self.nx, self.npar, self.nd = rhs.numel_in(1), rhs.numel_in(2), rhs.numel_in(3)
        self.dense = True

    def run(self, t0: float, x0: np.ndarray, seg_end: np.ndarray, seg_p: np.ndarray, seg_d: np.ndarray,
            seg_rec: np.ndarray, P: np.ndarray, D: np.ndarray, *, rtol: float, atol: float, h0: float,
            hmax: float, max_steps: int = MAX_ADAPTIVE_STEPS, dense: bool | None = None, out: np.ndarray | None = None
            ) -> tuple[np.ndarray, float, dict[str, float]]:
        """As :meth:`AdaptiveKernel.run`."""
        seg_end = np.asarray(seg_end, float)
        seg_p, seg_d, seg_rec = (np.asarray(a, np.int64) for a in (seg_p, seg_d, seg_rec))
        S = len(seg_end)
        event = np.ones(S, dtype=bool)
        event[:-1] = (seg_p[1:] != seg_p[:-1]) | (seg_d[1:] != seg_d[:-1])
        R = int(np.count_nonzero(seg_rec))
        X = np.zeros((self.nx, R)) if out is None else out
        t, x, col, h = float(t0), np.asarray(x0, float).copy(), 0, float(h0)
        stats = dict.fromkeys(STATS_NAMES, 0.0)
        stats["min_step"], stats["rejected_steps"] = math.inf, -1.0
        s = 0
        for e in np.flatnonzero(event):
            p = np.asarray(P[:, seg_p[s]], float)
            d = np.asarray(D[:, seg_d[s]], float) if self.nd else np.zeros(0)
            tend = float(seg_end[e])
            rec_t = seg_end[s:e + 1][seg_rec[s:e + 1] != 0]
            if tend > t:
                f = self.rhs
                sol = solve_ivp(lambda tt, xx: np.asarray(f(tt, xx, p, d)[0] if f.n_out() > 1 else f(tt, xx, p, d),
                                                          float).ravel(),
                                (t, tend), x, method="DOP853", rtol=rtol, atol=atol, max_step=hmax,
                                first_step=min(h, hmax, tend - t), dense_output=True)
                if not sol.success or not np.all(np.isfinite(sol.y[:, -1])):
                    raise FormationVerifyError(f"adaptive integration failed: {sol.message}")
                steps = np.diff(sol.sol.ts)
                stats["accepted_steps"] += len(steps)
                stats["rhs_evaluations"] += sol.nfev
                stats["min_step"] = min(stats["min_step"], float(steps.min()))
                stats["max_step_taken"] = max(stats["max_step_taken"], float(steps.max()))
                stats["last_step"] = h = float(steps[-1])
                if len(rec_t):
                    X[:, col:col + len(rec_t)] = sol.sol(rec_t)
                    X[:, col + len(rec_t) - 1] = sol.y[:, -1] if rec_t[-1] == tend else X[:, col + len(rec_t) - 1]
                    stats["interpolated_outputs"] += len(rec_t) - int(rec_t[-1] == tend)
                x, t = sol.y[:, -1].copy(), tend
            elif len(rec_t):
                X[:, col:col + len(rec_t)] = x[:, None]
            col += len(rec_t)
            stats["segments"] += e + 1 - s
            s = e + 1
        return X, h, stats


def adaptive_kernel(rhs: ca.Function, method: str = "dop853-adaptive") -> "AdaptiveKernel | ScipyKernel":
    """:func:`compile_adaptive` of ``rhs``, or without a C compiler (and no cached library) a
    :class:`ScipyKernel` on CasADi's evaluation of ``rhs`` (one note on stderr)."""
    try:
        return compile_adaptive(rhs, method=method)
    except NoCompilerError:
        note_no_compiler()
        return ScipyKernel(rhs)


_LOADED: dict[str, AdaptiveKernel] = {}


def compile_adaptive(rhs: ca.Function, *, method: str = "dop853-adaptive", tableau: Any = None,
                     error_weights: Any = None, dense_coefficients: Any = None, dense: bool = True,
                     flags: Sequence[str] | None = None) -> AdaptiveKernel:
    """Generate ``rhs`` as C, compile it with the driver :data:`DRIVER_FILE`, load.

    ``rhs`` is ``(t, x, p, d) -> (xdot, ...)`` (only ``xdot`` is used); ``tableau``,
    ``error_weights`` and ``dense_coefficients`` override the method's coefficients
    (tests; they are data of the driver, not part of the library); ``dense = False``
    steps to every output time instead of interpolating.  The library is cached on disk by
    a hash of the sources and flags and loaded only after its SHA-256 matched the one recorded
    when it was compiled (:func:`~formation_verify.numeric.build.shared_library`).
    """
    flags = tuple(flags) if flags is not None else default_flags()
    ns, ne, nf, coef = method_coefficients(method, tableau=tableau, error_weights=error_weights,
                                           dense_coefficients=dense_coefficients)
    sym = ca.SX if rhs.is_a("SXFunction") else ca.MX
    if rhs.n_out() == 1 and rhs.sparsity_out(0).is_dense() and rhs.name().isidentifier():
        first = rhs  # called directly (no wrapper, no copy of the output)
    else:
        ins = [sym.sym(rhs.name_in(i), rhs.sparsity_in(i)) for i in range(4)]
        first = ca.Function("fv_arhs", ins, [ca.densify(rhs.call(ins)[0])])
    dims = (rhs.numel_in(1), rhs.numel_in(2), rhs.numel_in(3))
    gen = generate_c(first, "fv_adaptive_gen.c")
    library, key = shared_library("fv_adaptive", [("fv_adaptive_gen.c", gen), ("fv_driver.c", c_source(DRIVER_FILE))],
                                  flags, (f"-DFV_RHS={first.name()}",))
    if key in _LOADED:
        base = _LOADED[key]
        return AdaptiveKernel(base.library, *dims, ns, ne, nf, coef, dense)
    kernel = AdaptiveKernel(library, *dims, ns, ne, nf, coef, dense)
    _LOADED[key] = kernel
    return kernel


def closed_loop_kernel(leaders: tuple[int, ...], model: ModelLike, v0: str, w0: str, method: str,
                       expand_up_to: int = EXPAND_UP_TO, flags: tuple[str, ...] | None = None) -> AdaptiveKernel:
    """:func:`compile_adaptive` of the scenario's closed loop (:func:`~formation_verify.numeric.compose.formation_rhs`
    with the disturbance input); expanded to one SX graph up to ``expand_up_to`` robots.  Cached per model
    declaration, tree, reference and method."""
    return _closed_loop_kernel(tuple(leaders), numeric_model(model), v0, w0, method, expand_up_to,
                               None if flags is None else tuple(flags))


@lru_cache(maxsize=32)
def _closed_loop_kernel(leaders: tuple[int, ...], model: NumericModel, v0: str, w0: str, method: str,
                        expand_up_to: int, flags: tuple[str, ...] | None) -> AdaptiveKernel:
    v0e, w0e = parse_expression(v0, key="reference.v0"), parse_expression(w0, key="reference.w0")
    rhs = formation_rhs(leaders, model, v0=v0e, w0=w0e, disturbance=True, controls=False)
    if len(leaders) <= expand_up_to:
        rhs = rhs.expand()
    if flags is None:
        return adaptive_kernel(rhs, method)
    return compile_adaptive(rhs, method=method, flags=flags)
