"""Sampled-data certificate: the loop whose commands are held between samples ``t_k = k H`` (zero-order hold).

What is certified.  Every robot evaluates its controller (15)/(26) at ``t_k`` from the errors
and leader data measured then and holds the command until ``t_(k+1)``; all robots sample
synchronously and the reference ``v_0, w_0`` is constant
(:mod:`formation_verify.symbolic.sampled` derives the sampled loop from the model declarations
and explains why a time-varying reference has no equilibrium under the hold).  The
*linearization* of that loop at ``e = 0`` is, robot by robot, the cascade of the two derived
subsystems ``x' = Ac x + Bs x_k`` (x1: nominal, x2: heading) of
:func:`~formation_verify.symbolic.sampled.sampled_split` (block triangular: x2 does not see x1).

Soundness.  On ``[t_k, t_k + H)`` the subsystem state is ``x(t_k + s) = Psi(s) x_k`` with
``Psi(s) = E11(s) + E12(s)``, ``E(s) = exp([[Ac, Bs], [0, 0]] s)`` (exact: ``x_k`` is constant on
the interval).  The checker encloses ``E`` in ball arithmetic (python-flint ``arb_mat.exp``,
rigorous) and verifies, for the stored exact rational ``P``, ``rate``, ``gamma2``:

1. ``P`` symmetric with ``p_min I <= P <= p_max I``, ``p_min > 0`` (exact principal minors);
2. discrete decay ``e^{-2 rate H} P - Psi(H)^T P Psi(H) > 0`` (leading minors of the ball matrix
   strictly positive: this holds for every matrix in the enclosure, so for the true one);
3. intersample: on each of ``pieces`` sub-intervals ``[s_j, s_(j+1)]`` of ``[0, H]`` the ball
   enclosure of ``Psi`` over the whole sub-interval satisfies
   ``gamma2 e^{-2 rate s_(j+1)} P - Psi^T P Psi > 0``, so ``Psi(s)^T P Psi(s) <= gamma2 e^{-2 rate s} P``
   for every ``s`` in ``[0, H]``.

Then ``V_k = x_k^T P x_k <= e^{-2 rate (t_k - t_0)} V_0`` and between samples
``x(t)^T P x(t) <= gamma2 e^{-2 rate (t - t_k)} V_k``, hence
``|x(t)| <= sqrt(gamma2 p_max / p_min) e^{-rate (t - t_0)} |x(t_0)|`` for every ``t >= t_0`` and a
sample time ``t_0``: the continuous-time bound, intersample behaviour included.  The loop's
rate is composed as the envelope composes the continuous one
(:func:`~formation_verify.certification.envelope.envelope_rate`, ``min(l1, l2, f max(l1, l2))``:
for a block-triangular cascade of geometric decays a rate below the larger one has a finite
constant).  Scope: the linearized loop, hence *local* exponential stability of the nonlinear
sampled loop (the sampled map is smooth with this Jacobian at ``e = 0``); no region of attraction
is certified.

Proposal (float, never trusted): ``Phi = Psi(H)`` by ``scipy.linalg.expm``, the discrete rate
``-ln rho(Phi) / H``; ``P`` solves the Stein equation ``(e^{g H} Phi)^T P (e^{g H} Phi) - P = -I``
for an over-rate ``g`` (:data:`~formation_verify.defaults.SAMPLED_OVERRATE`), which leaves a margin
proportional to ``I``; ``gamma2`` is the sampled maximum of the generalized eigenvalues, widened.

``max_sample_time``: from the largest certified candidate, a numeric scan upward finds the
first sample time at which the linearized loop is unstable, then a bisection between them in
which *every* candidate is exactly checked; the stated value is the last certified candidate,
with its own certificates (``limit``) in the file.  Sample times between H and max_sample_time
are not each certified: a sampled loop may lose and regain stability as H grows (the paper's
kinematic set-up is stable again on about [2.09, 2.45] s).
"""
from __future__ import annotations

import math
from contextlib import contextmanager
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Iterator, Mapping

import flint
import numpy as np
import sympy as sp
from scipy.linalg import expm, solve_discrete_lyapunov

