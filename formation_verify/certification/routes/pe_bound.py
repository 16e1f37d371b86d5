"""Route (d) ``pe-bound``: an explicit, conservative decay rate of ``x' = [[-c, w(t)], [-w(t), 0]] x`` from PE.

Used only as a fallback, when no preferred route (a)-(c) produced a proposal -- e.g. for the
quasi-periodic ``sin t + sin(sqrt(2) t)``.  No LMI and no solver: the rate follows from the PE
constants ``(mu, T)`` of (11) and the bounds (19) by the proof below; the float stage
(:func:`choose_parameters`) only picks the free proof parameters ``delta, a`` (any ``delta > 0``,
``a in (0, 1)`` gives a valid bound), and :func:`decay_bound` -- one formula, generic over the
number type -- gives the constants in floats for that search and in ball arithmetic for the
certificate and its re-check.

This is the structure of Theorem 2.1 of the paper (Narendra & Annaswamy, *Stable Adaptive
Systems*, 1989, the PE/uniform-complete-observability argument; see also A. Loria, E. Panteley,
"Uniform exponential stability of linear time-varying systems: revisited", Systems & Control
Letters 47 (2002) 13-24) with ``A = -c``, ``P = 1``, ``B = C^T = w`` and ``Q = 2c > 0``.  The
published constants could not be transcribed from a source available here, so the bound is
*derived below in full* in that style and every constant is computed from this proof.

Hypotheses (``accepts`` and ``propose`` establish them, ``check`` re-establishes them):

(H1) structure: ``x = (e, y)``, ``e' = -c e + w y``, ``y' = -w e`` with ``c > 0`` -- the exact
     matrices ``A0 = [[-c, 0], [0, 0]]``, ``A1 = [[0, 1], [-1, 0]]`` (the kinematic (20) has them;
     the decision is made on the family's matrices, not on a model name.  For the dynamic (32)
     no P with ``P B = C^T`` gives ``Q > 0`` -- ``P = diag(1, 1/c3)`` gives only
     ``Q = diag(0, 2 c4 / c3) >= 0`` -- so Theorem 2.1's hypotheses fail and the route refuses);
(H2) (19): ``|w(t)| <= bw``, ``|w'(t)| <= bd`` for all t >= 0 (w absolutely continuous);
(H3) (11): ``int_tau^{tau+T} w^2 >= mu > 0`` for *every* tau >= 0.

Proof.  ``V = |x|^2 / 2`` has ``V' = -c e^2``, so ``|x|`` is non-increasing.  Fix t, scale
``|x(t)| = 1`` (linearity), let ``delta > 0``, ``T' = T + 2 delta`` and ``eps = int_t^{t+T'} e^2``.

1. For ``s in [t, t+T']``: ``|y(s) - y(t)| <= int_t^s |w||e| <= bw sqrt((s-t) eps)`` (Cauchy-Schwarz).
2. There are ``s1 in [t, t+delta]``, ``s2 in [t+T+delta, t+T']`` with ``e(s_i)^2 <= eps/delta``
   (mean value), and ``[s1, s2]`` contains ``[t+delta, t+delta+T]``, so
   ``int_{s1}^{s2} w^2 >= mu`` by (H3).
3. ``d/ds (e w) = -c w e + w^2 y + w' e``.  Integrating over ``[s1, s2]`` and writing
   ``y = y(t) + (y - y(t))``:
   ``|y(t)| mu <= |[e w]_{s1}^{s2}| + int |c w - w'| |e| + int w^2 |y - y(t)|
   <= sqrt(eps) G``, ``G = 2 bw / sqrt(delta) + (c bw + bd) sqrt(T') + (2/3) bw^3 T'^(3/2)``
   (step 1 for the last term: ``int_0^{T'} w^2 bw sqrt(u eps) du <= bw^3 sqrt(eps) (2/3) T'^(3/2)``).
   Hence ``eps >= mu^2 y(t)^2 / G^2``.
4. ``|e'| <= c|e| + |w||y| <= L |x| <= L``, ``L = sqrt(c^2 + bw^2)``, so
   ``|e(s)| >= |e(t)| - L (s - t)`` and ``eps >= phi(|e(t)|)``,
   ``phi(a) = int_0^tau (a - L u)^2 du = (a^3 - (a - L tau)^3) / (3L)`` for any
   ``tau <= min(T', a/L)``; phi is increasing in a.
5. For any fixed ``a in (0, 1)``: if ``|e(t)| >= a`` then ``eps >= phi(a)``, else
   ``y(t)^2 > 1 - a^2`` and ``eps >= mu^2 (1 - a^2) / G^2``.  So ``eps >= beta :=
   min(phi(a), mu^2 (1 - a^2) / G^2)`` for every unit ``x(t)``: the UCO constant.
6. ``V(t+T') = V(t) - c eps <= (1 - 2 c beta) V(t)``; with ``q = sqrt(1 - 2 c beta)``,
   ``|x(t0 + j T')| <= q^j |x(t0)|`` and, ``|x|`` being non-increasing,
   ``|Phi(t, t0)| <= k e^{-lambda (t - t0)}`` with ``lambda = -ln(q) / T'``, ``k = 1/q``,
   uniformly in ``t0 >= 0``.
7. Converse Lyapunov function (for the cascade envelope, which needs ``V' <= -2 l V``):
   ``P(t) = int_t^oo e^{2 lambda' (s-t)} Phi(s,t)^T Phi(s,t) ds``, ``lambda' = fraction * lambda``,
   is C^1 with ``P' + A^T P + P A + 2 lambda' P = -I``, so ``V = x^T P x`` has
   ``V' <= -2 lambda' V``; ``P <= k^2 / (2 (lambda - lambda')) I`` by step 6 and
   ``P >= 1/(2c) I`` because ``d/ds |x|^2 = -2 c e^2 >= -2 c |x|^2``.  []

Unlike routes (a)-(c), ``P(t)`` here is not normalized to ``P >= I``: the certificate states
``p_min = 1/(2c)`` (rounded down) and ``p_max`` (rounded up), and the envelope uses
``kappa = p_max / p_min``.  The certificate has no node matrices.

The checker re-establishes (H1) on the regenerated matrices, (H2) by enclosure (the stored
``bw, bd`` must bound the recomputed sups), (H3) by
:func:`formation_verify.certification.reference.window_bound_holds`, recomputes the constants in
ball arithmetic, and requires the stated rate, ``p_min`` and ``p_max`` to be implied by them.
"""
from __future__ import annotations

