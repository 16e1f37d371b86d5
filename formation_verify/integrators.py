"""Adaptive integration: a compiled DOP853 step with error control, driven by a small C loop.

CasADi cannot express a data-dependent loop, so the pieces are split:

* the step and its error estimate are a CasADi Function,
  :func:`~formation_verify.numeric.embedded_runge_kutta_step` of the generated closed
  loop :func:`~formation_verify.numeric.formation_rhs`, generated as C by CasADi;
* the step-size controller below (:data:`DRIVER_SOURCE`) is hand-written C.  It
  contains no equation of the paper, only the standard controller of Hairer, Norsett
  & Wanner (*Solving ODEs I*, II.4) as SciPy's ``DOP853`` implements it: accept when
  ``err <= 1``; next step ``h * min(10, max(0.2, 0.9 err^(-1/8)))`` (no growth right
  after a rejection); non-finite error = rejection with factor 0.2.

Both are compiled with gcc into one shared library (cached on disk like
:func:`~formation_verify.numeric.compile_function`) and called through ctypes (the
GIL is released during the call, so several runs may go in parallel threads).

The run is split into *segments* whose ends are the output times, the schedule
switches and the disturbance sample times.  Every segment end is hit exactly (the
last step of a segment is shortened); where the parameters or the disturbance change
the integrator restarts (the first stage is re-evaluated), so no step crosses a jump.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Sequence

import casadi as ca
import numpy as np

from formation_verify import numeric as N
from formation_verify.errors import FormationVerifyError

__all__ = ["DRIVER_SOURCE", "AdaptiveKernel", "compile_adaptive", "STATUS"]

#: Return codes of the driver.
STATUS = {0: "ok", 1: "evaluation failed", 2: "step size underflow (the problem is too stiff or diverges)",
          3: "too many steps", 4: "out of memory"}

#: Number of doubles the driver writes into ``stats``.
N_STATS = 7
STATS_NAMES = ("accepted_steps", "rejected_steps", "rhs_evaluations", "min_step", "max_step_taken",
               "last_step", "segments")

DRIVER_SOURCE = r"""
/* Adaptive step-size driver around CasADi-generated step/first-stage functions (numerics only). */
#include <math.h>
#include <stdlib.h>
#include <string.h>

typedef long long int fv_int;
int fv_astep(const double** arg, double** res, fv_int* iw, double* w, int mem);
int fv_astep_work(fv_int* sz_arg, fv_int* sz_res, fv_int* sz_iw, fv_int* sz_w);
int fv_arhs(const double** arg, double** res, fv_int* iw, double* w, int mem);
int fv_arhs_work(fv_int* sz_arg, fv_int* sz_res, fv_int* sz_iw, fv_int* sz_w);

/*
 * Integrate x' = f(t, x, p, d) over consecutive segments (t0, seg_end[0]], (seg_end[0], seg_end[1]], ...
 * with parameters P[:, seg_p[s]] and disturbance D[:, seg_d[s]] held on segment s.  The state at
 * the end of every segment with seg_rec[s] != 0 is written to Xrec (nx doubles each, in order).
 * h: in: first trial step, out: the proposed next step.  stats: see STATS_NAMES.
 */