from formation_verify.arith import (leading_minors_pos, parse_q, principal_minors_nonneg, q_of, q_str, qeye, qlin,
                                    qmat, qsym, rational_down, rational_up, to_rational)
from formation_verify.certification.certificate import SampledCertificate, SampledLoop
from formation_verify.certification.envelope import envelope_rate
from formation_verify.claims import REFUTED, VERIFIED, Check
from formation_verify.defaults import (EIGENVALUE_MARGIN, RATE_DIGITS, SAMPLED_BISECTION_STEPS, SAMPLED_FRACTIONS,
                                       SAMPLED_GAMMA_MARGIN, SAMPLED_OVERRATE, SAMPLED_PIECES, SAMPLED_PRECISION,
                                       SAMPLED_SCAN_FACTOR, SAMPLED_SCAN_MAX, SAMPLED_TIME_DIGITS)
from formation_verify.expr import T, parse_constant
from formation_verify.models import get_model
from formation_verify.symbolic.sampled import sampled_split
from formation_verify.symbolic.symbols import PAIR

__all__ = ["SCOPE", "unsupported_reference", "sampled_matrices", "propose_sampled", "check_sampled",
           "SampledSearch", "search_sampled", "sampled_loop", "numeric_radius"]

#: The scope statement written into every sampled section (informational).
SCOPE = ("zero-order hold: each robot evaluates its controller at t_k = k H (all robots synchronous) and holds the "
         "command; certified: the linearized sampled loop (cascade of the derived subsystems x' = Ac x + Bs x_k), "
         "|x(t)| <= k e^(-rate (t - t0)) |x(t0)| from a sample time t0, intersample included; hence local "
         "exponential stability of the nonlinear sampled loop (no region of attraction); constant reference only")


def unsupported_reference(v0: sp.Expr, w0: sp.Expr) -> str | None:
    """Why the sampled certificate does not apply to the reference (None when it does: constant, w0 rational)."""
    v0, w0 = sp.sympify(v0), sp.sympify(w0)
    if v0.has(T) or w0.has(T):
        return (f"the sampled-data certificate needs a constant reference, got v0 = {v0}, w0 = {w0}: under a "
                "zero-order hold R0 moves on while the command is held (e_th' = w0(t) - w0(t_k) on [t_k, t_k + H)), "
                "so e = 0 is not an equilibrium of the sampled loop; an ultimate bound is not implemented")
    if not w0.is_Rational:
        return f"the sampled-data certificate needs a rational constant w0, got {w0}"
    return None


@lru_cache(maxsize=256)
def _matrices(model: str, subsystem: str, gains: tuple, w0: str) -> tuple[str, dict[str, sp.Rational], sp.Matrix,
                                                                          sp.Matrix]:
    split = sampled_split(model, subsystem)
    names = {PAIR.gain(name): name for name in get_model(model).all_gains}
    given = dict(gains)
    used = sorted(names[s] for s in (split.Ac.free_symbols | split.Bs.free_symbols) if s in names)
    values = {}
    for name in used:
        if name not in given:
            raise KeyError(f"gain {name} is needed by the sampled {subsystem} subsystem")
        values[name] = parse_constant(str(given[name]), key=f"gains.{name}")
        if not values[name].is_Rational:
            raise ValueError(f"gain {name} = {values[name]} is not an exact rational")
    w = parse_constant(str(w0), key="w0")
    if not w.is_Rational:
        raise ValueError(f"w0 = {w} is not a rational constant")
    sub = {**{PAIR.gain(n): v for n, v in values.items()}, PAIR.w0: w}
    return get_model(model).equations[subsystem], values, split.Ac.xreplace(sub), split.Bs.xreplace(sub)


def sampled_matrices(model: str, subsystem: str, gains: Mapping[str, Any], w0: Any
                     ) -> tuple[str, dict[str, sp.Rational], sp.Matrix, sp.Matrix]:
    """``(equation, gains used, Ac, Bs)`` of the derived sampled subsystem with exact gains and a rational ``w0``."""
    return _matrices(model, subsystem, tuple(sorted((k, str(v)) for k, v in dict(gains).items())), str(w0))