import math
from typing import Any

import flint
import numpy as np
import sympy as sp

from formation_verify.arith import arb_eval, arb_of, ball_bounds, ceil_q, floor_q, parse_q, q_of, q_str, rational_down
from formation_verify.arith import rational_upper as _rational_upper
from formation_verify.certification.certificate import LyapunovCertificate
from formation_verify.certification.family import Family
from formation_verify.certification.reference import pe_constants, sup_bound, window_bound_holds
from formation_verify.certification.routes.base import Acceptance, Proposal, Route, fail, matrix_text, ok
from formation_verify.claims import Check
from formation_verify.defaults import (PE_BOUND_CONSTANT_DIGITS, PE_BOUND_FRACTION, PE_BOUND_PARAMETER_DIGITS,
                                       PE_BOUND_SEARCH)
from formation_verify.expr import T, parse_constant, parse_expression

NAME = "pe-bound"
#: The exact fraction lambda' / lambda (see :data:`formation_verify.defaults.PE_BOUND_FRACTION`).
FRACTION = flint.fmpq(*PE_BOUND_FRACTION)
#: The statement written into route-(d) certificates.
THEOREM = ("explicit UCO/PE decay bound for x' = [[-c, w], [-w, 0]] x (Theorem 2.1 structure, Q = 2c > 0), "
           "proved in formation_verify.certification.routes.pe_bound (method of Narendra & Annaswamy 1989; "
           "Loria & Panteley, Systems & Control Letters 47 (2002) 13-24); conservative")

__all__ = ["NAME", "ROUTE", "FRACTION", "THEOREM", "FLOATS", "BALLS", "decay_bound", "choose_parameters",
           "structure", "accepts", "propose", "check"]


class _Floats:
    """Float operations for the parameter search (no rigour needed)."""

    num = staticmethod(float)
    sqrt = staticmethod(math.sqrt)
    log = staticmethod(math.log)

    @staticmethod
    def lower_min(a: float, b: float) -> float:
        return min(a, b)


class _Balls:
    """Ball operations (arb) for the certificate: lower endpoints where the proof needs a lower bound."""

    num = staticmethod(arb_of)

    @staticmethod
    def sqrt(x: flint.arb) -> flint.arb:
        return x.sqrt()

    @staticmethod
    def log(x: flint.arb) -> flint.arb:
        return x.log()

    @staticmethod
    def lower_min(a: flint.arb, b: flint.arb) -> flint.arb:
        return flint.arb(min(ball_bounds(a)[0], ball_bounds(b)[0]))


FLOATS, BALLS = _Floats(), _Balls()


