"""Certify a gain set: hypotheses, subsystem certificates, cascade envelope, robustness.

:func:`certify` checks, in order (the first failure is the ``reason``):

1. every gain positive (Propositions 3.1/3.2 assume ``c_ki > 0``), ``m_i, j_i > 0``;
2. zero heading offsets: with ``dth != 0`` the derived ``g(t, x)`` does not vanish at
   ``x2 = 0`` (A2 of Theorem 6.1 fails);
3. the bounds (19) of ``v_0, w_0, w_0'``;
4. PE (11) of ``w_0`` (:mod:`formation_verify.pe`);
5. exact Lyapunov certificates of the nominal subsystem (20)/(32) and of the heading
   subsystem (17b)/(30) for every distinct gain set (:mod:`formation_verify.lmi` proposes,
   :func:`formation_verify.exact.check_lyapunov` decides);
6. the interconnection structure used by the envelope, checked on the derivation
   (:func:`interconnection_structure`).

Route for the dynamic model: the paper's V (33) and Theorem 2.1 are not used (the proofs
show (33) fails unless C3 = I and no P with PB = C gives A^T P + P A < 0); the nominal
subsystem (32) is certified directly by a decay-rate LMI on the derived matrix.

Envelope (Theorem 6.1 made explicit, uniform on a ball)
-------------------------------------------------------
Let every robot's initial error satisfy ``|e_j(t0)| <= rho`` (``ball_radius``).  For robot
i with leader L: heading ``|x2_i(t)| <= k2_i e^{-l2_i (t-t0)} |x2_i(t0)|`` (certificate of
(17b)/(30), which are decoupled per robot); nominal certificate ``P_i(t)`` with rate
``l1_i``, ``pmin_i I <= P_i <= pmax_i I``, ``kappa_i = pmax_i / pmin_i``.  The derived
interconnection is (checked symbolically)
``g_i = (w_i - w_0) A1 x1_i + v_L h(e_ith)`` with ``|h(th)|^2 = 2 - 2 cos th <= th^2`` and
``|A1 x1| <= |x1|``; along the tree ``|w_i - w_0| <= sum_{j in path(i)} om_j |x2_j|`` and
``|v_L - v_0| <= sum_{j in path(L)} nu_j |x1_j|`` (``om, nu`` = gradient norms of the
one-step recursions (15)/(24)).  With ``r = |x1_i|_{P_i(t)}`` (upper Dini derivative):

    r' <= (-l1 + a(t)) r + b(t),  a(t) = sqrt(kappa_i) |w_i - w_0|,
    b(t) = sqrt(pmax_i) (b_v0 + Vsum_L) k2_i e^{-l2_i t} |x2_i(t0)|,

where ``Vsum_L = sum_{j in path(L)} nu_j M_j`` and ``M_j = sup_t |x1_j|`` (computed before,
in tree order).  ``int a <= A_i = sqrt(kappa_i) sum_{j in path(i)} om_j k2_j rho / l2_j``.
Comparison: ``r(t) <= e^{A_i} (e^{-l1 t} r(0) + beta_i |x2_i(0)| int_0^t e^{-l1 (t-s)} e^{-l2 s} ds)``,
and for ``l <= min(l1, l2)``, ``l < max(l1, l2)`` the integral is ``<= e^{-l t} / (max - l)``.
We take ``l = min(l1, l2, 0.95 max(l1, l2))``.  Then

    |x1_i(t)| <= e^{-l t} (a |x1_i(0)| + b |x2_i(0)|),  a = e^{A_i} sqrt(kappa_i),
    b = e^{A_i} beta_i / (sqrt(pmin_i) (max - l)),  |x2_i(t)| <= k2_i e^{-l t} |x2_i(0)|,

so ``|e_i(t)| <= K_i e^{-l (t - t0)} |e_i(t0)|`` with ``K_i = sigma_max([[a, b], [0, k2_i]])``,
and ``M_i = rho sqrt(a^2 + b^2)``.  K depends on rho (through ``A_i`` and ``M_j``), which is
why the envelope is stated on a ball (Theorem 6.1 as printed claims more).  All of this
is computed in ball arithmetic (upper bounds).

Robustness: an additive disturbance ``|delta| <= d`` on robot q's linear velocity enters
q's rows through ``E_F`` and its followers' rows through ``E_L(e_th)`` (derived from (13)
and (2)); the headings are unaffected, ``a, b -> 0``, so ``limsup |x1| <= sqrt(kappa) |E(0)|
d / l1`` for q and its followers, and 0 for every other robot.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from functools import lru_cache
from typing import Any, Mapping

import flint
import numpy as np
import sympy as sp

from formation_verify.certificate import Certificate, Hypothesis, LyapunovCertificate, RobotEnvelope
from formation_verify.claims import INCONCLUSIVE, REFUTED, VERIFIED, Check
from formation_verify.errors import SpecError
from formation_verify.exact import (arb_eval, ball_bounds, check_lyapunov, parse_q, q_str, rational_down,
                                    rational_up, segment_enclosures, to_rational)
from formation_verify.expr import T as t
from formation_verify.lmi import (family, floquet_rate, solve_constant, solve_periodic, solve_polytopic)
from formation_verify.pe import pe_constants, period_of, sup_bound
from formation_verify.spec import REQUIRED_GAINS, Spec

__all__ = ["CERTIFY_KEYS", "CertifyOptions", "options_from_spec", "interconnection_structure", "necessity_demo",
           "pe_curve_data",
           "disturbance_gains", "subsystem_certificate", "compose_envelopes", "certify", "render",
           "recheck", "simulate_errors"]

#: Keys accepted in the optional ``[certify]`` section of a spec.
CERTIFY_KEYS = ("ball_radius", "target_rate", "disturbance_robot", "disturbance_bound")
_LAMBDA_FRACTION = sp.Rational(95, 100)


@dataclass(frozen=True)
class CertifyOptions:
    """``[certify]`` settings: ball radius rho, target rate, disturbance (robot, bound)."""

    ball_radius: sp.Rational = sp.Integer(1)
    target_rate: sp.Rational = sp.Integer(0)
    disturbance_robot: int | None = 2
    disturbance_bound: sp.Rational = sp.Rational(1, 2)


def _number(value: Any, key: str, *, positive: bool) -> sp.Rational:
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise SpecError(key, f"expected a number, got {value!r}")
    try:
        q = sp.Rational(str(value))
    except (TypeError, ValueError):
        raise SpecError(key, f"expected a number, got {value!r}") from None
    if (positive and q <= 0) or q < 0:
        raise SpecError(key, f"expected a {'positive' if positive else 'non-negative'} number, got {value!r}")
    return q


def options_from_spec(spec: Spec) -> CertifyOptions:
    """Validate ``spec.extra["certify"]``; a bad key raises ``SpecError("certify.<key>", ...)``."""
    raw = dict(spec.extra.get("certify", {}))
    for key in raw:
        if key not in CERTIFY_KEYS:
            raise SpecError(f"certify.{key}", f"unknown key; expected one of {', '.join(CERTIFY_KEYS)}")
    opts = {}
    if "ball_radius" in raw:
        opts["ball_radius"] = _number(raw["ball_radius"], "certify.ball_radius", positive=True)
    if "target_rate" in raw:
        opts["target_rate"] = _number(raw["target_rate"], "certify.target_rate", positive=False)
    if "disturbance_bound" in raw:
        opts["disturbance_bound"] = _number(raw["disturbance_bound"], "certify.disturbance_bound", positive=False)
    if "disturbance_robot" in raw:
        r = raw["disturbance_robot"]
        if isinstance(r, bool) or not isinstance(r, int) or not 1 <= r <= spec.robots:
            raise SpecError("certify.disturbance_robot", f"expected a robot index in 1..{spec.robots}, got {r!r}")
        opts["disturbance_robot"] = r
    elif spec.robots < 2:
        opts["disturbance_robot"] = None
    return CertifyOptions(**opts)


# -- derived structure ----------------------------------------------------------------
@lru_cache(maxsize=None)
def interconnection_structure(model: str) -> tuple[Check, sp.Expr, sp.Expr]:
    """Check ``g_i = (w_i - w_0) A1 x1_i + v_L h(e_th)`` with ``|h|^2 = 2 - 2 cos e_th`` on the derivation.

    Returns the check and the pair gradient norms ``(om, nu)`` of ``w_i - w_L`` w.r.t. x2_i
    and of ``v_i - v_L`` w.r.t. x1_i, in the pair gain symbols ``c1..c6``.
    """
    from formation_verify.cascade import g_rows
    from formation_verify.symbolic.stacked import Stack, robot
    from formation_verify.symbolic.symbols import PAIR

    stack = Stack([0, 1], model, dth={1: sp.Integer(0), 2: sp.Integer(0)})
    r, lead = robot(2), robot(1)
    x1, x2 = sp.Matrix(stack.x1(2)), sp.Matrix(stack.x2(2))
    fam_A1 = sp.Matrix(family(model, "nominal", {g: 1 for g in ("c1", "c2", "c3", "c4", "c5", "c6")}).A1)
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


@lru_cache(maxsize=None)
def disturbance_gains(model: str) -> tuple[list[float], list[float]]:
    """Input columns (on x1) at ``e_th = 0`` of a velocity disturbance of the follower and of its leader.

    Derived from (13)/(2): ``e = R(th_F) (p_L - p_F - d)``; a disturbance ``delta`` on a
    robot's linear velocity moves it by ``delta (cos th, sin th)``.
    """
    from formation_verify.symbolic.pair import frame_rotation

    xL, yL, thL, xF, yF, thF, dx, dy = sp.symbols("xL yL thL xF yF thF dx dy", real=True)
    e = frame_rotation(thF) * sp.Matrix([xL - xF - dx, yL - yF - dy, thL - thF])
    EF = e.jacobian([xF, yF]) * sp.Matrix([sp.cos(thF), sp.sin(thF)])
    EL = e.jacobian([xL, yL]) * sp.Matrix([sp.cos(thL), sp.sin(thL)])
    at0 = {thL: thF}
    EF, EL = sp.simplify(EF.subs(at0)), sp.simplify(EL.subs(at0))
    cols = []
    for E in (EF, EL):
        ex, ey = float(E[0]), float(E[1])
        cols.append([ex, ey] if model == "kinematic" else [ex, 0.0, ey])
    return cols[0], cols[1]


# -- subsystem certificates -----------------------------------------------------------
def _matrix_text(M: sp.Matrix) -> list[list[str]]:
    return [[q_str(sp.Rational(x)) for x in row] for row in M.tolist()]


def _q_grid_down(x: sp.Expr) -> flint.fmpq:
    return flint.fmpq(int(sp.floor(x * 2**40)), 2**40)


def _q_grid_up(x: sp.Expr) -> flint.fmpq:
    return flint.fmpq(int(sp.ceiling(x * 2**40)), 2**40)


def _round(fam, cand, w0: sp.Expr, interval, period=None, segments=()) -> LyapunovCertificate:
    nodes = []
    for P in cand.nodes:
        n = P.shape[0]
        Q = [[to_rational(P[min(i, j), max(i, j)]) for j in range(n)] for i in range(n)]
        nodes.append([[q_str(x) for x in row] for row in Q])
    eig = [np.linalg.eigvalsh(P) for P in cand.nodes]
    pmin = rational_down(min(float(e.min()) for e in eig) * (1 - 1e-7))
    pmax = rational_up(max(float(e.max()) for e in eig) * (1 + 1e-7))
    return LyapunovCertificate(fam.model, fam.subsystem, fam.equation, cand.route,
                               {k: q_str(sp.Rational(v)) for k, v in fam.gains.items()},
                               _matrix_text(fam.A0), _matrix_text(fam.A1), q_str(rational_down(cand.rate)),
                               q_str(pmin), q_str(pmax), nodes, sp.sstr(w0),
                               [q_str(x) for x in interval], None if period is None else sp.sstr(period),
                               [[q_str(a), q_str(b)] for a, b in segments])


_CACHE: dict = {}


def subsystem_certificate(model: str, subsystem: str, gains: Mapping[str, Any],
                          w0: sp.Expr) -> tuple[LyapunovCertificate | None, str]:
    """An exactly re-checked certificate of (20)/(32) or (17b)/(30), or the reason there is none.

    Route: no w dependence or constant rational ``w_0`` -> (a); ``w_0`` enclosed in an interval
    excluding 0 -> (b) (also tried for periodic signals, the better one is kept); periodic
    ``w_0`` -> (c); anything else -> (d) ``pe-bound`` (:func:`_pe_bound_certificate`:
    conservative, kinematic (20) only, refused with the reason otherwise).
    """
    fam = family(model, subsystem, gains)
    key = (model, subsystem, tuple(sorted((k, str(v)) for k, v in fam.gains.items())),
           sp.srepr(w0) if fam.depends_on_w else "")
    if key in _CACHE:
        return _CACHE[key]
    candidates = []
    w0 = sp.sympify(w0)
    if not fam.depends_on_w:
        candidates.append((solve_constant(fam, 0.0), (flint.fmpq(0), flint.fmpq(0)), None, ()))
    elif not w0.has(t) and w0.is_Rational:
        q = flint.fmpq(int(w0.p), int(w0.q))
        candidates.append((solve_constant(fam, float(w0)), (q, q), None, ()))
    else:
        box = sp.sympify(w0).subs(t, sp.AccumBounds(0, sp.oo)) if w0.has(t) else sp.AccumBounds(w0, w0)
        if isinstance(box, sp.AccumBounds) and box.min.is_finite and box.max.is_finite and \
                (box.min.is_positive or box.max.is_negative):
            lo, hi = _q_grid_down(box.min), _q_grid_up(box.max)
            cand = solve_polytopic(fam, float(lo), float(hi))
            candidates.append((cand, (lo, hi), None, ()))
        period = period_of(w0, t) if w0.has(t) else None
        if period is not None:
            f = sp.lambdify(t, w0, "math")
            T = float(period)
            upper = floquet_rate(fam, f, T)
            store: dict = {}

            def enclose(N: int):
                store[N] = segment_enclosures(w0, period, N)
                return [(float(a), float(b)) for a, b in store[N]]

            cand = solve_periodic(fam, f, T, enclose, upper)
            if cand.found:
                candidates.append((cand, (flint.fmpq(0), flint.fmpq(0)), period, store[len(cand.nodes)]))
        if not candidates:
            out = _pe_bound_certificate(fam, w0)
            _CACHE[key] = out
            return out
    best, reason = None, "no candidate"
    for cand, interval, period, segments in candidates:
        if not cand.found:
            reason = f"solver could not certify {fam.equation} ({cand.route}): {cand.status}"
            continue
        cert = _round(fam, cand, w0, interval, period, segments)
        chk = check_lyapunov(cert)
        if not chk.holds:
            reason = f"exact re-check of {fam.equation} ({cand.route}) failed: {chk.evidence}"
            continue
        if best is None or cert.rate_float > best.rate_float:
            best = cert
    out = (best, "exact re-check passed" if best is not None else reason)
    _CACHE[key] = out
    return out


def _floor_q(x: flint.arb, digits: int = 12) -> flint.fmpq:
    lo = ball_bounds(x)[0]
    return flint.fmpq((lo * 10**digits).floor(), 10**digits)


def _ceil_q(x: flint.arb, digits: int = 12) -> flint.fmpq:
    hi = ball_bounds(x)[1]
    return flint.fmpq((hi * 10**digits).ceil(), 10**digits)


PE_BOUND_THEOREM = ("explicit UCO/PE decay bound for x' = [[-c, w], [-w, 0]] x (Theorem 2.1 structure, Q = 2c > 0), "
                    "proved in formation_verify.exact.pe_bound (method of Narendra & Annaswamy 1989; "
                    "Loria & Panteley, Systems & Control Letters 47 (2002) 13-24); conservative")


def _pe_bound_certificate(fam, w0: sp.Expr) -> tuple[LyapunovCertificate | None, str]:
    """Route (d): the conservative bound of :func:`formation_verify.exact.pe_bound`, or the reason for refusing.

    Used only when routes (a)-(c) do not apply.  Its hypotheses are checked here, in this
    order, and re-checked exactly by :func:`check_lyapunov`: (H1) the kinematic nominal
    structure (20) -- for the dynamic (32) Theorem 2.1's hypotheses fail (the proofs show
    no P with ``P B = C^T`` gives ``A^T P + P A < 0``: ``P = diag(1, 1/c3)`` gives only
    ``Q = diag(0, 2 c4 / c3) >= 0``), so (32) is refused on this route; (H2) the bounds (19);
    (H3) PE (11) with a validated lower bound over *all* t >= 0.
    """
    from formation_verify.exact import PE_BOUND_FRACTION, pe_bound
    from formation_verify.lmi import solve_pe_bound

    pre = f"route (d) pe-bound for w0 = {w0} (neither constant, sign-definite on t >= 0, nor periodic)"
    if fam.model != "kinematic" or fam.subsystem != "nominal":
        return None, (f"{pre}: refused for {fam.equation}: the explicit PE bound needs the Theorem 2.1 structure "
                      "A^T P + P A = -Q < 0 with P B = C^T, and for the dynamic model no such P exists "
                      "(P = diag(1, 1/c3) gives only Q = diag(0, 2 c4/c3) >= 0; Theorem 2.1's hypotheses fail "
                      "for (32), as the proofs show)")
    pe = pe_constants(w0, t)
    if not pe.check.holds:
        return None, f"{pre}: PE (11) not validated over all t >= 0: {pe.check.evidence}"
    chk_w, bw = sup_bound(w0, t, label="w0")
    chk_d, bd = sup_bound(sp.diff(w0, t), t, label="w0'")
    if not (chk_w.holds and chk_d.holds):
        return None, f"{pre}: bounds (19) not established: {chk_w.evidence}; {chk_d.evidence}"
    c = fam.A0[0, 0] * -1
    bw_q, bd_q = _rational_upper(bw), _rational_upper(bd)
    mu_q = ball_bounds(arb_eval(pe.mu, flint.arb(0)))[0]
    T_arb = arb_eval(pe.T, flint.arb(0))
    delta, a, _ = solve_pe_bound(float(c), float(mu_q), float(pe.T), float(bw_q), float(bd_q))
    delta_q, a_q = rational_down(delta, 6), rational_down(a, 6)
    c_q = flint.fmpq(int(sp.Rational(c).p), int(sp.Rational(c).q))
    try:
        got = pe_bound(c_q, mu_q, T_arb, bw_q, bd_q, delta_q, a_q, PE_BOUND_FRACTION)
    except ValueError as err:
        return None, f"{pre}: {err}"
    data = {"mu": q_str(mu_q), "T": sp.sstr(pe.T), "bw": q_str(bw_q), "bd": q_str(bd_q), "delta": q_str(delta_q),
            "a": q_str(a_q), "fraction": q_str(PE_BOUND_FRACTION), "lambda": q_str(_floor_q(got["lambda"])),
            "k": q_str(_ceil_q(got["k"])), "pe_method": pe.method, "conservative": True,
            "theorem": PE_BOUND_THEOREM}
    cert = LyapunovCertificate(fam.model, fam.subsystem, fam.equation, "pe-bound",
                               {k: q_str(sp.Rational(v)) for k, v in fam.gains.items()},
                               _matrix_text(fam.A0), _matrix_text(fam.A1), q_str(_floor_q(got["lambda_prime"])),
                               q_str(_floor_q(got["pmin"])), q_str(_ceil_q(got["pmax"])), [], sp.sstr(w0),
                               ["0", "0"], None, [], data)
    chk = check_lyapunov(cert)
    if not chk.holds:
        return None, f"{pre}: exact re-check failed: {chk.evidence}"
    return cert, f"{pre}: conservative bound, exact re-check passed"


# -- composition ------------------------------------------------------------------------
def _arb(q: Any) -> flint.arb:
    return flint.arb(q if isinstance(q, flint.fmpq) else parse_q(q))


def _upper(x: flint.arb) -> float:
    """An upper bound of x as a float (inf when it overflows)."""
    if not x.is_finite():
        return math.inf
    try:
        return float(ball_bounds(x)[1]) * (1 + 2.0**-50)
    except OverflowError:
        return math.inf


def compose_envelopes(leaders: tuple[int, ...], order: tuple[int, ...], nominal: Mapping[int, LyapunovCertificate],
                      heading: Mapping[int, LyapunovCertificate], om: Mapping[int, Any], nu: Mapping[int, Any],
                      bv0: Any, rho: Any) -> list[dict]:
    """The per-robot envelope of the module docstring, in ball arithmetic (upper bounds).

    ``om[i]``, ``nu[i]`` are rational upper bounds of the recursion gradients; ``bv0`` of
    sup|v_0|; ``rho`` the ball radius.  Returns one dict per robot (1-based order).
    """
    rho_a, bv0_a = _arb(rho), _arb(bv0)
    W: dict[int, flint.arb] = {0: flint.arb(0)}
    V: dict[int, flint.arb] = {0: flint.arb(0)}
    out: dict[int, dict] = {}
    for i in order:
        L = leaders[i - 1]
        nc, hc = nominal[i], heading[i]
        l1, l2 = parse_q(nc.rate), parse_q(hc.rate)
        pmin, pmax = _arb(nc.pmin), _arb(nc.pmax)
        kappa = pmax / pmin
        k2 = (_arb(hc.pmax) / _arb(hc.pmin)).sqrt()
        W[i] = W[L] + _arb(om[i]) * k2 * rho_a / flint.arb(l2)
        A_i = kappa.sqrt() * W[i]
        big = max(l1, l2)
        lam = min(l1, l2, flint.fmpq(95, 100) * big)
        gap = flint.arb(big - lam)
        beta = pmax.sqrt() * (bv0_a + V[L]) * k2
        eA = A_i.exp()
        a = eA * kappa.sqrt()
        b = eA * beta / (pmin.sqrt() * gap)
        s = a * a + b * b + k2 * k2
        det = a * k2
        K = ((s + (s * s - 4 * det * det).sqrt()) / 2).sqrt()
        M = rho_a * (a * a + b * b).sqrt()
        V[i] = V[L] + _arb(nu[i]) * M
        logK = A_i / flint.arb(10).log() + ((K / eA).log() / flint.arb(10).log())
        out[i] = {"robot": i, "closed_loop_rate": q_str(lam), "overshoot": _upper(K),
                  "log10_overshoot": _upper(logK), "x1_sup": _upper(M), "A": _upper(A_i), "beta": _upper(beta)}
    return [out[i] for i in sorted(out)]


def _rational_upper(expr: sp.Expr) -> flint.fmpq:
    return ball_bounds(arb_eval(sp.sympify(expr), flint.arb(0)))[1]


# -- certify -------------------------------------------------------------------------
def _hyp(name: str, eq: str, chk: Check) -> Hypothesis:
    return Hypothesis(name, eq, chk.verdict, chk.evidence)


def _not_certified(spec: Spec, hyps: list, reason: str, **kw) -> Certificate:
    return Certificate(False, spec.model, spec.robots, spec.reference.as_dict(), reason,
                       [h.__dict__ for h in hyps], kw.pop("pe", {}), kw.pop("bounds", {}), **kw)


def certify(spec: Spec, options: CertifyOptions | None = None, *, necessity: bool | None = None,
            pe_curve: bool = False) -> Certificate:
    """Certify the closed loop of ``spec`` (see the module docstring); never raises for a failed hypothesis.

    ``necessity``: attach :func:`necessity_demo` (True: always; None: only when refusing because
    the reference is not PE; False: never).  ``pe_curve``: attach the mu(T) curve
    (:func:`pe_curve_data`) as ``pe["curve"]``.
    """
    cert = _certify(spec, options)
    pe_refuted = any(h["name"] == "w0 persistently exciting" and h["verdict"] == REFUTED for h in cert.hypotheses)
    if necessity or (necessity is None and pe_refuted):
        cert.necessity = necessity_demo(spec)
    if pe_curve:
        cert.pe = dict(cert.pe)
        cert.pe["curve"], cert.pe["curve_note"] = pe_curve_data(spec.reference.w0_expr, refuted=pe_refuted)
    return cert


#: Horizon and step of the necessity demonstration.
NECESSITY_T_END, NECESSITY_DT = 20.0, 0.1


def necessity_demo(spec: Spec, t_end: float = NECESSITY_T_END, dt: float = NECESSITY_DT) -> dict:
    """The paper's "only if", numerically: robot 1 starts with a lateral error ``e_y = 1`` (all else 0).

    With a reference that is not PE the nominal lateral error need not converge: for
    ``w0 = 0`` and ``e_th = 0``, (8) gives ``e_y' = -w0 e_x = 0``, so ``e_y`` stays at 1; for
    ``exp(-t)`` it settles at a non-zero value.  This is a simulation (the numeric layer,
    :func:`simulate_errors`), an illustration and not a proof; the refusal itself rests on
    the PE analysis.
    """
    ns = 3 if spec.model == "kinematic" else 5
    e0 = np.zeros((spec.robots, ns))
    e0[0, 1] = 1.0
    out = {"robot": 1, "component": "e_y", "e0": e0[0].tolist(), "t_end": t_end, "w0": spec.reference.as_dict()["w0"],
           "note": "numeric illustration of the 'only if' of Propositions 3.1/3.2 (simulation, not a proof)"}
    try:
        times, E = simulate_errors(spec, e0, t_end, dt=dt)
    except Exception as err:  # noqa: BLE001 -- a demonstration must never break certify
        out["error"] = f"simulation failed: {err}"
        return out
    n0, n1 = float(np.linalg.norm(E[0, 0])), float(np.linalg.norm(E[-1, 0]))
    half = len(times) // 2
    out.update({"e_y": [float(E[0, 0, 1]), float(E[-1, 0, 1])], "norm": [n0, n1],
                "norm_second_half_min": float(np.min(np.linalg.norm(E[half:, 0], axis=1))),
                "converged": bool(n1 <= 1e-3 * n0)})
    return out


def pe_curve_data(w0: sp.Expr, *, refuted: bool = False) -> tuple[list[dict] | None, str]:
    """The mu(T) curve for the JSON and ``--pe-curve``: ``([{"T", "mu", "exact"}], note)``.

    Periodic / constant ``w0``: :func:`formation_verify.pe.mu_curve` (exact at multiples of
    the period, validated lower bounds elsewhere); a trigonometric polynomial: the torus
    lower bound.  A reference refuted as not PE has ``mu(T) = 0`` for every T (that is what
    each refutation proves), reported exactly.  Otherwise ``(None, why)``.
    """
    from formation_verify.pe import mu_curve

    w0 = sp.sympify(w0)
    if refuted:
        return [{"T": float(T), "mu": 0.0, "exact": True} for T in (0.5, 1, 2, 4, 8, 16, 32)], \
            "not PE: inf_t int_t^(t+T) w0^2 = 0 for every T (the refutation)"
    try:
        Ts = None if w0.has(t) else [sp.Rational(k, 4) for k in range(1, 17)]
        curve = mu_curve(w0, t, Ts)
    except (ValueError, NotImplementedError) as err:
        return None, f"no mu(T) curve: {err}"
    return curve, "mu(T) = inf_t int_t^(t+T) w0^2: exact points, elsewhere validated lower bounds"


def _certify(spec: Spec, options: CertifyOptions | None = None) -> Certificate:
    opts = options or options_from_spec(spec)
    model, n, g = spec.model, spec.robots, spec.gains
    prop = "Proposition 3.1" if model == "kinematic" else "Proposition 3.2"
    hyps: list[Hypothesis] = []
    # 1. gains
    names = REQUIRED_GAINS[model] + (("m", "j") if model == "dynamic" else ())
    bad = [(name, i, g.of(name, i)) for name in names for i in range(1, n + 1)
           if not (sp.sympify(g.of(name, i)).is_positive or float(g.of(name, i)) > 0)]
    if bad:
        name, i, v = bad[0]
        chk = Check(REFUTED, f"gain {name} of robot {i} is {v} <= 0 ({prop} needs positive gains)")
        hyps.append(_hyp("gains positive", prop, chk))
        return _not_certified(spec, hyps, f"non-positive gain: gains.{name}[{i - 1}] = {v}")
    hyps.append(_hyp("gains positive", prop, Check(VERIFIED, f"all of {', '.join(names)} > 0 for every robot")))
    # 2. heading offsets
    dth = [i for i in range(1, n + 1) if spec.formation.offset(i)[2] != 0]
    if dth:
        chk = Check(REFUTED, f"robot {dth[0]} has heading offset dth = {spec.formation.offset(dth[0])[2]}: the derived "
                             "g(t, x) contains v_L (cos(dth + e_th) - 1), which does not vanish at x2 = 0")
        hyps.append(_hyp("A2: g(t, x)|x2=0 = 0", "(38)", chk))
        return _not_certified(spec, hyps, f"heading offset of robot {dth[0]} is non-zero (A2 fails)")
    # 3. bounds (19)
    w0, v0 = spec.reference.w0_expr, spec.reference.v0_expr
    parts = {"v0": sup_bound(v0, t, label="v0"), "w0": sup_bound(w0, t, label="w0"),
             "w0_dot": sup_bound(sp.diff(w0, t), t, label="w0'")}
    bounds = {k: (None if b is None else sp.sstr(b)) for k, (_, b) in parts.items()}
    for k, (chk, _) in parts.items():
        hyps.append(_hyp(f"sup|{k}| < oo", "(19)", chk))
        if not chk.holds:
            why = "unbounded reference" if chk.verdict == REFUTED else "reference bound not established"
            return _not_certified(spec, hyps, f"{why}: {chk.evidence}", bounds=bounds)
    # 4. PE
    pe = pe_constants(w0, t)
    pe_json = {"mu": None if pe.mu is None else sp.sstr(pe.mu), "T": None if pe.T is None else sp.sstr(pe.T),
               "mu_float": None if pe.mu is None else float(pe.mu), "T_float": None if pe.T is None else float(pe.T),
               "exact": pe.exact, "method": pe.method}
    hyps.append(_hyp("w0 persistently exciting", "(11)", pe.check))
    if not pe.check.holds:
        why = "reference not PE" if pe.check.verdict == REFUTED else "PE of the reference not decided"
        return _not_certified(spec, hyps, f"{why}: {pe.check.evidence}", pe=pe_json, bounds=bounds)
    # 5. interconnection structure
    chk, om_expr, nu_expr = interconnection_structure(model)
    hyps.append(_hyp("interconnection bound", "(20)/(32), (38)", chk))
    if not chk.holds:
        return _not_certified(spec, hyps, "interconnection structure", pe=pe_json, bounds=bounds)
    # 6. subsystem certificates, shared between robots with equal gains
    lyap: dict[str, LyapunovCertificate] = {}
    ids: dict[tuple, str] = {}
    per: dict[str, dict[int, LyapunovCertificate]] = {"nominal": {}, "heading": {}}
    per_id: dict[str, dict[int, str]] = {"nominal": {}, "heading": {}}
    from formation_verify.symbolic.symbols import PAIR
    om, nu = {}, {}
    for i in range(1, n + 1):
        gi = {name: g.of(name, i) for name in REQUIRED_GAINS[model]}
        sub = {PAIR.gains[k]: v for k, v in gi.items()}
        om[i] = _rational_upper(om_expr.xreplace(sub))
        nu[i] = _rational_upper(nu_expr.xreplace(sub))
        for subsystem in ("nominal", "heading"):
            fam = family(model, subsystem, gi)
            k = (subsystem, tuple(sorted(fam.gains.items())))
            if k not in ids:
                cert, why = subsystem_certificate(model, subsystem, gi, w0)
                eq = fam.equation
                if cert is None:
                    hyps.append(_hyp(f"{subsystem} subsystem exponentially stable", eq, Check(INCONCLUSIVE, why)))
                    lead = "no certificate" if why.startswith("route (d)") else "solver could not certify"
                    return _not_certified(spec, hyps, f"{lead} {eq} for robot {i}: {why}",
                                          pe=pe_json, bounds=bounds)
                ids[k] = f"{subsystem}-{len([x for x in ids if x[0] == subsystem]) + 1}"
                lyap[ids[k]] = cert
                note = (" (CONSERVATIVE: explicit PE bound, far below the true rate; " + PE_BOUND_THEOREM + ")"
                        if cert.route == "pe-bound" else "")
                hyps.append(_hyp(f"{subsystem} subsystem {ids[k]} exponentially stable", eq,
                                 Check(VERIFIED, f"route {cert.route}: rate {float(Fraction(cert.rate)):.6g}, "
                                                 f"k = {cert.overshoot:.4g}; exact re-check passed{note}")))
            per[subsystem][i] = lyap[ids[k]]
            per_id[subsystem][i] = ids[k]
    # 7. envelope
    bv0 = _rational_upper(parts["v0"][1])
    env = compose_envelopes(spec.formation.leaders, spec.formation.order, per["nominal"], per["heading"],
                            om, nu, bv0, q_str(flint.fmpq(int(opts.ball_radius.p), int(opts.ball_radius.q))))
    # 8. robustness
    EF, EL = disturbance_gains(model)
    d = opts.disturbance_bound
    q = opts.disturbance_robot
    robots = []
    for e in env:
        i = e["robot"]
        nc = per["nominal"][i]
        col = EF if i == q else (EL if q is not None and spec.formation.leaders[i - 1] == q else None)
        ub = 0.0 if col is None or q is None else float(
            math.sqrt(float(Fraction(nc.pmax) / Fraction(nc.pmin))) * float(np.linalg.norm(col)) * float(d)
            / nc.rate_float) * (1 + 1e-12)
        robots.append(RobotEnvelope(i, per_id["nominal"][i], per_id["heading"][i], nc.rate_float,
                                    per["heading"][i].rate_float, float(Fraction(e["closed_loop_rate"])),
                                    e["overshoot"], e["log10_overshoot"], e["x1_sup"], ub))
    cl = min(r.closed_loop_rate for r in robots)
    worst = max(robots, key=lambda r: r.log10_overshoot)
    target = float(opts.target_rate)
    margins = {"target_rate": target, "rate_margin": cl - target,
               "nominal_fraction_of_true": None}
    hyps.append(_hyp("cascade envelope", "Theorem 6.1", Check(
        VERIFIED, f"|e_i(t)| <= K_i e^(-lambda_i (t-t0)) |e_i(t0)| for max_j |e_j(t0)| <= {opts.ball_radius}; "
                  f"min lambda = {cl:.6g}, max log10 K = {worst.log10_overshoot:.4g}")))
    certified = cl > 0 and cl >= target
    reason = None if certified else f"certified closed-loop rate {cl:.6g} is below the target {target:.6g}"
    if target > 0:
        hyps.append(_hyp("rate >= target", "[certify].target_rate",
                         Check(VERIFIED if certified else REFUTED, f"{cl:.6g} vs target {target:.6g}")))
    robust = {"robot": q, "bound": float(d), "ultimate_bounds": {str(r.robot): r.ultimate_bound for r in robots},
              "note": "limsup of |x1_i| for |delta| <= bound on robot q's linear velocity; headings unaffected"}
    return Certificate(
        certified, model, n, spec.reference.as_dict(), reason, [h.__dict__ for h in hyps], pe_json, bounds,
        nominal_rate=min(r.nominal_rate for r in robots), heading_rate=min(r.heading_rate for r in robots),
        closed_loop_rate=cl, overshoot=worst.overshoot, log10_overshoot=worst.log10_overshoot,
        ball_radius=sp.sstr(opts.ball_radius), route=", ".join(sorted({c.route for c in lyap.values()})),
        per_robot=[r.__dict__ for r in robots], lyapunov=lyap, robustness=robust, margins=margins,
        conservative=any(c.route == "pe-bound" for c in lyap.values()),
        composition={"bv0": q_str(bv0), "om": {str(i): q_str(v) for i, v in om.items()},
                     "nu": {str(i): q_str(v) for i, v in nu.items()}, "leaders": list(spec.formation.leaders)},
        gains={name: [sp.sstr(v) for v in g[name]] for name in g.names})


# -- re-check of a saved certificate ---------------------------------------------------
def recheck(cert: Certificate) -> tuple[bool, list[str]]:
    """Re-check a saved certificate without any solver; returns (ok, messages)."""
    from formation_verify.expr import parse_expression

    msgs: list[str] = []
    if not cert.certified:
        return False, [f"the certificate says not certified: {cert.reason}"]
    ok = True
    for key, lc in cert.lyapunov.items():
        try:
            chk = check_lyapunov(lc)
        except (ValueError, TypeError, ZeroDivisionError) as err:
            chk = Check(REFUTED, f"malformed: {err}")
        msgs.append(f"{key}: {chk.verdict}: {chk.evidence}")
        ok &= chk.holds
        if lc.w0 != sp.sstr(parse_expression(cert.reference["w0"], key="reference.w0")) and lc.subsystem == "nominal":
            msgs.append(f"{key}: w0 of the certificate differs from the reference")
            ok = False
    if not ok:
        return False, msgs
    try:
        comp = cert.composition
        leaders = tuple(int(x) for x in comp["leaders"])
        n = len(leaders)
        v0 = parse_expression(cert.reference["v0"], key="reference.v0")
        chk, b = sup_bound(v0, t, label="v0")
        if not chk.holds or _rational_upper(b) > parse_q(comp["bv0"]):
            return False, msgs + ["sup|v0| bound of the composition is not valid"]
        chk_s, om_expr, nu_expr = interconnection_structure(cert.model)
        from formation_verify.symbolic.symbols import PAIR
        om, nu = {}, {}
        for i in range(1, n + 1):
            sub = {PAIR.gains[k]: sp.Rational(cert.gains[k][i - 1]) for k in REQUIRED_GAINS[cert.model]}
            om[i], nu[i] = _rational_upper(om_expr.xreplace(sub)), _rational_upper(nu_expr.xreplace(sub))
            if om[i] > parse_q(comp["om"][str(i)]) or nu[i] > parse_q(comp["nu"][str(i)]):
                return False, msgs + [f"robot {i}: recursion gradient bounds are not valid"]
        nominal = {}
        heading = {}
        for r in cert.per_robot:
            i = int(r["robot"])
            nominal[i], heading[i] = cert.lyapunov[r["nominal"]], cert.lyapunov[r["heading"]]
            gi = {k: sp.Rational(cert.gains[k][i - 1]) for k in REQUIRED_GAINS[cert.model]}
            for lc in (nominal[i], heading[i]):
                want = {k: sp.Rational(v) for k, v in family(cert.model, lc.subsystem, gi).gains.items()}
                if {k: sp.Rational(v) for k, v in lc.gains.items()} != want:
                    return False, msgs + [f"robot {i}: certificate {lc.subsystem} is for other gains"]
        from formation_verify.spec import Formation
        order = Formation(leaders, tuple((0, 0, 0) for _ in leaders)).order
        env = compose_envelopes(leaders, order, nominal, heading, om, nu, comp["bv0"], cert.ball_radius)
    except (KeyError, ValueError, TypeError, ZeroDivisionError) as err:
        return False, msgs + [f"malformed composition data: {err}"]
    for e, r in zip(env, sorted(cert.per_robot, key=lambda r: r["robot"])):
        lam = float(Fraction(e["closed_loop_rate"]))
        if r["closed_loop_rate"] is None or r["closed_loop_rate"] > lam * (1 + 1e-12):
            return False, msgs + [f"robot {e['robot']}: stated rate {r['closed_loop_rate']} exceeds the recomputed {lam}"]
        if r["log10_overshoot"] is None or r["log10_overshoot"] < e["log10_overshoot"] * (1 - 1e-12) - 1e-12:
            return False, msgs + [f"robot {e['robot']}: stated log10 K {r['log10_overshoot']} is below the "
                                  f"recomputed {e['log10_overshoot']}"]
    cl = min(float(Fraction(e["closed_loop_rate"])) for e in env)
    if cert.closed_loop_rate is None or cert.closed_loop_rate > cl * (1 + 1e-12):
        return False, msgs + [f"stated closed-loop rate {cert.closed_loop_rate} exceeds the recomputed {cl}"]
    nom = min(cert.lyapunov[r["nominal"]].rate_float for r in cert.per_robot)
    head = min(cert.lyapunov[r["heading"]].rate_float for r in cert.per_robot)
    if cert.nominal_rate > nom * (1 + 1e-12) or cert.heading_rate > head * (1 + 1e-12):
        return False, msgs + ["stated nominal/heading rate exceeds the certificates'"]
    msgs.append(f"envelope recomputed: closed-loop rate {cl:.6g}, max log10 K "
                f"{max(e['log10_overshoot'] for e in env):.4g}")
    return True, msgs


# -- text ------------------------------------------------------------------------------
def render(cert: Certificate) -> str:
    """The readable certificate printed by ``formation-verify certify``."""
    lines = [f"== {cert.model} model, {cert.robots} robot(s), v0 = {cert.reference['v0']}, "
             f"w0 = {cert.reference['w0']} ==", "hypotheses:"]
    for h in cert.hypotheses:
        lines.append(f"  [{h['verdict']:>12}] {h['name']} {h['equations']}: {h['evidence']}")
    if cert.bounds:
        lines.append("bounds (19): " + ", ".join(f"sup|{k}| <= {v}" for k, v in cert.bounds.items()))
    if cert.pe:
        lines.append(f"PE (11): mu = {cert.pe.get('mu')}, T = {cert.pe.get('T')} "
                     f"({'exact' if cert.pe.get('exact') else 'lower bound'}, {cert.pe.get('method')})")
    if cert.certified or cert.closed_loop_rate is not None:
        lines.append(f"rates: nominal {cert.nominal_rate:.6g}, heading {cert.heading_rate:.6g}, "
                     f"closed loop {cert.closed_loop_rate:.6g} (route {cert.route})")
        if cert.conservative:
            lines.append("CONSERVATIVE: route pe-bound (d) -- an explicit bound from the PE constants (mu, T) and "
                         "(19), valid but typically orders of magnitude below the true rate")
        k = "inf" if cert.overshoot is None else f"{cert.overshoot:.4g}"
        lines.append(f"envelope: |e_i(t)| <= K e^(-lambda (t-t0)) |e_i(t0)| on the ball |e_j(t0)| <= "
                     f"{cert.ball_radius}: K = {k} (log10 K = {cert.log10_overshoot:.4g})")
        if len(cert.per_robot) <= 10:
            for r in cert.per_robot:
                kk = "inf" if r["overshoot"] is None else f"{r['overshoot']:.4g}"
                lines.append(f"  robot {r['robot']}: nominal {r['nominal_rate']:.6g}, heading {r['heading_rate']:.6g}, "
                             f"closed loop {r['closed_loop_rate']:.6g}, K = {kk}")
        rb = cert.robustness
        if rb.get("robot"):
            ub = {k: v for k, v in rb["ultimate_bounds"].items() if v}
            lines.append(f"robustness: |delta| <= {rb['bound']} on robot {rb['robot']}'s velocity: ultimate bound "
                         + ", ".join(f"R{k} {v:.4g} m" for k, v in ub.items()) + " (others 0)")
        m = cert.margins
        lines.append(f"margins: closed-loop rate - target = {m.get('rate_margin', 0):.6g}")
    nec = cert.necessity
    if nec:
        if "error" in nec:
            lines.append(f"necessity (numeric): {nec['error']}")
        else:
            verdict = "converges" if nec["converged"] else "does NOT converge"
            lines.append(f"necessity (simulation, not a proof): w0 = {nec['w0']}, robot 1 from e_y = 1: "
                         f"e_y(0) = {nec['e_y'][0]:.4g}, e_y({nec['t_end']:g}) = {nec['e_y'][1]:.4g}, "
                         f"|e_1| {nec['norm'][0]:.4g} -> {nec['norm'][1]:.4g}: {verdict}")
    if cert.pe and cert.pe.get("curve"):
        pts = ", ".join(f"mu({c['T']:.3g}) {'=' if c['exact'] else '>='} {c['mu']:.4g}" for c in cert.pe["curve"][:6])
        lines.append(f"mu(T) curve ({len(cert.pe['curve'])} points): {pts}, ...")
    lines.append("CERTIFIED" if cert.certified else f"NOT CERTIFIED: {cert.reason}")
    return "\n".join(lines) + "\n"


# -- simulation in error coordinates (Monte Carlo envelope and robustness comparisons) ---
def simulate_errors(spec: Spec, e0: np.ndarray, t_end: float, *, dt: float = 0.02,
                    disturbance: Any = None, t0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Integrate every robot's closed-loop error dynamics (16)/(27) through the numeric layer.

    ``e0`` has one row per robot (3 or 5 errors, the order of
    :func:`formation_verify.numeric.kinematic_error_function` / ``dynamic_error_function``).
    ``disturbance(t) -> array(n)`` is an additive disturbance on each robot's linear
    velocity, held constant over each step ``dt``; it enters robot i's rows through the
    derived columns ``E_F`` and its followers' through ``E_L(e_th)``.
    Returns ``(times, errors)`` with ``errors[k, i, :]``.
    """
    import casadi as ca

    from formation_verify import numeric
    from formation_verify.numeric import to_casadi
    from formation_verify.symbolic import pair as _pair
    from formation_verify.symbolic.symbols import PAIR

    model, n = spec.model, spec.robots
    f = numeric.kinematic_error_function() if model == "kinematic" else numeric.dynamic_error_function()
    ns = 3 if model == "kinematic" else 5
    gnames = ("c1", "c2") if model == "kinematic" else ("c3", "c4", "c5", "c6")
    tt = ca.SX.sym("t")
    x = ca.SX.sym("x", n * ns)
    d = ca.SX.sym("d", n)
    mapping = {t: tt}
    v0 = to_casadi(spec.reference.v0_expr, mapping) if spec.reference.v0_expr.has(t) else float(spec.reference.v0_expr)
    w0 = to_casadi(spec.reference.w0_expr, mapping) if spec.reference.w0_expr.has(t) else float(spec.reference.w0_expr)
    if model == "kinematic":
        ctl = _pair.kinematic_controller()
        vel = {"v": ctl[PAIR.v], "w": ctl[PAIR.w]}
    else:
        vel = {"v": PAIR.vL + PAIR.e_v, "w": PAIR.wL + PAIR.e_w}  # (24)
    state_syms = PAIR.kinematic_state if model == "kinematic" else PAIR.dynamic_state
    EF, EL = _disturbance_columns()
    vw: dict[int, tuple[Any, Any]] = {0: (v0, w0)}
    rhs = [None] * n
    for i in spec.formation.order:
        L = spec.formation.leaders[i - 1]
        e = x[(i - 1) * ns: i * ns]
        gains = ca.DM([float(spec.gains.of(g, i)) for g in gnames])
        dth = float(spec.formation.offset(i)[2])
        vL, wL = vw[L]
        edot = f(e, ca.vertcat(vL, wL), gains, dth)
        m = {s: e[k] for k, s in enumerate(state_syms)}
        m.update({PAIR.vL: vL, PAIR.wL: wL, PAIR.c1: gains[0], PAIR.c2: gains[1] if ns == 3 else 0,
                  PAIR.dth: dth})
        col_f = ca.vertcat(*[to_casadi(sp.sympify(c), m) if sp.sympify(c).free_symbols else float(c) for c in EF])
        col_l = ca.vertcat(*[to_casadi(sp.sympify(c), m) if sp.sympify(c).free_symbols else float(c) for c in EL])
        pad = lambda c: ca.vertcat(c[0], c[1], *([0] * (ns - 2)))  # noqa: E731  rows (e_x, e_y, 0...)
        edot = edot + pad(col_f) * d[i - 1] + (pad(col_l) * d[L - 1] if L > 0 else 0)
        rhs[i - 1] = edot
        vw[i] = (to_casadi(vel["v"], m), to_casadi(vel["w"], m))
    ode = ca.vertcat(*rhs)
    steps = int(round((t_end - t0) / dt))
    grid = t0 + dt * np.arange(steps + 1)
    F = ca.integrator("F", "cvodes", {"x": x, "p": d, "t": tt, "ode": ode}, 0.0, dt,
                      {"abstol": 1e-10, "reltol": 1e-9})  # time-invariant reference: one step function
    out = np.zeros((steps + 1, n, ns))
    xk = np.asarray(e0, dtype=float).reshape(n * ns)
    out[0] = xk.reshape(n, ns)
    if disturbance is None and _needs_time(spec):
        # time-varying reference, no disturbance: one integrator with an output grid
        Fg = ca.integrator("F", "cvodes", {"x": x, "p": d, "t": tt, "ode": ode}, float(grid[0]), list(grid[1:]),
                           {"abstol": 1e-10, "reltol": 1e-9})
        xs = np.asarray(Fg(x0=xk, p=np.zeros(n))["xf"])
        out[1:] = xs.T.reshape(steps, n, ns)
        return grid, out
    for k in range(steps):
        dk = np.zeros(n) if disturbance is None else np.asarray(disturbance(grid[k]), dtype=float)
        Fk = ca.integrator("F", "cvodes", {"x": x, "p": d, "t": tt, "ode": ode}, float(grid[k]), float(grid[k + 1]),
                           {"abstol": 1e-10, "reltol": 1e-9}) if _needs_time(spec) else F
        xk = np.asarray(Fk(x0=xk, p=dk)["xf"]).ravel()
        out[k + 1] = xk.reshape(n, ns)
    return grid, out


def _needs_time(spec: Spec) -> bool:
    return spec.reference.v0_expr.has(t) or spec.reference.w0_expr.has(t)


@lru_cache(maxsize=None)
def _disturbance_columns() -> tuple[list[sp.Expr], list[sp.Expr]]:
    """E_F, E_L(e_th) on (e_x, e_y) in the pair symbols, derived from (13)/(2) (see :func:`disturbance_gains`)."""
    from formation_verify.symbolic.pair import frame_rotation
    from formation_verify.symbolic.symbols import PAIR

    xL, yL, thL, xF, yF, thF, dx, dy = sp.symbols("xL yL thL xF yF thF dx dy", real=True)
    e = frame_rotation(thF) * sp.Matrix([xL - xF - dx, yL - yF - dy, thL - thF])
    EF = e.jacobian([xF, yF]) * sp.Matrix([sp.cos(thF), sp.sin(thF)])
    EL = e.jacobian([xL, yL]) * sp.Matrix([sp.cos(thL), sp.sin(thL)])
    sub = {thL: thF + PAIR.e_th + PAIR.dth}
    EF, EL = sp.simplify(EF.subs(sub)), sp.simplify(EL.subs(sub))
    return [EF[0], EF[1]], [EL[0], EL[1]]
