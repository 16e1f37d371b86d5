"""The cascade envelope: Theorem 6.1 made explicit, uniform on a ball, in ball arithmetic.

Soundness
---------
Let every robot's initial error satisfy ``|e_j(t0)| <= rho`` (``ball_radius``).  For robot i
with leader L: heading ``|x2_i(t)| <= k2_i e^{-l2_i (t-t0)} |x2_i(t0)|`` (certificate of
(17b)/(30), which are decoupled per robot); nominal certificate ``P_i(t)`` with rate ``l1_i``,
``pmin_i I <= P_i <= pmax_i I``, ``kappa_i = pmax_i / pmin_i`` (any route: the argument uses
only these bounds, not ``P >= I``).  The derived interconnection is (checked symbolically by
:func:`interconnection_structure`)
``g_i = (w_i - w_0) A1 x1_i + v_L h(e_ith)`` with ``|h(th)|^2 = 2 - 2 cos th <= th^2`` and
``|A1 x1| <= |x1|``; along the tree ``|w_i - w_0| <= sum_{j in path(i)} om_j |x2_j|`` and
``|v_L - v_0| <= sum_{j in path(L)} nu_j |x1_j|`` (``om, nu`` = gradient norms of the one-step
recursions (15)/(24)).  With ``r = |x1_i|_{P_i(t)}`` (upper Dini derivative):

    r' <= (-l1 + a(t)) r + b(t),  a(t) = sqrt(kappa_i) |w_i - w_0|,
    b(t) = sqrt(pmax_i) (b_v0 + Vsum_L) k2_i e^{-l2_i t} |x2_i(t0)|,

where ``Vsum_L = sum_{j in path(L)} nu_j M_j`` and ``M_j = sup_t |x1_j|`` (computed before, in
tree order).  ``int a <= A_i = sqrt(kappa_i) sum_{j in path(i)} om_j k2_j rho / l2_j``.
Comparison: ``r(t) <= e^{A_i} (e^{-l1 t} r(0) + beta_i |x2_i(0)| int_0^t e^{-l1 (t-s)} e^{-l2 s} ds)``,
and for ``l <= min(l1, l2)``, ``l < max(l1, l2)`` the integral is ``<= e^{-l t} / (max - l)``.
We take ``l = min(l1, l2, f max(l1, l2))`` with ``f`` = :data:`~formation_verify.defaults.LAMBDA_FRACTION`
(0.95).  Then

    |x1_i(t)| <= e^{-l t} (a |x1_i(0)| + b |x2_i(0)|),  a = e^{A_i} sqrt(kappa_i),
    b = e^{A_i} beta_i / (sqrt(pmin_i) (max - l)),  |x2_i(t)| <= k2_i e^{-l t} |x2_i(0)|,

so ``|e_i(t)| <= K_i e^{-l (t - t0)} |e_i(t0)|`` with ``K_i = sigma_max([[a, b], [0, k2_i]])``,
and ``M_i = rho sqrt(a^2 + b^2)``.  K depends on rho (through ``A_i`` and ``M_j``), which is why
the envelope is stated on a ball (Theorem 6.1 as printed claims more).  All of this is computed
in ball arithmetic (upper bounds).
"""
from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from functools import lru_cache
from typing import Any, Mapping

import flint
import sympy as sp

from formation_verify.arith import arb_of, float_upper, parse_q, q_str
from formation_verify.certification.certificate import LyapunovCertificate
from formation_verify.certification.family import family
from formation_verify.claims import REFUTED, VERIFIED, Check
from formation_verify.defaults import LAMBDA_FRACTION
from formation_verify.symbolic.cascade import g_rows
from formation_verify.symbolic.stacked import Stack, robot
from formation_verify.symbolic.symbols import PAIR

__all__ = ["EnvelopeBound", "interconnection_structure", "compose_envelopes", "envelope_rate"]

_FRACTION = flint.fmpq(*LAMBDA_FRACTION)