def _text(M: sp.Matrix) -> tuple[tuple[str, ...], ...]:
    return tuple(tuple(q_str(sp.Rational(x)) for x in row) for row in M.tolist())


def _float(M: sp.Matrix) -> np.ndarray:
    return np.array(M.evalf(), dtype=float)


def _psi(Ac: np.ndarray, Bs: np.ndarray, s: float) -> np.ndarray:
    n = Ac.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n], M[:n, n:] = Ac, Bs
    E = expm(M * s)
    return E[:n, :n] + E[:n, n:]


def _psi_grid(Ac: np.ndarray, Bs: np.ndarray, h: float, N: int) -> Iterator[tuple[float, np.ndarray]]:
    """``(s, Psi(s))`` on ``s = k h / N``, k = 0..N (one matrix exponential, then products)."""
    n = Ac.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n], M[:n, n:] = Ac, Bs
    step, E = expm(M * (h / N)), np.eye(2 * n)
    for k in range(N + 1):
        yield k * h / N, E[:n, :n] + E[:n, n:]
        E = E @ step


def numeric_radius(Ac: np.ndarray, Bs: np.ndarray, H: float) -> float:
    """Spectral radius of the float discrete map ``Psi(H)`` (bracketing only, never a proof)."""
    return float(np.max(np.abs(np.linalg.eigvals(_psi(Ac, Bs, H)))))


# -- the exact check -------------------------------------------------------------------------------------
@contextmanager
def _precision(bits: int) -> Iterator[None]:
    old = flint.ctx.prec
    flint.ctx.prec = bits
    try:
        yield
    finally:
        flint.ctx.prec = old


def _ball_pd(D: flint.arb_mat) -> bool:
    """Every symmetric matrix inside the ball matrix D is positive definite (leading minors > 0 on the balls)."""
    n = D.nrows()
    for k in range(1, n + 1):
        sub = flint.arb_mat(k, k, [D[i, j] for i in range(k) for j in range(k)])
        if not sub.det() > 0:
            return False
    return True


def _psi_ball(Ac: flint.fmpq_mat, Bs: flint.fmpq_mat, s: flint.arb) -> flint.arb_mat:
    """Ball enclosure of ``Psi(s) = E11(s) + E12(s)``, ``E = exp([[Ac, Bs], [0, 0]] s)``, for every s in the ball."""
    n = Ac.nrows()
    M = flint.arb_mat(2 * n, 2 * n)
    for i in range(n):
        for j in range(n):
            M[i, j], M[i, n + j] = flint.arb(Ac[i, j]), flint.arb(Bs[i, j])
    E = (M * s).exp()
    return flint.arb_mat(n, n, [E[i, j] + E[i, n + j] for i in range(n) for j in range(n)])


def _adapted(P: list) -> tuple[flint.fmpq_mat, flint.fmpq_mat] | None:
    """An exact congruence ``T`` with ``T^T P T`` close to ``I``, and ``T^-1`` (None if P is not positive definite).

    ``P = U D U^T`` exactly (U unit lower triangular), ``T = U^-T S`` with ``S`` diagonal rationals
    near ``D^(-1/2)`` (deterministic: ball square roots rounded to a grid).  Any invertible T is
    sound (``F > 0`` iff ``T^T F T > 0``; ``T^-1 Psi T`` is the exponential of the transformed
    matrix); this one keeps the ball enclosures tight when P is ill-conditioned.
    """
    n = len(P)
    U = [[flint.fmpq(1 if i == j else 0) for j in range(n)] for i in range(n)]
    D = [flint.fmpq(0)] * n
    for j in range(n):
        D[j] = P[j][j] - sum((U[j][k] ** 2 * D[k] for k in range(j)), flint.fmpq(0))
        if D[j] <= 0:
            return None
        for i in range(j + 1, n):
            U[i][j] = (P[i][j] - sum((U[i][k] * U[j][k] * D[k] for k in range(j)), flint.fmpq(0))) / D[j]
    scale = []
    for d in D:
        r = flint.arb(d).rsqrt().mid()
        m, e = r.man_exp()
        q = flint.fmpq(int(m)) * flint.fmpq(2) ** int(e)
        scale.append(flint.fmpq((q * (1 << 20)).floor(), 1 << 20) or flint.fmpq(1, 1 << 20))
    Um = flint.fmpq_mat(U)
    S = flint.fmpq_mat([[scale[i] if i == j else flint.fmpq(0) for j in range(n)] for i in range(n)])
    T = Um.transpose().inv() * S
    return T, T.inv()


