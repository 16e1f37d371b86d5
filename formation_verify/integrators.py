"""Adaptive integration: DOP853 with error control and dense output, driven by a small C loop.

CasADi cannot express a data-dependent loop, so the pieces are split:

* the right-hand side is the generated closed loop
  :func:`~formation_verify.numeric.formation_rhs`, generated as C by CasADi (the only
  place where the equations are);
* the integrator numerics (:data:`DRIVER_SOURCE`) are hand-written C and contain no
  equation of the paper: the Runge-Kutta stage combinations with DOP853's coefficients
  (passed in as data, read from SciPy's table ``dop853_coefficients`` by
  :func:`~formation_verify.numeric.butcher_tableau`,
  :func:`~formation_verify.numeric.dop853_error_weights` and
  :func:`~formation_verify.numeric.dop853_dense_coefficients`), DOP853's error norm (as
  :func:`~formation_verify.numeric.embedded_runge_kutta_step` and SciPy's ``DOP853``), its
  7th-order dense output, and the standard controller of Hairer, Norsett & Wanner
  (*Solving ODEs I*, II.4) as SciPy's ``DOP853`` implements it: accept when ``err <= 1``;
  next step ``h * min(10, max(0.2, 0.9 err^(-1/8)))`` (no growth right after a
  rejection); non-finite error = rejection with factor 0.2.

Both are compiled with gcc into one shared library (cached on disk like
:func:`~formation_verify.numeric.compile_function`) and called through ctypes (the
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

__all__ = ["DRIVER_SOURCE", "AdaptiveKernel", "compile_adaptive", "method_coefficients", "STATUS"]

#: Return codes of the driver.
STATUS = {0: "ok", 1: "evaluation failed", 2: "step size underflow (the problem is too stiff or diverges)",
          3: "too many steps", 4: "out of memory"}

#: Number of doubles the driver writes into ``stats``.
N_STATS = 8
STATS_NAMES = ("accepted_steps", "rejected_steps", "rhs_evaluations", "min_step", "max_step_taken",
               "last_step", "segments", "interpolated_outputs")

DRIVER_SOURCE = r"""
/* Adaptive DOP853 driver around a CasADi-generated right-hand side (integrator numerics only). */
#include <math.h>
#include <stdlib.h>
#include <string.h>

typedef long long int fv_int;
/* the right-hand side: CasADi's generated function FV_RHS (its name, set with -DFV_RHS=...) */
#ifndef FV_RHS
#define FV_RHS fv_arhs
#endif
#define FV_CAT2(a, b) a##b
#define FV_CAT(a, b) FV_CAT2(a, b)
#define FV_RHS_WORK FV_CAT(FV_RHS, _work)
int FV_RHS(const double** arg, double** res, fv_int* iw, double* w, int mem);
int FV_RHS_WORK(fv_int* sz_arg, fv_int* sz_res, fv_int* sz_iw, fv_int* sz_w);

typedef struct {
  const double **arg; double **res; fv_int *iw; double *w;
} fv_mem;

static int fv_f(fv_mem* m, double t, const double* x, const double* p, const double* d, double* out) {
  m->arg[0] = &t; m->arg[1] = x; m->arg[2] = p; m->arg[3] = d;
  m->res[0] = out;
  return FV_RHS(m->arg, m->res, m->iw, m->w, 0);
}

#define FV_TILE 512
#define FV_MAXK 64
typedef double fv_v4 __attribute__((vector_size(32)));
static inline fv_v4 fv_load(const double* p) { fv_v4 v; memcpy(&v, p, sizeof v); return v; }
static inline void fv_store(double* p, fv_v4 v) { memcpy(p, &v, sizeof v); }

/* Stage combinations: out_r = sum_j (h a_r[j]) K[j] (j < nj, zero weights skipped, summed in order
 * j = 0, 1, ...; a_r = a + r lda, out_r = out + r ldo) for r < nr; row 0 gets base added
 * (base + sum) when base != NULL.  Tile by tile (a tile of every K row stays in L1), 8 entries at
 * a time accumulated in registers. */
