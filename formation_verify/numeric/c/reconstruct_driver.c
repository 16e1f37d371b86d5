/* Reconstruction of global states from errors along a tree: a loop around a CasADi-generated link (no equations). */
#include <math.h>
#include <stdlib.h>
#include <string.h>

/* FV_SIMD_TRIG: cos and sin have vector variants (glibc's libmvec, linked with -lmvec; -fopenmp-simd), so the
 * loop over the W times in fv_trig is vectorized */
#ifdef FV_SIMD_TRIG
#pragma omp declare simd notinbranch
double cos(double);
#pragma omp declare simd notinbranch
double sin(double);
#endif

typedef long long int fv_int;
/* the link: CasADi's generated function FV_LINK (its name, set with -DFV_LINK=...), one robot at W times:
 * (leader_pose (3 W), leader_vel (2 W), e (ne W), par (npar)) -> (pose_out (3 W), vel_out (2 W), state (ns W)),
 * each (entries x times) column-major */
#ifndef FV_LINK
#define FV_LINK fv_link
#endif
#define FV_CAT2(a, b) a##b
#define FV_CAT(a, b) FV_CAT2(a, b)
#define FV_LINK_WORK FV_CAT(FV_LINK, _work)
/* the link's sizes, compile-time constants (-DFV_NE=, -DFV_NS=, -DFV_W=): the copies per robot and time are a few
 * doubles each, unrolled */
#if !defined(FV_NE) || !defined(FV_NS) || !defined(FV_W)
#error "define FV_NE, FV_NS and FV_W (the link's error and state sizes and its width)"
#endif
int FV_LINK(const double** arg, double** res, fv_int* iw, double* w, int mem);
int FV_LINK_WORK(fv_int* sz_arg, fv_int* sz_res, fv_int* sz_iw, fv_int* sz_w);
/* FV_HEAD (optional): the link in two parts around the cos and sin of the robot's heading:
 * FV_HEAD (leader_pose, leader_vel, e, par) -> heading (W), then FV_LINK with a fifth input cs (2 W, cos and
 * sin per time) */
#ifdef FV_HEAD
#define FV_HEAD_WORK FV_CAT(FV_HEAD, _work)
int FV_HEAD(const double** arg, double** res, fv_int* iw, double* w, int mem);
int FV_HEAD_WORK(fv_int* sz_arg, fv_int* sz_res, fv_int* sz_iw, fv_int* sz_w);

/* cos and sin of the W headings, (cos, sin) per time.  Two loops: in one, gcc merges each cos and sin of the
 * same heading into a scalar sincos call and does not vectorize */
static void fv_trig(const double* th, double* cs) {
  double c[FV_W], s[FV_W];
#pragma omp simd
  for (int k = 0; k < FV_W; ++k) c[k] = cos(th[k]);
#pragma omp simd
  for (int k = 0; k < FV_W; ++k) s[k] = sin(th[k]);
  for (int k = 0; k < FV_W; ++k) { cs[2 * k] = c[k]; cs[2 * k + 1] = s[k]; }
}
#endif

/*
 * X[:, c] (the n robots' states, ns each, robot-major; column c at X + c ldx) for the T times c < T from
 * R0's pose R0[:, c] (3 doubles at R0 + 3 c), the reference velocities V[:, c] (2 at V + 2 c) and the
 * errors E[:, c] (ne n, robot-major, at E + c lde), with robot i's parameters at P + npar i.
 * order: the n robots (0-based) so that every leader comes before its followers; lead[i]: robot i's
 * leader (0-based), or -1 for R0.  The times go in blocks of W; the last block's missing times repeat its
 * last time (computed, not stored), so every time is the same W-wide code.  Returns 0, 1 when the link
 * fails, 4 when out of memory, 5 when ne, ns or W differ from the compiled sizes.
 */
int fv_reconstruct(fv_int n, const fv_int* order, const fv_int* lead, fv_int ne, fv_int ns, fv_int npar,
                   fv_int W, fv_int T, const double* R0, const double* V, const double* E, fv_int lde,
                   const double* P, double* X, fv_int ldx) {
  if (ne != FV_NE || ns != FV_NS || W != FV_W) return 5;
  fv_int sz_arg, sz_res, sz_iw, sz_w;
  FV_LINK_WORK(&sz_arg, &sz_res, &sz_iw, &sz_w);
#ifdef FV_HEAD
  {
    fv_int a, r, i, w;
    FV_HEAD_WORK(&a, &r, &i, &w);
    if (a > sz_arg) sz_arg = a;
    if (r > sz_res) sz_res = r;
    if (i > sz_iw) sz_iw = i;
    if (w > sz_w) sz_w = w;
  }
#endif
  if (sz_arg < 5) sz_arg = 5;
  if (sz_res < 3) sz_res = 3;
  const double** arg = malloc(sizeof(double*) * sz_arg);
  double** res = malloc(sizeof(double*) * sz_res);
  fv_int* iw = malloc(sizeof(fv_int) * (sz_iw > 0 ? sz_iw : 1));
  double* w = malloc(sizeof(double) * (sz_w > 0 ? sz_w : 1));
  /* per robot: the pose and velocities it sends (3 W + 2 W); R0's at the end */
  double* sent = malloc(sizeof(double) * 5 * W * (n + 1));
  double* ebuf = malloc(sizeof(double) * ne * W);
  double* sbuf = malloc(sizeof(double) * ns * W);
  double* hbuf = malloc(sizeof(double) * 3 * W);  /* the headings, then their (cos, sin) */
  int status = 0;
  if (!arg || !res || !iw || !w || !sent || !ebuf || !sbuf || !hbuf) status = 4;
  for (fv_int c0 = 0; c0 < T && !status; c0 += W) {
    const fv_int m = T - c0 < W ? T - c0 : W;
    double* r0 = sent + 5 * W * n;
    for (fv_int c = 0; c < W; ++c) {
      const fv_int k = c0 + (c < m ? c : m - 1);
      memcpy(r0 + 3 * c, R0 + 3 * k, 3 * sizeof(double));
      memcpy(r0 + 3 * W + 2 * c, V + 2 * k, 2 * sizeof(double));
    }
    for (fv_int q = 0; q < n; ++q) {
      const fv_int i = order[q];
      const double* from = lead[i] < 0 ? r0 : sent + 5 * W * lead[i];
      double* to = sent + 5 * W * i;
      for (fv_int c = 0; c < FV_W; ++c) {
        const double* e = E + (c0 + (c < m ? c : m - 1)) * lde + FV_NE * i;
        for (fv_int j = 0; j < FV_NE; ++j) ebuf[FV_NE * c + j] = e[j];
      }
      arg[0] = from; arg[1] = from + 3 * W; arg[2] = ebuf; arg[3] = P + npar * i;
#ifdef FV_HEAD
      res[0] = hbuf;
      if (FV_HEAD(arg, res, iw, w, 0)) { status = 1; break; }
      fv_trig(hbuf, hbuf + W);
      arg[4] = hbuf + W;
#endif
      res[0] = to; res[1] = to + 3 * W; res[2] = sbuf;
      if (FV_LINK(arg, res, iw, w, 0)) { status = 1; break; }
      for (fv_int c = 0; c < m; ++c) {
        double* x = X + (c0 + c) * ldx + FV_NS * i;
        for (fv_int j = 0; j < FV_NS; ++j) x[j] = sbuf[FV_NS * c + j];
      }
    }
  }
  free(arg); free(res); free(iw); free(w); free(sent); free(ebuf); free(sbuf); free(hbuf);
  return status;
}
