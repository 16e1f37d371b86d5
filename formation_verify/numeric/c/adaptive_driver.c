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

/* DOP853's dense output at th in (0, 1): out = x + y, SciPy's Horner-like evaluation y = 0; for F[nF-1], ...,
 * F[0]: y = (y + F_j) * (th or 1 - th) (th for F[nF-1], alternating), in one pass over the entries (the
 * coefficient vectors F_j, nx doubles each, read once per entry; out written once).  The same operations in
 * the same order as one pass per F_j; no contraction into fused multiply-adds (gcc would contract
 * (y + F_j) mul + F_(j-1) across the statements), so the result is bit-identical to it. */
#if defined(__GNUC__) && !defined(__clang__)
__attribute__((optimize("fp-contract=off")))
#endif
static void fv_interpolate(fv_int nx, fv_int nF, double th, const double* x, const double* F, double* out) {
  const double th1 = 1.0 - th;
  const double* Fl = F + (nF - 1) * nx;
  fv_int i = 0;
  for (; i + 4 <= nx; i += 4) {
    fv_v4 y = fv_load(Fl + i) * th;
    for (fv_int j = nF - 2; j >= 0; --j) y = (y + fv_load(F + j * nx + i)) * ((nF - 1 - j) % 2 ? th1 : th);
    fv_store(out + i, fv_load(x + i) + y);
  }
  for (; i < nx; ++i) {
    double y = Fl[i] * th;
    for (fv_int j = nF - 2; j >= 0; --j) y = (y + F[j * nx + i]) * ((nF - 1 - j) % 2 ? th1 : th);
    out[i] = x[i] + y;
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
            fv_interpolate(nx, nF, (seg_end[q] - t) / hh, x, F, out);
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