def decay_bound(c: Any, mu: Any, T_: Any, bw: Any, bd: Any, delta: Any, a: Any, fraction: Any = FRACTION,
                *, ops: Any = BALLS) -> dict[str, Any]:
    """The constants of steps 3-7 of the proof (module docstring), in the number type of ``ops``.

    ``ops = BALLS`` (default): arb balls; callers use the *lower* endpoints of ``lambda,
    lambda_prime, pmin`` and the *upper* endpoints of ``k, pmax``.  ``ops = FLOATS``: floats for
    the parameter search.  Raises ``ValueError`` when the UCO constant is not in ``(0, 1/(2c))``.
    """
    c, mu, T_, bw, bd, delta, a, fraction = (ops.num(x) for x in (c, mu, T_, bw, bd, delta, a, fraction))
    Tp = T_ + 2 * delta
    G = 2 * bw / ops.sqrt(delta) + (c * bw + bd) * ops.sqrt(Tp) + bw ** 3 * Tp * ops.sqrt(Tp) * 2 / 3
    L = ops.sqrt(c * c + bw * bw)
    tau = ops.lower_min(Tp, a / L)
    phi = (a ** 3 - (a - L * tau) ** 3) / (3 * L)
    obs = mu * mu * (1 - a * a) / (G * G)
    beta = ops.lower_min(phi, obs)
    q2 = 1 - 2 * c * beta
    if not (q2 > 0 and beta > 0):
        raise ValueError("pe-bound: the UCO constant is not in (0, 1/(2c)) -- hypotheses violated")
    lam = -ops.log(q2) / (2 * Tp)
    k = 1 / ops.sqrt(q2)
    lam_p = fraction * lam
    pmin = 1 / (2 * c)
    pmax = k * k / (2 * (lam - lam_p))
    return {"T_window": Tp, "G": G, "beta": beta, "lambda": lam, "k": k, "lambda_prime": lam_p,
            "pmin": pmin, "pmax": pmax}


def choose_parameters(c: float, mu: float, T_: float, bw: float, bd: float) -> tuple[float, float, float]:
    """Free parameters ``(delta, a)`` maximizing the float :func:`decay_bound` rate, and that rate estimate."""
    best = (1.0, 0.5, 0.0)
    n_delta, n_a = PE_BOUND_SEARCH
    for delta in np.geomspace(1e-3 * max(T_, 1e-3), 2 * max(T_, 1e-3), n_delta):
        for a in np.linspace(0.02, 0.98, n_a):
            try:
                lam = decay_bound(c, mu, T_, bw, bd, float(delta), float(a), ops=FLOATS)["lambda"]
            except (ValueError, ZeroDivisionError):
                continue
            if lam > best[2]:
                best = (float(delta), float(a), lam)
    return best


def structure(A0: Any, A1: Any) -> flint.fmpq | None:
    """(H1): ``c`` when ``A0 = [[-c, 0], [0, 0]]`` with ``c > 0`` and ``A1 = [[0, 1], [-1, 0]]`` exactly, else None."""
    q = flint.fmpq
    A0 = [[q_of(x) for x in row] for row in A0]
    A1 = [[q_of(x) for x in row] for row in A1]
    if len(A0) != 2 or any(len(r) != 2 for r in A0) or len(A1) != 2 or any(len(r) != 2 for r in A1):
        return None
    c = -A0[0][0]
    if c > 0 and A0[0][1] == 0 and A0[1][0] == 0 and A0[1][1] == 0 and A1 == [[q(0), q(1)], [q(-1), q(0)]]:
        return c
    return None


def accepts(fam: Family, w0: sp.Expr) -> Acceptance:
    """(H1) on the family's matrices (structure, not model name)."""
    if structure(fam.A0.tolist(), fam.A1.tolist()) is None:
        return Acceptance(False, f"refused for {fam.equation}: the explicit PE bound needs the Theorem 2.1 structure "
                                 "x' = [[-c, w], [-w, 0]] x with c > 0 (A^T P + P A = -Q < 0 with P = 1, P B = C^T); "
                                 f"A(w) of {fam.equation} is not of this form, and no P with P B = C^T gives Q > 0 "
                                 "(Theorem 2.1's hypotheses fail)")
    return Acceptance(True, f"{fam.equation} has the Theorem 2.1 structure [[-c, w], [-w, 0]]")