_DISCRETE = "discrete decay"


def _fail(text: str) -> Check:
    return Check(REFUTED, text)


def check_sampled(sc: SampledCertificate) -> Check:
    """Exactly re-check one :class:`SampledCertificate` (the module docstring's three conditions); no solver."""
    try:
        equation, _, Ac_s, Bs_s = sampled_matrices(sc.model, sc.subsystem, dict(sc.gains), sc.w0)
    except (KeyError, ValueError, TypeError) as err:
        return _fail(f"cannot regenerate the sampled matrices: {err}")
    if sc.equation != equation:
        return _fail(f"labelled {sc.equation!r:.20}, the subsystem is {equation}")
    Ac, Bs = qmat(sc.Ac), qmat(sc.Bs)
    if Ac != qmat(_text(Ac_s)) or Bs != qmat(_text(Bs_s)):
        return _fail("stored Ac, Bs differ from the derived sampled subsystem with these gains and w0")
    if sc.pieces not in SAMPLED_PIECES:
        return _fail(f"pieces = {sc.pieces!r:.20} is not one of {SAMPLED_PIECES}")
    H, lam = parse_q(sc.sample_time), parse_q(sc.rate)
    pmin, pmax, g2 = parse_q(sc.pmin), parse_q(sc.pmax), parse_q(sc.gamma2)
    if H <= 0 or lam <= 0:
        return _fail("the sample time and the rate must be positive")
    if pmin <= 0 or pmax < pmin:
        return _fail("p_min must be positive and p_max >= p_min")
    n = len(Ac)
    P = qmat(sc.P)
    if len(P) != n or any(len(r) != n for r in P) or not qsym(P) or not leading_minors_pos(P):
        return _fail("P is not a symmetric positive definite matrix of the subsystem's size")
    if not principal_minors_nonneg(qlin((1, P), (-pmin, qeye(n)))) or \
            not principal_minors_nonneg(qlin((-1, P), (pmax, qeye(n)))):
        return _fail("p_min I <= P <= p_max I fails")
    adapted = _adapted(P)
    if adapted is None:
        return _fail("P is not positive definite")
    T, Ti = adapted
    G = T.transpose() * flint.fmpq_mat(P) * T
    At, Bt = Ti * flint.fmpq_mat(Ac) * T, Ti * flint.fmpq_mat(Bs) * T
    with _precision(SAMPLED_PRECISION):
        Gb = flint.arb_mat(G)
        Phi = _psi_ball(At, Bt, flint.arb(H))
        if not _ball_pd(flint.arb(-2 * lam * H).exp() * Gb - Phi.transpose() * Gb * Phi):
            return _fail(f"{_DISCRETE} Psi(H)^T P Psi(H) <= e^(-2*{q_str(lam)}*H) P fails at H = {q_str(H)}")
        J = sc.pieces
        for j in range(J):
            a, b = H * j / J, H * (j + 1) / J
            s = flint.arb(a).union(flint.arb(b))
            Psi = _psi_ball(At, Bt, s)
            if not _ball_pd(flint.arb(g2) * flint.arb(-2 * lam * b).exp() * Gb - Psi.transpose() * Gb * Psi):
                return _fail(f"intersample bound Psi(s)^T P Psi(s) <= gamma2 e^(-2 rate s) P fails on "
                             f"s in [{q_str(a)}, {q_str(b)}]")
    return Check(VERIFIED, f"sampled {equation}: x_k^T P x_k decays at rate {q_str(lam)} at H = {q_str(H)}, "
                           f"intersample factor {q_str(g2)} (exact: ball matrix exponentials, {J} sub-intervals)")