static void fv_combine(fv_int nx, fv_int nr, const double* base, double h, const double* a, fv_int lda,
                       fv_int nj, const double* K, double* out, fv_int ldo) {
  const double* kp[FV_MAXK];
  double cf[FV_MAXK];
  for (fv_int i0 = 0; i0 < nx; i0 += FV_TILE) {
    const fv_int i1 = nx - i0 < FV_TILE ? nx : i0 + FV_TILE;
    for (fv_int r = 0; r < nr; ++r) {
      double* o = out + r * ldo;
      const double* ar = a + r * lda;
      fv_int m = 0;
      for (fv_int j = 0; j < nj && m < FV_MAXK; ++j)
        if (ar[j] != 0.0) { kp[m] = K + j * nx; cf[m++] = h * ar[j]; }
      const double* bb = (r == 0) ? base : NULL;
      fv_int i = i0;
      for (; i + 8 <= i1; i += 8) {
        fv_v4 s0 = {0.0, 0.0, 0.0, 0.0}, s1 = {0.0, 0.0, 0.0, 0.0};
        if (m) { s0 = cf[0] * fv_load(kp[0] + i); s1 = cf[0] * fv_load(kp[0] + i + 4); }
        for (fv_int q = 1; q < m; ++q) {
          s0 += cf[q] * fv_load(kp[q] + i);
          s1 += cf[q] * fv_load(kp[q] + i + 4);
        }
        if (bb) { s0 = fv_load(bb + i) + s0; s1 = fv_load(bb + i + 4) + s1; }
        fv_store(o + i, s0);
        fv_store(o + i + 4, s1);
      }
      for (; i < i1; ++i) {
        double sum = m ? cf[0] * kp[0][i] : 0.0;
        for (fv_int q = 1; q < m; ++q) sum += cf[q] * kp[q][i];
        o[i] = bb ? bb[i] + sum : sum;
      }
    }
  }
}

/*
 * Integrate x' = f(t, x, p, d) over consecutive segments (t0, seg_end[0]], (seg_end[0], seg_end[1]], ...
 * with parameters P[:, seg_p[s]] and disturbance D[:, seg_d[s]] held on segment s.  A segment end
 * where the parameters or the disturbance change, and the last one, is an *event*: a step ends
 * there exactly and the integrator restarts.  Any other segment end is an output time only: the
 * steps run across it and the state there is DOP853's dense output (7th-order interpolant).  The
 * state at the end of every segment with seg_rec[s] != 0 is written to Xrec (nx doubles each, record r
 * at Xrec + r ldx, ldx >= nx).
 *
 * coef: the method's coefficients, concatenated: A (ns x ns, row-major), b (ns), c (ns),
 * E5 (ns+1), E3 (ns+1), A_extra (ne x nk), c_extra (ne), Dd (nf x nk), nk = ns + 1 + ne; the
 * interpolant has 3 + nf coefficient vectors.  dense = 0: every segment end is an event.
 * h: in: first trial step, out: the proposed next step.  stats: see STATS_NAMES.
 */