int fv_adaptive(fv_int nx, fv_int np, fv_int nd, double t0, const double* x0,
                fv_int nseg, const double* seg_end, const fv_int* seg_p, const fv_int* seg_d,
                const fv_int* seg_rec, const double* P, const double* D,
                double rtol, double atol, double* h_io, double hmax, fv_int max_steps,
                double* Xrec, double* stats) {
  fv_int a1, r1, i1, w1, a2, r2, i2, w2;
  fv_astep_work(&a1, &r1, &i1, &w1);
  fv_arhs_work(&a2, &r2, &i2, &w2);
  fv_int na = (a1 > a2 ? a1 : a2) + 8, nr = (r1 > r2 ? r1 : r2) + 8;
  fv_int ni = (i1 > i2 ? i1 : i2) + 1, nw = (w1 > w2 ? w1 : w2) + 1;
  const double** arg = (const double**) malloc(sizeof(double*) * na);
  double** res = (double**) malloc(sizeof(double*) * nr);
  fv_int* iw = (fv_int*) malloc(sizeof(fv_int) * ni);
  double* w = (double*) malloc(sizeof(double) * nw);
  double* z = (double*) malloc(sizeof(double) * (nx + 1));
  double* zn = (double*) malloc(sizeof(double) * (nx + 1));
  double* k0 = (double*) malloc(sizeof(double) * nx);
  double* kn = (double*) malloc(sizeof(double) * nx);
  int status = 0;
  if (!arg || !res || !iw || !w || !z || !zn || !k0 || !kn) { status = 4; goto done; }
  double tol[2] = {rtol, atol};
  double h = *h_io, err = 0, hmin_taken = INFINITY, hmax_taken = 0;
  fv_int accepted = 0, rejected = 0, nfev = 0, rec = 0;
  z[0] = t0;
  memcpy(z + 1, x0, sizeof(double) * nx);
  int need_k = 1;
  for (fv_int s = 0; s < nseg; ++s) {
    const double* p = P + seg_p[s] * np;
    const double* d = D + seg_d[s] * nd;
    if (s > 0 && (seg_p[s] != seg_p[s - 1] || seg_d[s] != seg_d[s - 1])) need_k = 1;
    if (need_k) {  /* (re)start: first stage at the segment start */
      arg[0] = z; arg[1] = z + 1; arg[2] = p; arg[3] = d;
      res[0] = k0; res[1] = 0;
      if (fv_arhs(arg, res, iw, w, 0)) { status = 1; goto done; }
      ++nfev;
      need_k = 0;
    }
    double tend = seg_end[s];
    int was_rejected = 0;
    while (z[0] < tend) {
      double hh = h < hmax ? h : hmax;
      int last = 0;
      if (z[0] + hh >= tend) { hh = tend - z[0]; last = 1; }
      arg[0] = z; arg[1] = p; arg[2] = d; arg[3] = &hh; arg[4] = k0; arg[5] = tol;
      res[0] = zn; res[1] = kn; res[2] = &err;
      if (fv_astep(arg, res, iw, w, 0)) { status = 1; goto done; }
      nfev += 12;
      if (err <= 1.0) {  /* accept (a NaN error fails this test) */
        double factor = err == 0.0 ? 10.0 : 0.9 * pow(err, -1.0 / 8.0);
        if (factor > 10.0) factor = 10.0;
        if (was_rejected && factor > 1.0) factor = 1.0;
        memcpy(z + 1, zn + 1, sizeof(double) * nx);
        z[0] = last ? tend : zn[0];
        double* tmp = k0; k0 = kn; kn = tmp;
        if (hh < hmin_taken && !last) hmin_taken = hh;
        if (hh > hmax_taken) hmax_taken = hh;
        /* a step shortened to hit the segment end does not shrink the proposal */
        h = last ? (hh * factor > h ? hh * factor : h) : hh * factor;
        ++accepted;
        was_rejected = 0;
      } else {
        double factor = err > 0.0 ? 0.9 * pow(err, -1.0 / 8.0) : 0.2;  /* err NaN -> 0.2 */
        if (!(factor > 0.2)) factor = 0.2;
        h = hh * factor;
        ++rejected;
        was_rejected = 1;
      }
      if (!(h > 1e-14 * (fabs(z[0]) > 1.0 ? fabs(z[0]) : 1.0))) { status = 2; goto done; }
      if (accepted + rejected > max_steps) { status = 3; goto done; }
    }
    if (seg_rec[s]) memcpy(Xrec + (rec++) * nx, z + 1, sizeof(double) * nx);
  }
done:
  if (status != 4) {
    *h_io = h;
    stats[0] = (double) accepted; stats[1] = (double) rejected; stats[2] = (double) nfev;
    stats[3] = hmin_taken; stats[4] = hmax_taken; stats[5] = h; stats[6] = (double) nseg;
  }
  free(arg); free(res); free(iw); free(w); free(z); free(zn); free(k0); free(kn);
  return status;
}
"""


@dataclass
class AdaptiveKernel:
    """The compiled adaptive integrator of one closed loop (see :func:`compile_adaptive`)."""

    library: Path
    nx: int
    npar: int
    nd: int

    def __post_init__(self) -> None:
        lib = ctypes.CDLL(str(self.library))
        f = lib.fv_adaptive
        I, D = ctypes.c_longlong, ctypes.c_double
        dp, ip = ctypes.POINTER(D), ctypes.POINTER(I)
        f.argtypes = [I, I, I, D, dp, I, dp, ip, ip, ip, dp, dp, D, D, dp, D, I, dp, dp]
        f.restype = ctypes.c_int
        self._lib, self._f = lib, f

    def run(self, t0: float, x0: np.ndarray, seg_end: np.ndarray, seg_p: np.ndarray, seg_d: np.ndarray,
            seg_rec: np.ndarray, P: np.ndarray, D: np.ndarray, *, rtol: float, atol: float, h0: float,
            hmax: float, max_steps: int = 10_000_000) -> tuple[np.ndarray, float, dict[str, float]]:
        """Integrate from ``(t0, x0)`` over the segments; returns (records (nx, R), next step, stats).

        ``P`` (npar, k) and ``D`` (nd, m) hold the parameter and disturbance columns that
        ``seg_p`` and ``seg_d`` index.  Raises FormationVerifyError on a driver failure.
        """
        dp = ctypes.POINTER(ctypes.c_double)
        ip = ctypes.POINTER(ctypes.c_longlong)
        x0 = np.ascontiguousarray(x0, float)
        seg_end = np.ascontiguousarray(seg_end, float)
        seg_p, seg_d, seg_rec = (np.ascontiguousarray(a, np.int64) for a in (seg_p, seg_d, seg_rec))
        P = np.asfortranarray(P, float)
        D = np.asfortranarray(D, float) if D.size else np.zeros((max(self.nd, 1), 1), order="F")
        R = int(np.count_nonzero(seg_rec))
        X = np.zeros((R, self.nx))
        h = ctypes.c_double(h0)
        stats = np.zeros(N_STATS)
        status = self._f(self.nx, self.npar, self.nd, float(t0), x0.ctypes.data_as(dp), len(seg_end),
                         seg_end.ctypes.data_as(dp), seg_p.ctypes.data_as(ip), seg_d.ctypes.data_as(ip),
                         seg_rec.ctypes.data_as(ip), P.ctypes.data_as(dp), D.ctypes.data_as(dp),
                         float(rtol), float(atol), ctypes.byref(h), float(hmax), int(max_steps),
                         X.ctypes.data_as(dp), stats.ctypes.data_as(dp))
        if status:
            raise FormationVerifyError(f"adaptive integration failed: {STATUS.get(status, status)}")
        return X.T, h.value, dict(zip(STATS_NAMES, map(float, stats)))


def _cache_dir() -> Path:
    root = os.environ.get("FORMATION_VERIFY_CACHE")
    path = Path(root) if root else Path(tempfile.gettempdir()) / f"formation-verify-{os.getuid()}"
    path.mkdir(parents=True, exist_ok=True)
    return path


_LOADED: dict[str, AdaptiveKernel] = {}


def default_flags() -> tuple[str, ...]:
    """gcc flags: ``-O3``, plus AVX2/FMA when this CPU has them (part of the cache key)."""
    try:
        cpu = Path("/proc/cpuinfo").read_text().split()
    except OSError:
        cpu = []
    return ("-O3", "-mavx2", "-mfma") if "avx2" in cpu and "fma" in cpu else ("-O3",)


def compile_adaptive(rhs: ca.Function, *, method: str = "dop853-adaptive", tableau: Any = None,
                     error_weights: Any = None, flags: Sequence[str] | None = None) -> AdaptiveKernel:
    """Generate the step (:func:`~formation_verify.numeric.embedded_runge_kutta_step`) and the
    first-stage evaluation of ``rhs`` as C, compile them with :data:`DRIVER_SOURCE`, load.

    ``rhs`` is ``(t, x, p, d) -> (xdot, ...)``; ``tableau`` and ``error_weights`` override
    the method's coefficients (tests).  Cached on disk by a hash of the sources and flags.
    """
    flags = tuple(flags) if flags is not None else default_flags()
    step = N.embedded_runge_kutta_step(rhs, method, tableau=tableau, error_weights=error_weights)
    step = ca.Function("fv_astep", step.mx_in() if step.is_a("MXFunction") else step.sx_in(),
                       step.call(step.mx_in() if step.is_a("MXFunction") else step.sx_in()))
    sym = ca.SX if rhs.is_a("SXFunction") else ca.MX
    ins = [sym.sym(rhs.name_in(i), rhs.sparsity_in(i)) for i in range(4)]
    first = ca.Function("fv_arhs", ins, [ca.densify(rhs.call(ins)[0])])
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator("fv_adaptive_gen.c", {"casadi_real": "double", "casadi_int": "long long int"})
        cg.add(step)
        cg.add(first)
        cg.generate(tmp + os.sep)
        gen = Path(tmp, "fv_adaptive_gen.c").read_text()
        key = hashlib.sha256((gen + DRIVER_SOURCE + " ".join(flags)).encode()).hexdigest()[:24]
        if key in _LOADED:
            return _LOADED[key]
        cache = _cache_dir()
        library = cache / f"fv_adaptive_{key}.so"
        if not library.exists():
            cc = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
            if cc is None:
                raise FormationVerifyError("no C compiler (gcc/cc) found; set CC")
            Path(tmp, "fv_driver.c").write_text(DRIVER_SOURCE)
            partial = cache / f".fv_adaptive_{key}.{os.getpid()}.so"
            proc = subprocess.run([cc, *flags, "-shared", "-fPIC", "-o", str(partial), str(Path(tmp, "fv_adaptive_gen.c")),
                                   str(Path(tmp, "fv_driver.c")), "-lm"], capture_output=True, text=True)
            if proc.returncode:
                raise FormationVerifyError(f"compiling the adaptive integrator failed: {proc.stderr.strip()[:500]}")
            os.replace(partial, library)
    kernel = AdaptiveKernel(library, rhs.numel_in(1), rhs.numel_in(2), rhs.numel_in(3))
    _LOADED[key] = kernel
    return kernel


@lru_cache(maxsize=32)
def closed_loop_kernel(leaders: tuple[int, ...], model: str, v0: str, w0: str, method: str,
                       expand_up_to: int = 30, flags: tuple[str, ...] | None = None) -> AdaptiveKernel:
    """:func:`compile_adaptive` of the scenario's closed loop (:func:`~formation_verify.numeric.formation_rhs`
    with the disturbance input); expanded to one SX graph up to ``expand_up_to`` robots."""
    from formation_verify.expr import parse_expression
    v0e, w0e = parse_expression(v0, key="reference.v0"), parse_expression(w0, key="reference.w0")
    rhs = N.formation_rhs(leaders, model, v0=v0e, w0=w0e, disturbance=True)
    if len(leaders) <= expand_up_to:
        rhs = rhs.expand()
    return compile_adaptive(rhs, method=method, **({} if flags is None else {"flags": flags}))