# -- the proposal ----------------------------------------------------------------------------------------
def propose_sampled(model: str, subsystem: str, gains: Mapping[str, Any], w0: Any,
                    H: flint.fmpq) -> SampledCertificate | None:
    """The float proposal at the rational sample time ``H``, kept only if :func:`check_sampled` verifies it."""
    equation, used, Ac_s, Bs_s = sampled_matrices(model, subsystem, gains, w0)
    Ac, Bs, h = _float(Ac_s), _float(Bs_s), float(H)
    n = Ac.shape[0]
    rho = numeric_radius(Ac, Bs, h)
    if not math.isfinite(rho) or rho >= 1 or rho <= 0:
        return None
    est = -math.log(rho) / h
    Phi = _psi(Ac, Bs, h)
    times, grid = zip(*_psi_grid(Ac, Bs, h, 8 * max(SAMPLED_PIECES)))
    grid, times = np.array(grid), np.array(times)
    for f in SAMPLED_FRACTIONS:
        lam = f * est
        gen = lam + SAMPLED_OVERRATE * (est - lam)
        weights = np.exp(2 * lam * times)
        Ps = Phi * math.exp(gen * h)
        try:
            P = solve_discrete_lyapunov(Ps.T, np.eye(n))
        except (np.linalg.LinAlgError, ValueError):
            continue
        P = 0.5 * (P + P.T)
        ev = np.linalg.eigvalsh(P)
        if not np.all(np.isfinite(ev)) or ev[0] <= 0:
            continue
        P = P / ev[0]
        Q = [[to_rational(P[min(i, j), max(i, j)]) for j in range(n)] for i in range(n)]
        Pf = np.array([[float(x) for x in row] for row in Q])
        ev = np.linalg.eigvalsh(Pf)
        pmin = rational_down(ev[0] * (1 - EIGENVALUE_MARGIN), RATE_DIGITS)
        pmax = rational_up(ev[-1] * (1 + EIGENVALUE_MARGIN), RATE_DIGITS)
        Li = np.linalg.inv(np.linalg.cholesky(Pf))
        W = Li @ np.transpose(grid, (0, 2, 1)) @ Pf @ grid @ Li.T
        g2 = max(1.0, float(np.max(np.linalg.eigvalsh(0.5 * (W + np.transpose(W, (0, 2, 1))))[:, -1] * weights)))
        for pieces in SAMPLED_PIECES:
            for margin in SAMPLED_GAMMA_MARGIN:
                sc = SampledCertificate(model, subsystem, equation, {k: q_str(q_of(v)) for k, v in used.items()},
                                        q_str(q_of(sp.Rational(str(w0)))), q_str(H), _text(Ac_s), _text(Bs_s),
                                        q_str(rational_down(lam, RATE_DIGITS)), q_str(pmin), q_str(pmax),
                                        q_str(rational_up(g2 * (1 + margin), RATE_DIGITS)),
                                        tuple(tuple(q_str(x) for x in row) for row in Q), pieces)
                chk = check_sampled(sc)
                if chk.holds:
                    return sc
                if chk.evidence.startswith(_DISCRETE):
                    break  # a larger gamma2 or more pieces cannot help: the next (smaller) rate
            else:
                continue
            break
    return None


# -- the loop: the certificates at H, and max_sample_time ---------------------------------------------------
@dataclass(frozen=True)
class SampledSearch:
    """Outcome of :func:`search_sampled`: certificates at H (None if not certified), the limit and its certificates."""

    sample_time: flint.fmpq
    certificates: dict[str, SampledCertificate] | None
    max_sample_time: flint.fmpq | None
    limit: dict[str, SampledCertificate] | None
    reason: str | None = None


Problem = tuple[str, str, Mapping[str, Any], Any]  # (model, subsystem, gains, w0)


def _attempt(problems: Mapping[str, Problem], H: flint.fmpq) -> dict[str, SampledCertificate] | None:
    out = {}
    for cid, (model, subsystem, gains, w0) in problems.items():
        sc = propose_sampled(model, subsystem, gains, w0, H)
        if sc is None:
            return None
        out[cid] = sc
    return out