int fv_adaptive(fv_int nx, fv_int np, fv_int nd, double t0, const double* x0,
                fv_int nseg, const double* seg_end, const fv_int* seg_p, const fv_int* seg_d,
                const fv_int* seg_rec, const double* P, const double* D,
                double rtol, double atol, double* h_io, double hmax, fv_int max_steps,
                double* Xrec, double* stats,
                fv_int ns, fv_int ne, fv_int nf, const double* coef, int dense, fv_int ldx) {
  const fv_int nk = ns + 1 + ne, nF = 3 + nf;
  const double *A = coef, *b = A + ns * ns, *c = b + ns, *E5 = c + ns, *E3 = E5 + ns + 1;
  const double *AX = E3 + ns + 1, *CX = AX + ne * nk, *DD = CX + ne;
  fv_int sa, sr, si, sw;
  FV_RHS_WORK(&sa, &sr, &si, &sw);
  fv_mem m;
  m.arg = (const double**) malloc(sizeof(double*) * (sa + 8));
  m.res = (double**) malloc(sizeof(double*) * (sr + 8));
  m.iw = (fv_int*) malloc(sizeof(fv_int) * (si + 1));
  m.w = (double*) malloc(sizeof(double) * (sw + 1));
  double* K = (double*) malloc(sizeof(double) * nk * nx);
  double* x = (double*) malloc(sizeof(double) * nx);
  double* xs = (double*) malloc(sizeof(double) * nx);
  double* xn = (double*) malloc(sizeof(double) * nx);
  double* E = (double*) malloc(sizeof(double) * 2 * nx);
  double* F = (double*) malloc(sizeof(double) * nF * nx);
  double* k0 = K;  /* K[0]: first stage */
  int status = 0;
  fv_int i, j;
  double h = *h_io, t = t0, err = 0, hmin_taken = INFINITY, hmax_taken = 0;
  fv_int accepted = 0, rejected = 0, nfev = 0, rec = 0, ninterp = 0;
  if (!m.arg || !m.res || !m.iw || !m.w || !K || !x || !xs || !xn || !E || !F) { status = 4; goto done; }
  memcpy(x, x0, sizeof(double) * nx);
  fv_int s = 0;
  while (s < nseg) {
    /* the event ending this run of segments */
    fv_int e = s;
    if (dense) while (e + 1 < nseg && seg_p[e + 1] == seg_p[s] && seg_d[e + 1] == seg_d[s]) ++e;
    const double* p = P + seg_p[s] * np;
    const double* d = D + seg_d[s] * nd;
    /* (re)start: first stage at the start (parameters or disturbance changed, or first call) */
    if (fv_f(&m, t, x, p, d, k0)) { status = 1; goto done; }
    ++nfev;
    const double tend = seg_end[e];
    fv_int q = s;  /* next output time (segment end) not yet passed */
    int was_rejected = 0;
    while (t < tend) {
      double hh = h < hmax ? h : hmax;
      int last = 0;
      if (t + hh >= tend) { hh = tend - t; last = 1; }
      /* the step: stages 1..ns-1, x_next, f(t+h, x_next) */
      for (fv_int st = 1; st < ns; ++st) {
        fv_combine(nx, 1, x, hh, A + st * ns, ns, st, K, xs, nx);
        if (fv_f(&m, t + c[st] * hh, xs, p, d, K + st * nx)) { status = 1; goto done; }
      }
      fv_combine(nx, 1, x, hh, b, ns, ns, K, xn, nx);
      const double tn = last ? tend : t + hh;
      if (fv_f(&m, t + hh, xn, p, d, K + ns * nx)) { status = 1; goto done; }
      nfev += ns;
      /* DOP853's error norm (as SciPy's DOP853) */
      double e5 = 0.0, e3 = 0.0;
      fv_combine(nx, 2, NULL, hh, E5, ns + 1, ns + 1, K, E, nx);  /* E5 then E3 (contiguous) */
      {
        double s5[4] = {0, 0, 0, 0}, s3[4] = {0, 0, 0, 0};  /* 4 partial sums (vectorizable) */
        for (i = 0; i + 4 <= nx; i += 4)
          for (j = 0; j < 4; ++j) {
            double ax = fabs(x[i + j]), an = fabs(xn[i + j]);
            double sc = atol + rtol * (ax > an ? ax : an);
            double u = E[i + j] / sc, v = E[nx + i + j] / sc;
            s5[j] += u * u; s3[j] += v * v;
          }
        for (; i < nx; ++i) {
          double ax = fabs(x[i]), an = fabs(xn[i]);
          double sc = atol + rtol * (ax > an ? ax : an);
          double u = E[i] / sc, v = E[nx + i] / sc;
          s5[0] += u * u; s3[0] += v * v;
        }
        e5 = (s5[0] + s5[1]) + (s5[2] + s5[3]);
        e3 = (s3[0] + s3[1]) + (s3[2] + s3[3]);
      }
      double denom = e5 + 0.01 * e3;
      err = denom > 0.0 ? e5 / sqrt(denom * (double) nx) : (denom == 0.0 ? 0.0 : NAN);
      if (err <= 1.0) {  /* accept (a NaN error fails this test) */
        double factor = err == 0.0 ? 10.0 : 0.9 * pow(err, -1.0 / 8.0);
        if (factor > 10.0) factor = 10.0;
        if (was_rejected && factor > 1.0) factor = 1.0;
        /* output times inside (t, tn): dense output */
        if (q < e && seg_end[q] <= tn) {
          int have_F = 0;
          for (; q < e && seg_end[q] <= tn; ++q) {
            if (!seg_rec[q]) continue;
            double* out = Xrec + (rec++) * ldx;
            if (seg_end[q] == tn) { memcpy(out, xn, sizeof(double) * nx); continue; }
            if (!have_F) {
              for (fv_int x3 = 0; x3 < ne; ++x3) {
                fv_combine(nx, 1, x, hh, AX + x3 * nk, nk, ns + 1 + x3, K, xs, nx);
                if (fv_f(&m, t + CX[x3] * hh, xs, p, d, K + (ns + 1 + x3) * nx)) { status = 1; goto done; }
                ++nfev;
              }
              double* F0 = F; double* F1 = F + nx; double* F2 = F + 2 * nx;
              const double* kn = K + ns * nx;
              for (i = 0; i < nx; ++i) {
                double dy = xn[i] - x[i];
                F0[i] = dy; F1[i] = hh * k0[i] - dy; F2[i] = 2.0 * dy - hh * (kn[i] + k0[i]);
              }
              fv_combine(nx, nf, NULL, hh, DD, nk, nk, K, F + 3 * nx, nx);
              have_F = 1;
            }
            const double th = (seg_end[q] - t) / hh, th1 = 1.0 - th;
            /* SciPy's Horner-like evaluation: y = 0; for F[nF-1], ..., F[0]: y = (y + F_j) * (th or 1 - th) */
            for (i = 0; i < nx; ++i) out[i] = F[(nF - 1) * nx + i] * th;
            for (j = nF - 2; j >= 0; --j) {
              const double mul = ((nF - 1 - j) % 2 == 0) ? th : th1;
              const double* Fj = F + j * nx;
              for (i = 0; i < nx; ++i) out[i] = (out[i] + Fj[i]) * mul;
            }
            for (i = 0; i < nx; ++i) out[i] = x[i] + out[i];
            ++ninterp;
          }
        }
        memcpy(x, xn, sizeof(double) * nx);
        t = tn;
        memcpy(k0, K + ns * nx, sizeof(double) * nx);  /* FSAL */
        if (hh < hmin_taken && !last) hmin_taken = hh;
        if (hh > hmax_taken) hmax_taken = hh;
        /* a step shortened to hit the event does not shrink the proposal */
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
      if (!(h > 1e-14 * (fabs(t) > 1.0 ? fabs(t) : 1.0))) { status = 2; goto done; }
      if (accepted + rejected > max_steps) { status = 3; goto done; }
    }
    for (; q < e; ++q) if (seg_rec[q]) memcpy(Xrec + (rec++) * ldx, x, sizeof(double) * nx); /* none left normally */
    if (seg_rec[e]) memcpy(Xrec + (rec++) * ldx, x, sizeof(double) * nx);
    s = e + 1;
  }
done:
  if (status != 4) {
    *h_io = h;
    stats[0] = (double) accepted; stats[1] = (double) rejected; stats[2] = (double) nfev;
    stats[3] = hmin_taken; stats[4] = hmax_taken; stats[5] = h; stats[6] = (double) nseg;
    stats[7] = (double) ninterp;
  }
  free(m.arg); free(m.res); free(m.iw); free(m.w); free(K); free(x); free(xs); free(xn); free(E); free(F);
  return status;
}
"""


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
            hmax: float, max_steps: int = 10_000_000, dense: bool | None = None, out: np.ndarray | None = None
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


def method_coefficients(method: str = "dop853-adaptive", *, tableau: Any = None, error_weights: Any = None,
                        dense_coefficients: Any = None) -> tuple[int, int, int, np.ndarray]:
    """The coefficient array of :data:`DRIVER_SOURCE`: ``(stages, extra, dense_rows, coef)``.

    From :func:`~formation_verify.numeric.butcher_tableau`,
    :func:`~formation_verify.numeric.dop853_error_weights` and
    :func:`~formation_verify.numeric.dop853_dense_coefficients` unless overridden (tests).
    """
    if method not in N.ADAPTIVE_METHODS:
        raise FormationVerifyError(f"no adaptive integrator for method {method!r}")
    A, b, c = tableau if tableau is not None else N.butcher_tableau(method)
    E5, E3 = error_weights if error_weights is not None else N.dop853_error_weights()
    AX, CX, DD = dense_coefficients if dense_coefficients is not None else N.dop853_dense_coefficients()
    ns = len(b)
    A = np.array([list(row[:ns]) + [0.0] * (ns - len(row[:ns])) for row in A[:ns]], float)
    AX, CX, DD = np.asarray(AX, float), np.asarray(CX, float), np.asarray(DD, float)
    ne, nf = AX.shape[0], DD.shape[0]
    nk = ns + 1 + ne
    if A.shape != (ns, ns) or len(c) != ns or len(E5) != ns + 1 or len(E3) != ns + 1 \
            or AX.shape != (ne, nk) or CX.shape != (ne,) or DD.shape != (nf, nk):
        raise FormationVerifyError("inconsistent Runge-Kutta coefficient shapes")
    coef = np.concatenate([A.ravel(), np.asarray(b, float), np.asarray(c, float), np.asarray(E5, float),
                           np.asarray(E3, float), AX.ravel(), CX, DD.ravel()])
    return ns, ne, nf, coef


def _cache_dir() -> Path:
    root = os.environ.get("FORMATION_VERIFY_CACHE")
    path = Path(root) if root else Path(tempfile.gettempdir()) / f"formation-verify-{os.getuid()}"
    path.mkdir(parents=True, exist_ok=True)
    return path


_LOADED: dict[str, AdaptiveKernel] = {}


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


def compile_adaptive(rhs: ca.Function, *, method: str = "dop853-adaptive", tableau: Any = None,
                     error_weights: Any = None, dense_coefficients: Any = None, dense: bool = True,
                     flags: Sequence[str] | None = None) -> AdaptiveKernel:
    """Generate ``rhs`` as C, compile it with :data:`DRIVER_SOURCE`, load.

    ``rhs`` is ``(t, x, p, d) -> (xdot, ...)`` (only ``xdot`` is used); ``tableau``,
    ``error_weights`` and ``dense_coefficients`` override the method's coefficients
    (tests; they are data of the driver, not part of the library); ``dense = False``
    steps to every output time instead of interpolating.  The library is cached on disk by
    a hash of the sources and flags.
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
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator("fv_adaptive_gen.c", {"casadi_real": "double", "casadi_int": "long long int"})
        cg.add(first)
        cg.generate(tmp + os.sep)
        gen = Path(tmp, "fv_adaptive_gen.c").read_text()
        define = f"-DFV_RHS={first.name()}"
        key = hashlib.sha256((gen + DRIVER_SOURCE + " ".join(flags) + define).encode()).hexdigest()[:24]
        library = _cache_dir() / f"fv_adaptive_{key}.so"
        if key not in _LOADED and not library.exists():
            cc = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
            if cc is None:
                raise FormationVerifyError("no C compiler (gcc/cc) found; set CC")
            Path(tmp, "fv_driver.c").write_text(DRIVER_SOURCE)
            partial = library.parent / f".fv_adaptive_{key}.{os.getpid()}.so"
            proc = subprocess.run([cc, *flags, define, "-shared", "-fPIC", "-o", str(partial), str(Path(tmp, "fv_adaptive_gen.c")),
                                   str(Path(tmp, "fv_driver.c")), "-lm"], capture_output=True, text=True)
            if proc.returncode:
                raise FormationVerifyError(f"compiling the adaptive integrator failed: {proc.stderr.strip()[:500]}")
            os.replace(partial, library)
    if key in _LOADED:
        base = _LOADED[key]
        return AdaptiveKernel(base.library, *dims, ns, ne, nf, coef, dense)
    kernel = AdaptiveKernel(library, *dims, ns, ne, nf, coef, dense)
    _LOADED[key] = kernel
    return kernel


@lru_cache(maxsize=32)
def closed_loop_kernel(leaders: tuple[int, ...], model: str, v0: str, w0: str, method: str,
                       expand_up_to: int = 30, flags: tuple[str, ...] | None = None) -> AdaptiveKernel:
    """:func:`compile_adaptive` of the scenario's closed loop (:func:`~formation_verify.numeric.formation_rhs`
    with the disturbance input); expanded to one SX graph up to ``expand_up_to`` robots."""
    from formation_verify.expr import parse_expression
    v0e, w0e = parse_expression(v0, key="reference.v0"), parse_expression(w0, key="reference.w0")
    rhs = N.formation_rhs(leaders, model, v0=v0e, w0=w0e, disturbance=True, controls=False)
    if len(leaders) <= expand_up_to:
        rhs = rhs.expand()
    return compile_adaptive(rhs, method=method, **({} if flags is None else {"flags": flags}))