def propose(fam: Family, w0: sp.Expr) -> Proposal:
    """(H2), (H3) established, parameters chosen, constants computed in ball arithmetic and rounded outward."""
    w0 = sp.sympify(w0)
    pe = pe_constants(w0, T)
    if not pe.check.holds:
        return Proposal(NAME, None, f"PE (11) not validated over all t >= 0: {pe.check.evidence}")
    chk_w, bw = sup_bound(w0, T, label="w0")
    chk_d, bd = sup_bound(sp.diff(w0, T), T, label="w0'")
    if not (chk_w.holds and chk_d.holds):
        return Proposal(NAME, None, f"bounds (19) not established: {chk_w.evidence}; {chk_d.evidence}")
    c = -fam.A0[0, 0]
    bw_q, bd_q = _rational_upper(bw), _rational_upper(bd)
    mu_q = ball_bounds(arb_eval(pe.mu, flint.arb(0)))[0]
    T_arb = arb_eval(pe.T, flint.arb(0))
    delta, a, _ = choose_parameters(float(c), float(mu_q), float(pe.T), float(bw_q), float(bd_q))
    delta_q, a_q = rational_down(delta, PE_BOUND_PARAMETER_DIGITS), rational_down(a, PE_BOUND_PARAMETER_DIGITS)
    c_q = flint.fmpq(int(sp.Rational(c).p), int(sp.Rational(c).q))
    try:
        got = decay_bound(c_q, mu_q, T_arb, bw_q, bd_q, delta_q, a_q, FRACTION)
    except ValueError as err:
        return Proposal(NAME, None, str(err))
    d = PE_BOUND_CONSTANT_DIGITS
    data = {"mu": q_str(mu_q), "T": sp.sstr(pe.T), "bw": q_str(bw_q), "bd": q_str(bd_q), "delta": q_str(delta_q),
            "a": q_str(a_q), "fraction": q_str(FRACTION), "lambda": q_str(floor_q(got["lambda"], d)),
            "k": q_str(ceil_q(got["k"], d)), "pe_method": pe.method, "conservative": True, "theorem": THEOREM}
    cert = LyapunovCertificate(fam.model, fam.subsystem, fam.equation, NAME,
                               {k: q_str(sp.Rational(v)) for k, v in fam.gains.items()},
                               matrix_text(fam.A0), matrix_text(fam.A1), q_str(floor_q(got["lambda_prime"], d)),
                               q_str(floor_q(got["pmin"], d)), q_str(ceil_q(got["pmax"], d)), (), sp.sstr(w0),
                               ("0", "0"), None, (), data)
    return Proposal(NAME, cert, "optimal", 0)


def check(cert: LyapunovCertificate, fam: Family) -> Check:
    """Re-check a route-(d) certificate: hypotheses (H1)-(H3) and its constants (module docstring)."""
    lam, pmin, pmax = parse_q(cert.rate), parse_q(cert.pmin), parse_q(cert.pmax)
    c = structure(fam.A0.tolist(), fam.A1.tolist())
    if c is None:
        return fail(f"route {NAME} applies only to x' = [[-c, w], [-w, 0]] x with c > 0, not {fam.equation}: "
                    "it needs the Theorem 2.1 structure with Q > 0 -- (H1) fails")
    data = cert.pe_bound or {}
    try:
        mu, bw, bd, delta, a, frac = (parse_q(data[k]) for k in ("mu", "bw", "bd", "delta", "a", "fraction"))
        T_ = parse_constant(str(data["T"]), key="certificate.pe_bound.T")
    except (KeyError, ValueError, TypeError) as err:
        return fail(f"malformed pe_bound data: {err}")
    if not (delta > 0 and 0 < a < 1 and 0 < frac < 1 and mu > 0):
        return fail("pe_bound parameters out of range (delta > 0, 0 < a < 1, 0 < fraction < 1, mu > 0)")
    w0 = parse_expression(str(cert.w0), key="certificate.w0")
    for label, expr, b in (("w0", w0, bw), ("w0'", sp.diff(w0, T), bd)):
        chk, bound = sup_bound(expr, T, label=label)
        if not chk.holds or ball_bounds(arb_eval(bound, flint.arb(0)))[1] > b:
            return fail(f"(H2) fails: sup|{label}| <= {q_str(b)} is not established ({chk.evidence})")
    if not window_bound_holds(w0, T, T_, sp.Rational(q_str(mu))):
        return fail(f"(H3) fails: int_t^(t+{T_}) w0^2 >= {q_str(mu)} for all t >= 0 is not established")
    try:
        got = decay_bound(c, mu, arb_eval(T_, flint.arb(0)), bw, bd, delta, a, frac)
    except ValueError as err:
        return fail(str(err))
    # exact rational comparisons against the ball endpoints (arb(q) of a non-dyadic q is itself a ball)
    if not (lam <= ball_bounds(got["lambda_prime"])[0] and pmin <= ball_bounds(got["pmin"])[0]
            and pmax >= ball_bounds(got["pmax"])[1]):
        return fail(f"stated rate/p_min/p_max are not implied by the pe-bound constants (recomputed rate "
                    f">= {float(ball_bounds(got['lambda_prime'])[0]):.6g})")
    return ok(f"{fam.equation}: route pe-bound (conservative): (H1) structure, (H2) sup|w0| <= {q_str(bw)}, "
              f"sup|w0'| <= {q_str(bd)}, (H3) mu = {q_str(mu)} over T = {T_}; "
              f"rate {q_str(lam)} <= recomputed lambda' (exact/ball arithmetic)")


ROUTE = Route(NAME, "(d)", accepts, propose, check, fallback=True, conservative=True, doc=__doc__)