def _radius(problems: Mapping[str, Problem], h: float) -> float:
    worst = 0.0
    for model, subsystem, gains, w0 in problems.values():
        _, _, Ac, Bs = sampled_matrices(model, subsystem, gains, w0)
        worst = max(worst, numeric_radius(_float(Ac), _float(Bs), h))
    return worst


def _time(x: float) -> flint.fmpq:
    """A candidate sample time: ``x`` rounded down to SAMPLED_TIME_DIGITS significant digits (exact rational)."""
    scale = SAMPLED_TIME_DIGITS - 1 - math.floor(math.log10(x))
    return flint.fmpq(int(math.floor(x * 10**scale)), 10**scale) if scale >= 0 else \
        flint.fmpq(int(math.floor(x / 10**(-scale))) * 10**(-scale))


def search_sampled(problems: Mapping[str, Problem], H: flint.fmpq) -> SampledSearch:
    """Certify every subsystem at ``H``, then find ``max_sample_time`` (module docstring), each candidate exact."""
    at_h = _attempt(problems, H)
    lo, lo_certs, hi = (H, at_h, None) if at_h is not None else (None, None, H)
    if lo is None:  # H not certified: halve until a sample time is
        cand = H
        for _ in range(30):
            cand = _time(float(cand) / 2)
            certs = _attempt(problems, cand)
            if certs is not None:
                lo, lo_certs = cand, certs
                break
            hi = cand
        if lo is None:
            return SampledSearch(H, None, None, None, f"no sample time down to {float(cand):.3g} s is certified")
    if hi is None:  # scan upward for the first numerically unstable sample time
        h = float(lo)
        while h < SAMPLED_SCAN_MAX:
            h *= SAMPLED_SCAN_FACTOR
            if _radius(problems, h) >= 1:
                break
        hi = _time(min(h, SAMPLED_SCAN_MAX))
    for _ in range(SAMPLED_BISECTION_STEPS):
        mid = _time((float(lo) + float(hi)) / 2)
        if mid <= lo or mid >= hi:
            break
        certs = _attempt(problems, mid)
        if certs is None:
            hi = mid
        else:
            lo, lo_certs = mid, certs
    reason = None if at_h is not None else (f"sample time H = {float(H):.6g} s is not certified "
                                            f"(max_sample_time = {float(lo):.6g} s)")
    return SampledSearch(H, at_h, lo, lo_certs, reason)


def _rates(certs: Mapping[str, SampledCertificate], per_id: Mapping[str, Mapping[int, str]]) -> tuple[float, float,
                                                                                                      float]:
    loop = min(envelope_rate(certs[per_id["nominal"][i]].rate, certs[per_id["heading"][i]].rate)
               for i in per_id["nominal"])
    nom = min(parse_q(certs[c].rate) for c in set(per_id["nominal"].values()))
    head = min(parse_q(certs[c].rate) for c in set(per_id["heading"].values()))
    return float(loop), float(nom), float(head)


def sampled_loop(H: flint.fmpq, certs: Mapping[str, SampledCertificate] | None, Hmax: flint.fmpq | None,
                 limit: Mapping[str, SampledCertificate] | None,
                 per_id: Mapping[str, Mapping[int, str]]) -> SampledLoop:
    """The ``sampled`` section from exactly checked certificates (``certify`` and ``check``: one definition).

    ``per_id[subsystem][i]`` is the certificate id robot i uses (the ids of the file's Lyapunov
    certificates).  Rates: :func:`~formation_verify.certification.envelope.envelope_rate` per robot, the minimum.
    """
    rate, nom, head = _rates(certs, per_id) if certs else (0.0, 0.0, 0.0)
    limit_rate = _rates(limit, per_id)[0] if limit else 0.0
    return SampledLoop(q_str(H), rate, nom, head, q_str(Hmax) if Hmax is not None else "0", limit_rate,
                       dict(certs or {}), dict(limit or {}), SCOPE)