@lru_cache(maxsize=None)
def interconnection_structure(model: str) -> tuple[Check, sp.Expr, sp.Expr]:
    """Check ``g_i = (w_i - w_0) A1 x1_i + v_L h(e_th)`` with ``|h|^2 = 2 - 2 cos e_th`` on the derivation (38).

    Returns the check and the pair gradient norms ``(om, nu)`` of ``w_i - w_L`` w.r.t. x2_i
    and of ``v_i - v_L`` w.r.t. x1_i, in the pair gain symbols ``c1..c6``.
    """
    stack = Stack([0, 1], model, dth={1: sp.Integer(0), 2: sp.Integer(0)})
    r, lead = robot(2), robot(1)
    x1, x2 = sp.Matrix(stack.x1(2)), sp.Matrix(stack.x2(2))
    fam_A1 = sp.Matrix(family(model, "nominal", {g: 1 for g in PAIR.gains}).A1)
    defs = stack.velocity_definition(2)
    w_i = defs[r.w]
    rem = sp.Matrix(g_rows(stack, 2)) - (w_i - PAIR.w0) * fam_A1 * x1
    rem = sp.simplify(rem / lead.v)
    ok = not any(rem.has(s) for s in list(x1) + [lead.v, lead.w, PAIR.w0])
    norm_ok = ok and sp.simplify(sum(e**2 for e in rem) - (2 - 2 * sp.cos(r.e_th))) == 0
    ren = {r.gains[g]: PAIR.gains[g] for g in PAIR.gains}
    om = sp.sqrt(sum(sp.diff(w_i - lead.w, s) ** 2 for s in x2)).xreplace(ren)
    nu = sp.sqrt(sum(sp.diff(defs[r.v] - lead.v, s) ** 2 for s in x1)).xreplace(ren)
    if norm_ok:
        chk = Check(VERIFIED, "derived g_i - (w_i - w_0) A1 x1_i = v_L h(e_th) with |h|^2 = 2 - 2 cos e_th <= e_th^2; "
                              f"|w_i - w_L| <= {om} |x2_i|, |v_i - v_L| <= {nu} |x1_i|")
    else:
        chk = Check(REFUTED, f"the derived interconnection does not have the structure used: remainder {rem}")
    return chk, om, nu


@dataclass(frozen=True)
class EnvelopeBound:
    """Robot i's envelope: exact rate, upper bounds (floats, inf on overflow) of K, log10 K, M_i, A_i, beta_i."""

    robot: int
    closed_loop_rate: str
    overshoot: float
    log10_overshoot: float
    x1_sup: float
    A: float
    beta: float

    @property
    def rate_float(self) -> float:
        return float(Fraction(self.closed_loop_rate))


def _upper(x: flint.arb) -> float:
    """An upper bound of x as a float (inf when it overflows); :func:`~formation_verify.arith.float_upper`."""
    return float_upper(x)


def envelope_rate(l1: Any, l2: Any) -> flint.fmpq:
    """The envelope's closed-loop rate ``min(l1, l2, f max(l1, l2))`` of one robot (exact)."""
    l1, l2 = arb_q(l1), arb_q(l2)
    return min(l1, l2, _FRACTION * max(l1, l2))


def arb_q(x: Any) -> flint.fmpq:
    """Rational text or fmpq as fmpq."""
    return x if isinstance(x, flint.fmpq) else parse_q(x)


def compose_envelopes(leaders: tuple[int, ...], order: tuple[int, ...], nominal: Mapping[int, LyapunovCertificate],
                      heading: Mapping[int, LyapunovCertificate], om: Mapping[int, Any], nu: Mapping[int, Any],
                      bv0: Any, rho: Any) -> tuple[EnvelopeBound, ...]:
    """The per-robot envelope of the module docstring, in ball arithmetic (upper bounds).

    ``om[i]``, ``nu[i]`` are rational upper bounds of the recursion gradients; ``bv0`` of
    sup|v_0|; ``rho`` the ball radius.  Returns one bound per robot, in robot order.
    """
    rho_a, bv0_a = arb_of(rho), arb_of(bv0)
    W: dict[int, flint.arb] = {0: flint.arb(0)}
    V: dict[int, flint.arb] = {0: flint.arb(0)}
    out: dict[int, EnvelopeBound] = {}
    for i in order:
        L = leaders[i - 1]
        nc, hc = nominal[i], heading[i]
        l1, l2 = parse_q(nc.rate), parse_q(hc.rate)
        pmin, pmax = arb_of(nc.pmin), arb_of(nc.pmax)
        kappa = pmax / pmin
        k2 = (arb_of(hc.pmax) / arb_of(hc.pmin)).sqrt()
        W[i] = W[L] + arb_of(om[i]) * k2 * rho_a / flint.arb(l2)
        A_i = kappa.sqrt() * W[i]
        big = max(l1, l2)
        lam = envelope_rate(l1, l2)
        gap = flint.arb(big - lam)
        beta = pmax.sqrt() * (bv0_a + V[L]) * k2
        eA = A_i.exp()
        a = eA * kappa.sqrt()
        b = eA * beta / (pmin.sqrt() * gap)
        s = a * a + b * b + k2 * k2
        det = a * k2
        K = ((s + (s * s - 4 * det * det).sqrt()) / 2).sqrt()
        M = rho_a * (a * a + b * b).sqrt()
        V[i] = V[L] + arb_of(nu[i]) * M
        logK = A_i / flint.arb(10).log() + ((K / eA).log() / flint.arb(10).log())
        out[i] = EnvelopeBound(i, q_str(lam), _upper(K), _upper(logK), _upper(M), _upper(A_i), _upper(beta))
    return tuple(out[i] for i in sorted(out))
