"""Route ``torus-step``: quasi-periodic ``w_0`` on the 2-torus with a discrete-step decay condition per cell.

Setting and grid as route (e) (:mod:`~formation_verify.certification.routes.torus`): ``w_0(t) =
W(om1 s, phi + om2 s)``, flow-aligned coordinates ``(s, phi)`` in ``[0, T1) x [0, 2 pi)``, nodes
``P_{a,j}`` at ``s_a = a h`` (a = 0..N_s, ``h = T1 / N_s``; row N_s holds the separate nodes R at
``s = T1``) and ``phi_j = j k`` (``k = 2 pi / N_phi``, periodic in j), linear in phi between the lines.
Route (e) asks the derivative of P along the flow to satisfy the decay condition; for the dynamic
model (32) the converse P is so ill-conditioned and curved along the flow that the interpolation
error of that derivative swamps the margin (30 % .. 88 % of the exponent, docs/certify.md).  This
route interpolates nothing along the flow.

Soundness.  (i) *Inside a cell* ``[s_a, s_{a+1}] x [phi_j, phi_{j+1}]``, on the flow line
``phi = phi_j + eta k`` (phi is constant along the flow), let ``Phi(s', s)`` be the transition
matrix of ``x' = A(W) x`` and define, for ``s`` in ``(s_a, s_{a+1}]``::

    P(s, phi) = e^{2 lam (s_{a+1} - s)} Phi(s_{a+1}, s)^T P_{a+1}(eta) Phi(s_{a+1}, s),
    P_{a+1}(eta) = (1 - eta) P_{a+1,j} + eta P_{a+1,j+1}.

Along every trajectory ``V = x^T P x`` then equals ``e^{2 lam (s_{a+1} - s)} V(s_{a+1})``: it decays
at exactly ``2 lam`` inside the cell, and ``dV/dt = -2 lam V + 2 x^T P g`` along ``x' = A x + g``
(the form every consumer of a certificate uses).  At the node ``s_a`` it jumps *down* iff

    (C)  e^{2 lam h} Phi(eta)^T P_{a+1}(eta) Phi(eta) <= P_a(eta)   for every eta in [0, 1],

``Phi(eta) = Phi(s_{a+1}, s_a)`` on the line ``phi_j + eta k``.
(ii) *Every eta by finitely many matrices.*  ``Phi^(eta) = (1 - eta)^2 Y0 + 2 eta (1 - eta) Y1 + eta^2 Y2``
interpolates Phi at eta = 0, 1/2, 1 (``Y0 = Phi(0)``, ``Y2 = Phi(1)``, ``Y1 = 2 Phi(1/2) - (Y0 + Y2)/2``).
For a PSD Q, ``y -> y^T Q y`` is convex, so (Jensen, the weights are non-negative and sum to 1, and
``P_{a+1}(eta)`` is affine) ``x^T Phi^T P_{a+1}(eta) Phi^ x <= sum_k b3_k(eta) x^T U_k x`` with the
degree-3 Bernstein polynomials ``b3_k`` and::

    U_0 = Y0' Q0 Y0,  U_1 = (Y0' Q1 Y0 + 2 Y1' Q0 Y1)/3,  U_2 = (2 Y1' Q1 Y1 + Y2' Q0 Y2)/3,  U_3 = Y2' Q1 Y2,

``Q0 = P_{a+1,j}``, ``Q1 = P_{a+1,j+1}``; ``P_a(eta) = sum_k b3_k L_k``, ``L_k = (1 - k/3) P_{a,j} + (k/3) P_{a,j+1}``.
The interpolation error ``E = Phi - Phi^`` obeys ``|E| <= e_int`` (below), and
``|(Phi^ + E) x|_Q^2 <= (1 + theta) |Phi^ x|_Q^2 + (1 + 1/theta) q e_int^2 |x|^2`` for any theta > 0, with
``q >= lambda_max(Q)``, ``Q = P_{a+1}(eta)`` (the larger max-row-sum of its two nodes).
Hence (C) holds on the whole cell when, for k = 0..3::

    D_k = L_k - e^{2 lam h} ((1 + theta) U_k + (1 + 1/theta) q e_int^2 I) >= 0.

(iii) *The interpolation error.*  With ``alpha >= sup |A(W)|`` and ``G = e^{alpha h}`` (every transition
over at most h), ``b_i = |r2| k^i |A1|`` (``|d^i A / d eta^i| <= b_i``), the variational equations in eta
and Duhamel's formula give ``|Phi_eta| <= D1 = h b1 G^2``, ``|Phi_eta eta| <= D2 = h G (2 b1 D1 + b2 G)``,
``|Phi_eta eta eta| <= D3 = h G (3 b1 D2 + 3 b2 D1 + b3 G)``; the quadratic interpolation error of each
entry is at most ``D3 max|eta (eta - 1/2)(eta - 1)| / 6 = D3 sqrt(3) / 216``, so ``e_int = n D3 sqrt(3) / 216``
(spectral norms, each bounded by a Frobenius norm).
(iv) *The line transitions* ``Phi(eta)`` at eta = 0 and 1/2 of every cell (2 N_s N_phi of them) are
enclosed by their Taylor series in ``tau = s - s_a`` to order :data:`~formation_verify.defaults.TORUS_STEP_ORDER`:
``Phi_{m+1} = (A0 Phi_m + A1 sum_{i <= m} w_i Phi_{m-i}) / (m + 1)``, ``w_i`` the Taylor coefficients of
``W`` on the line (``r om^i sin^(i)(theta) / i!``, sin and cos of every phase in ``arb``), the tail by the
majorant ``Y(tau) = exp(beta0 tau + beta1 (e^{om tau} - 1)/om)`` of the matrix series
(``beta0 = |A0| + |c0| |A1|``, ``beta1 = (|r1| + |r2|) |A1|``, ``om = max(om1, om2)``; ``|Phi_m| <= Y_m``
by induction) and Cauchy's estimate ``Y_m <= Y(4h) / (4h)^m``.  That recursion, the products U_k and
the D_k run vectorized in IEEE double *ball* arithmetic (midpoint and radius; every operation's radius
adds the standard rounding bound -- ``u |x|`` per operation, ``gamma_3 |A| |B|`` per 3-term product,
u = 2^-53 -- and is rounded up by the factor 1 + 2^-40 plus 2^-1000 for underflow).  Each D_k is then
decided exactly: its symmetrized midpoint scaled by 2^40 and rounded to integers, minus the radius'
Frobenius norm and the rounding on the diagonal, by principal minors in Python integers.
(v) *The jump at s = T1* is route (e)'s (:func:`~formation_verify.certification.routes.torus.check_jump`).
(vi) Then ``V(t) <= e^{-2 lam (t - t0)} V(t0)`` along every trajectory from every phase.  The eigenvalue
bounds of P inside a cell follow from those of the nodes: with ``mu+ >= max eig((A + A^T)/2)``,
``mu- >= max eig(-(A + A^T)/2)`` over the range of W, ``|Phi(s_{a+1}, s)| <= e^{mu+ h}`` and
``sigma_min >= e^{-mu- h}``; the checker requires ``p_min e^{2 mu- h} I <= P_{a,j} <= p_max e^{-2 (lam + mu+) h} I``
at every node (exactly), so ``p_min I <= P(t) <= p_max I`` for all t.  P(t) is *not* a convex combination of
the nodes inside a cell (``hull_of_nodes`` false: the envelope and the robustness bound use
``p_min``, ``p_max`` only).

Proposal (floats): route (e)'s converse-Lyapunov nodes (:func:`~formation_verify.certification.routes.torus.proposal_nodes`),
weighted by ``e^{2 kappa s}`` for the jump margin, on the grids :data:`~formation_verify.defaults.TORUS_STEP_GRIDS`
at the fractions :data:`~formation_verify.defaults.TORUS_STEP_FRACTIONS` of the QR estimate; the D_k are evaluated
first in floats (:func:`float_margin`, on the midpoints of the same validated transitions, computed once per grid),
the interpolation term against the margin, and the jump with route (e)'s float check.
"""
from __future__ import annotations

import dataclasses
from math import factorial

import flint
import numpy as np
import sympy as sp

from formation_verify.arith import (ball_bounds, parse_q, principal_minors_nonneg, q_str, qeye, qlin,
                                    rational_down, rational_up)
from formation_verify.certification.certificate import LyapunovCertificate
from formation_verify.certification.family import Family
from formation_verify.certification.routes import torus
from formation_verify.certification.routes.base import Acceptance, Proposal, Route, check_nodes, fail, ok, round_nodes
from formation_verify.claims import Check
from formation_verify.defaults import (RATE_DIGITS, TORUS_OVERRATES, TORUS_STEP_BUDGET, TORUS_STEP_FRACTIONS,
                                       TORUS_STEP_GRIDS, TORUS_STEP_JUMP_SHARE, TORUS_STEP_ORDER)

NAME = "torus-step"

__all__ = ["NAME", "ROUTE", "accepts", "propose", "check", "float_margin", "interpolation_error",
           "line_transitions"]

# -- IEEE double ball arithmetic (module docstring (iv)) ------------------------------------------
_U = 2.0 ** -53
_GAMMA3 = 4 * _U            # > gamma_3 = 3u / (1 - 3u): rounding of a 3-term dot product
_SAFE = 1 + 2.0 ** -40      # covers the rounding of the radius computation itself (< 40 operations)
_TINY = 2.0 ** -1000        # covers underflow


def _up(r: np.ndarray) -> np.ndarray:
    return r * _SAFE + _TINY


@dataclasses.dataclass(frozen=True)
class _Ball:
    """Arrays of real balls ``[mid - rad, mid + rad]`` (internal)."""

    mid: np.ndarray
    rad: np.ndarray

    def __add__(self, other: "_Ball") -> "_Ball":
        m = self.mid + other.mid
        return _Ball(m, _up(self.rad + other.rad + _U * np.abs(m)))

    def __sub__(self, other: "_Ball") -> "_Ball":
        m = self.mid - other.mid
        return _Ball(m, _up(self.rad + other.rad + _U * np.abs(m)))

    def __mul__(self, other: "_Ball") -> "_Ball":
        m = self.mid * other.mid
        return _Ball(m, _up(np.abs(self.mid) * other.rad + self.rad * (np.abs(other.mid) + other.rad) + _U * np.abs(m)))

    def __matmul__(self, other: "_Ball") -> "_Ball":
        am, bm = np.abs(self.mid), np.abs(other.mid)
        m = self.mid @ other.mid
        return _Ball(m, _up(am @ other.rad + self.rad @ (bm + other.rad) + _GAMMA3 * (am @ bm) + _U * np.abs(m)))

    @property
    def T(self) -> "_Ball":
        return _Ball(np.swapaxes(self.mid, -1, -2), np.swapaxes(self.rad, -1, -2))


def _ball_of_arb(x: flint.arb) -> _Ball:
    lo, hi = ball_bounds(x)
    m = float((lo + hi) / 2)                                 # float(fmpq): within one ulp (2u |m|)
    return _Ball(np.float64(m), np.float64(_up(float((hi - lo) / 2) + 4 * _U * abs(m))))


def _ball_of_arbs(xs: list) -> _Ball:
    balls = [_ball_of_arb(x) for x in xs]
    return _Ball(np.array([b.mid for b in balls]), np.array([b.rad for b in balls]))


def _ball_of_q(M: list) -> _Ball:
    """A matrix of exact rationals as a ball (the float's rounding in the radius)."""
    m = np.array([[float(x) for x in row] for row in M])
    return _Ball(m, _up(4 * _U * np.abs(m)))                 # float(fmpq): within one ulp


def _exact_psd(D: _Ball) -> np.ndarray:
    """Which of the ball matrices ``D[..., :, :]`` contain only PSD matrices (decided exactly, docstring (iv))."""
    n = D.mid.shape[-1]
    S = 0.5 * (D.mid + np.swapaxes(D.mid, -1, -2))          # the sum rounds (at most u |S| per entry), the halving not
    # radius of the ball around S: the Frobenius norm of D's radii plus that rounding (2 u sum |S| covers it)
    rad = _up(np.sqrt(np.sum(D.rad ** 2, axis=(-1, -2))) + 2 * _U * np.abs(S).sum(axis=(-1, -2)))
    scale = 2.0 ** 40
    N = np.round(S * scale)                                  # exact doubles; |N/scale - S| <= 1/(2 scale)
    if not (np.isfinite(N).all() and np.isfinite(rad).all()):
        return np.zeros(S.shape[:-2], dtype=bool)
    shift = np.ceil(_up(rad * scale) + n / 2 + 1)            # radius + Frobenius norm of the rounding, in units
    to_int = np.frompyfunc(int, 1, 1)                        # exact: every value is an integral double
    Ni, sh = to_int(N), to_int(shift)
    for i in range(n):
        Ni[..., i, i] = Ni[..., i, i] - sh
    return torus._psd_all(Ni)


# -- the transitions -----------------------------------------------------------------------------
def _exact(M: sp.Matrix) -> list:
    """A sympy matrix of rationals (the derivation's A0, A1) as fmpq rows."""
    return [[flint.fmpq(int(sp.Rational(x).p), int(sp.Rational(x).q)) for x in row] for row in M.tolist()]


def _frobenius(M: list) -> flint.arb:
    return flint.arb(sum((x * x for row in M for x in row), flint.fmpq(0))).sqrt()


def line_transitions(fam: Family, terms, Ns: int, lines: int, *, order: int = TORUS_STEP_ORDER) -> _Ball:
    """Enclosures of the transition over every cell ``[s_a, s_a + h]`` along the lines ``phi_l = l 2 pi / lines``.

    Shape ``(Ns, lines, n, n)``; ball arithmetic of the module docstring (iv), the Taylor tail included.
    """
    c0, o1, r1, o2, r2 = torus.arb_terms(terms)
    two_pi = 2 * flint.arb.pi()
    hb = two_pi / o1 / Ns
    kb = two_pi / lines
    n = fam.size
    s_rows = [flint.arb(a) * hb for a in range(Ns)]
    th1 = [o1 * s for s in s_rows]
    S1 = _ball_of_arbs([x.sin() for x in th1])
    C1 = _ball_of_arbs([x.cos() for x in th1])
    th2 = [flint.arb(l) * kb + o2 * s for s in s_rows for l in range(lines)]
    S2 = _ball_of_arbs([x.sin() for x in th2])
    C2 = _ball_of_arbs([x.cos() for x in th2])
    S1 = _Ball(np.repeat(S1.mid, lines), np.repeat(S1.rad, lines))
    C1 = _Ball(np.repeat(C1.mid, lines), np.repeat(C1.rad, lines))
    # Taylor coefficients of W along each line: w_i = r1 o1^i sin^(i)(th1)/i! + r2 o2^i sin^(i)(th2)/i!
    trig1, trig2 = (S1, C1), (S2, C2)
    w = []
    for i in range(order + 1):
        f1 = _ball_of_arb(r1 * o1 ** i / factorial(i))
        f2 = _ball_of_arb(r2 * o2 ** i / factorial(i))
        sign = -1.0 if i % 4 in (2, 3) else 1.0
        t1, t2 = trig1[i % 2], trig2[i % 2]
        wi = _Ball(sign * t1.mid, t1.rad) * f1 + _Ball(sign * t2.mid, t2.rad) * f2   # negation is exact
        if i == 0:
            wi = wi + _ball_of_arb(c0)
        w.append(_Ball(wi.mid[:, None, None], wi.rad[:, None, None]))
    A0q, A1q = _exact(fam.A0), _exact(fam.A1)
    A0, A1 = _ball_of_q(A0q), _ball_of_q(A1q)
    cells = Ns * lines
    eye = np.broadcast_to(np.eye(n), (cells, n, n)).copy()
    coeffs = [_Ball(eye, np.zeros_like(eye))]
    for m in range(order):
        acc = w[0] * coeffs[m]
        for i in range(1, m + 1):
            acc = acc + w[i] * coeffs[m - i]
        nxt = (A0 @ coeffs[m]) + (A1 @ acc)
        coeffs.append(nxt * _ball_of_arb(flint.arb(1) / (m + 1)))
    hball = _ball_of_arb(hb)
    Phi = coeffs[order]
    for m in range(order - 1, -1, -1):  # Horner in h
        Phi = Phi * hball + coeffs[m]
    # the tail sum_{m > order} |Phi_m| h^m <= Y(4h) 4^-(order+1) / (1 - 1/4)
    nA0, nA1 = _frobenius(A0q), _frobenius(A1q)
    beta0 = nA0 + abs(c0) * nA1
    beta1 = (abs(r1) + abs(r2)) * nA1
    om = o1.max(o2)
    rho = 4 * hb
    Y = (beta0 * rho + beta1 * ((om * rho).exp() - 1) / om).exp()
    tail = float(ball_bounds(Y * flint.arb(4) ** (-(order + 1)) * 4 / 3)[1]) * _SAFE
    return _Ball(Phi.mid.reshape(Ns, lines, n, n), _up(Phi.rad.reshape(Ns, lines, n, n) + tail))


def interpolation_error(fam: Family, terms, Ns: int, Nphi: int) -> flint.arb:
    """``e_int`` of the module docstring (iii): the quadratic interpolation error of Phi in eta (Frobenius)."""
    c0, o1, r1, o2, r2 = torus.arb_terms(terms)
    two_pi = 2 * flint.arb.pi()
    h, k = two_pi / o1 / Ns, two_pi / Nphi
    nA0, nA1 = _frobenius(_exact(fam.A0)), _frobenius(_exact(fam.A1))
    alpha = nA0 + (abs(c0) + abs(r1) + abs(r2)) * nA1
    G = (alpha * h).exp()
    b1, b2, b3 = (abs(r2) * k ** i * nA1 for i in (1, 2, 3))
    D1 = h * b1 * G * G
    D2 = h * G * (2 * b1 * D1 + b2 * G)
    D3 = h * G * (3 * b1 * D2 + 3 * b2 * D1 + b3 * G)
    return fam.size * D3 * flint.arb(3).sqrt() / 216


def _eig_max_upper(S: list) -> flint.arb:
    """An upper bound of the largest eigenvalue of the exact symmetric ``S``: a rational m with ``m I - S >= 0``
    decided by principal minors (m from the float eigenvalue, slightly raised); its Frobenius norm if that fails."""
    n = len(S)
    top = float(np.linalg.eigvalsh(np.array([[float(x) for x in row] for row in S])).max())
    m = flint.fmpq(int(np.ceil((top + 1e-9 * (1 + abs(top))) * 2 ** 40)), 2 ** 40)
    if principal_minors_nonneg(qlin((m, qeye(n)), (-1, S))):
        return flint.arb(m)
    return _frobenius(S)


def _log_norm_bounds(fam: Family, terms) -> tuple[flint.arb, flint.arb]:
    """``(mu+, mu-)``: upper bounds of ``max eig(+-(A + A^T)/2)`` over the range of W.

    ``sym(A(w)) = sym(A0) + w sym(A1)``: the exact top eigenvalue bound of ``+-sym(A0)`` plus
    ``max |w| |sym(A1)|_F`` (``sym(A1) = 0`` when the rotation A1 is skew, as in (20) and (32)).
    """
    c0, _, r1, _, r2 = torus.arb_terms(terms)
    A0, A1 = _exact(fam.A0), _exact(fam.A1)
    n = len(A0)
    S0 = [[(A0[i][j] + A0[j][i]) / 2 for j in range(n)] for i in range(n)]
    S1 = [[(A1[i][j] + A1[j][i]) / 2 for j in range(n)] for i in range(n)]
    w1 = (abs(c0) + abs(r1) + abs(r2)) * _frobenius(S1)
    return _eig_max_upper(S0) + w1, _eig_max_upper([[-x for x in row] for row in S0]) + w1


def _node_bounds(fam: Family, terms, lam: flint.fmpq, Ns: int,
                 pmin: flint.fmpq, pmax: flint.fmpq) -> tuple[flint.fmpq, flint.fmpq]:
    """Exact ``(lo, hi)`` every node must satisfy ``lo I <= P <= hi I`` for (vi) (lo >= p_min e^{2 mu- h}, hi <= ...)."""
    mu_p, mu_m = _log_norm_bounds(fam, terms)
    o1 = torus.arb_terms(terms)[1]
    h = 2 * flint.arb.pi() / o1 / Ns
    lo = ball_bounds(flint.arb(pmin) * (2 * mu_m * h).exp())[1]
    hi = ball_bounds(flint.arb(pmax) * (-2 * (flint.arb(lam) + mu_p) * h).exp())[0]
    return lo, hi


# -- accepts / propose / check -----------------------------------------------------------------------
def accepts(fam: Family, w0: sp.Expr) -> Acceptance:
    """Route (e)'s acceptance: a two-frequency trigonometric polynomial without an exact period."""
    return torus.accepts(fam, w0)


def _cell_conditions(Pa0, Pa1, Pb0, Pb1, Y, c, theta, kappa):
    """The four D_k of the module docstring (ii) and the L_k they are relative to, as balls (or floats:
    ``_Ball`` with zero radius)."""
    Y0, Y1, Y2 = Y
    third = _Ball(np.float64(1 / 3), np.float64(_up(_U / 3)))
    two = _Ball(np.float64(2.0), np.float64(0.0))
    U = (Y0.T @ Pb0 @ Y0,
         third * ((Y0.T @ Pb1 @ Y0) + two * (Y1.T @ Pb0 @ Y1)),
         third * (two * (Y1.T @ Pb1 @ Y1) + (Y2.T @ Pb0 @ Y2)),
         Y2.T @ Pb1 @ Y2)
    L = (Pa0, third * (two * Pa0 + Pa1), third * (Pa0 + two * Pa1), Pa1)
    n = Pa0.mid.shape[-1]
    kI = _Ball(np.eye(n) * np.asarray(kappa.mid)[..., None, None], np.eye(n) * np.asarray(kappa.rad)[..., None, None])
    return [Lk - (c * theta * Uk + kI) for Lk, Uk in zip(L, U)], L


def _controls(lines: _Ball) -> tuple[_Ball, _Ball, _Ball]:
    """Bernstein control matrices ``(Y0, Y1, Y2)`` per cell from the transitions on the lines eta = 0, 1/2."""
    F0 = _Ball(lines.mid[:, 0::2], lines.rad[:, 0::2])
    Fm = _Ball(lines.mid[:, 1::2], lines.rad[:, 1::2])
    F1 = _Ball(np.roll(F0.mid, -1, axis=1), np.roll(F0.rad, -1, axis=1))
    two = _Ball(np.float64(2.0), np.float64(0.0))
    half = _Ball(np.float64(0.5), np.float64(0.0))
    return F0, two * Fm - half * (F0 + F1), F1


def float_margin(nodes: np.ndarray, lines: np.ndarray, lam: float, h: float) -> float:
    """Largest eigenvalue of ``-D_k`` relative to ``L_k`` over all cells, per unit time (floats; must be < 0).

    ``lines``: the midpoints of :func:`line_transitions` on the lines eta = 0, 1/2 (they do not depend on
    the rate, so a search computes them once per grid).  theta = 0, no interpolation term: that is the budget.
    """
    z = lambda X: _Ball(X, np.zeros_like(X))  # noqa: E731
    Y = _controls(z(lines))
    Pa0, Pb0 = z(nodes[:-1]), z(nodes[1:])
    Pa1, Pb1 = z(np.roll(nodes[:-1], -1, axis=1)), z(np.roll(nodes[1:], -1, axis=1))
    c = z(np.float64(np.exp(2 * lam * h)))
    D, L = _cell_conditions(Pa0, Pa1, Pb0, Pb1, Y, c, z(np.float64(1.0)), z(np.float64(0.0)))
    worst = -np.inf
    for Dk, Lk in zip(D, L):
        Li = np.linalg.inv(np.linalg.cholesky(Lk.mid))
        X = -(Li @ Dk.mid @ np.swapaxes(Li, -1, -2))
        worst = max(worst, float(np.linalg.eigvalsh(0.5 * (X + np.swapaxes(X, -1, -2)))[..., -1].max()) / h)
    return worst


def _widened_bounds(fam: Family, terms, cert: LyapunovCertificate, Ns: int) -> LyapunovCertificate:
    """The certificate with p_min, p_max widened from the nodes' to every P(t) inside the cells (docstring (vi))."""
    lam_q = parse_q(cert.rate)
    mu_p, mu_m = _log_norm_bounds(fam, terms)
    h = 2 * flint.arb.pi() / torus.arb_terms(terms)[1] / Ns
    pmin = rational_down(float(ball_bounds(flint.arb(parse_q(cert.pmin)) * (-2 * mu_m * h).exp())[0]) * (1 - 1e-9),
                         RATE_DIGITS)
    pmax = rational_up(float(ball_bounds(flint.arb(parse_q(cert.pmax)) * (2 * (flint.arb(lam_q) + mu_p) * h).exp())[1])
                       * (1 + 1e-9), RATE_DIGITS)
    return dataclasses.replace(cert, pmin=q_str(pmin), pmax=q_str(pmax))


def propose(fam: Family, w0: sp.Expr) -> Proposal | None:
    """The weighted converse-Lyapunov proposal on the step grids, rounded exactly; None when no fraction passes.

    Accepted in floats when the jump margin is negative and the cell margin exceeds the interpolation
    term of the exact check (``2 e_int sqrt(cond)`` relative, cond the nodes' condition number; at most
    :data:`~formation_verify.defaults.TORUS_STEP_BUDGET` of the margin).
    """
    w0 = sp.sympify(w0)
    terms = torus.torus_terms(w0)
    mu = torus.lyapunov_estimate(fam, terms)
    if mu <= 0:
        return None
    _, o1, _, o2, _ = torus._floats(terms)
    T1 = 2 * np.pi / o1
    tries = 0
    lines: dict[tuple[int, int], np.ndarray] = {}
    for frac in TORUS_STEP_FRACTIONS:
        for Ns, Nphi in TORUS_STEP_GRIDS:
            if (Ns, Nphi) not in lines:
                lines[Ns, Nphi] = line_transitions(fam, terms, Ns, 2 * Nphi).mid
            e_int = float(ball_bounds(interpolation_error(fam, terms, Ns, Nphi))[1])
            h = T1 / Ns
            for g in TORUS_OVERRATES:
                lam = frac * mu
                tries += 1
                nodes = torus.weighted_nodes(fam, terms, Ns, Nphi, mu, lam, g, TORUS_STEP_JUMP_SHARE)
                if not np.all(np.isfinite(nodes)):
                    continue
                nodes = nodes / float(np.min(np.linalg.eigvalsh(nodes)))
                if torus.jump_margin(nodes, o1, o2) >= 0:
                    continue
                margin = float_margin(nodes, lines[Ns, Nphi], lam, h)
                # the check's theta and q use the nodes' own condition number (the nodes have min eigenvalue 1)
                need = 2 * e_int * np.sqrt(float(np.linalg.eigvalsh(nodes).max()))
                if not (margin < 0 and need <= TORUS_STEP_BUDGET * (-margin) * h):
                    continue
                cert = round_nodes(fam, NAME, lam, list(nodes.reshape(-1, fam.size, fam.size)), w0, (Ns, Nphi),
                                   2 * sp.pi / terms[1][0][0])
                cert = _widened_bounds(fam, terms, cert, Ns)
                if _decided(cert, fam).holds:
                    # decided exactly here, so that a proposal the float stage misjudged is replaced by the next
                    # one instead of failing the selection; the pipeline's check_lyapunov finds the verdict memoized
                    return Proposal(NAME, cert, "optimal", tries)
    return None


#: the last exact verdicts, keyed by the identity of the certificate object (held, so the id is not reused)
#: and the family's matrices
_VERDICTS: list[tuple[LyapunovCertificate, str, Check]] = []


def _decided(cert: LyapunovCertificate, fam: Family) -> Check:
    """:func:`check`, memoized for the very certificate object (a file read by ``check`` is a new object)."""
    key = f"{fam.A0}|{fam.A1}"
    for held, held_key, verdict in _VERDICTS:
        if held is cert and held_key == key:
            return verdict
    verdict = _check(cert, fam)
    _VERDICTS.append((cert, key, verdict))
    del _VERDICTS[:-4]
    return verdict


def check(cert: LyapunovCertificate, fam: Family) -> Check:
    """Exact re-check of a torus-step certificate (the module docstring's inequalities).

    The verdict depends on the certificate alone (``fam`` is regenerated from its model and gains, and
    :func:`~formation_verify.certification.routes.check_lyapunov` compared its A(w) with the stored one),
    so the verdict of a certificate object this process decided in :func:`propose` is reused.
    """
    return _decided(cert, fam)


def _check(cert: LyapunovCertificate, fam: Family) -> Check:
    opened = torus.open_certificate(cert, NAME, fam.size)
    if isinstance(opened, Check):
        return opened
    lam, pmin, pmax, terms, Ns, Nphi = opened
    _, o1, _, o2, _ = torus.arb_terms(terms)
    if not (o1 > 0 and o2 > 0):
        return fail("frequencies must be positive")
    lo, hi = _node_bounds(fam, terms, lam, Ns, pmin, pmax)
    if not (0 < lo <= hi):
        return fail("p_min, p_max leave no room for the nodes once widened to the inside of the cells")
    nodes, bad = check_nodes(cert, fam.size, lo, hi)
    if bad is not None:
        return fail(f"{bad.evidence} (node bounds p_min e^(2 mu- h), p_max e^(-2 (lam + mu+) h): P inside the cells)")
    n = fam.size
    Pm = np.array([[[float(x) for x in row] for row in Pk] for Pk in nodes]).reshape(Ns + 1, Nphi, n, n)
    P = _Ball(Pm, _up(4 * _U * np.abs(Pm)))                  # float(fmpq): within one ulp
    Y = _controls(line_transitions(fam, terms, Ns, 2 * Nphi))
    h = 2 * flint.arb.pi() / o1 / Ns
    c = _ball_of_arb((2 * flint.arb(lam) * h).exp())
    e_int = interpolation_error(fam, terms, Ns, Nphi)
    # theta: any positive value is sound; this one balances the two terms for the nodes' condition number
    ev = np.linalg.eigvalsh(Pm)
    theta_f = max(float(ball_bounds(e_int)[1]) * float(np.sqrt(ev.max() / ev.min())), 2.0 ** -60)
    theta = flint.arb(flint.fmpq(*np.float64(theta_f).as_integer_ratio()))
    one_theta = _ball_of_arb(1 + theta)
    sl = lambda X, rows: _Ball(X.mid[rows], X.rad[rows])  # noqa: E731
    roll = lambda X: _Ball(np.roll(X.mid, -1, axis=1), np.roll(X.rad, -1, axis=1))  # noqa: E731
    Pa0, Pb0 = sl(P, slice(0, Ns)), sl(P, slice(1, Ns + 1))
    # lambda_max(P_(a+1)(eta)) per cell: the larger max-row-sum of its two nodes (a convex combination)
    rows = _up(np.abs(Pb0.mid).sum(axis=-1).max(axis=-1) + Pb0.rad.sum(axis=-1).max(axis=-1))
    pm_loc = np.maximum(rows, np.roll(rows, -1, axis=1))
    scal = float(ball_bounds((2 * flint.arb(lam) * h).exp() * (1 + 1 / theta) * e_int * e_int)[1])
    kappa = _Ball(_up(scal * pm_loc * (1 + 4 * _U)), np.zeros_like(pm_loc))
    D, _ = _cell_conditions(Pa0, roll(Pa0), Pb0, roll(Pb0), Y, c, one_theta, kappa)
    for k, Dk in enumerate(D):
        good = _exact_psd(Dk)
        if not good.all():
            a, j = map(int, np.argwhere(~good)[0])
            return fail(f"cell (s {a}, phi {j}): the Bernstein coefficient D_{k} of "
                        "e^(2 lam h) Phi^T P_(a+1) Phi <= P_a is not PSD")
    bad = torus.check_jump(nodes, Ns, Nphi, o1, o2)
    if bad is not None:
        return bad
    return ok(f"{fam.equation}: discrete-step P on the {Ns} x {Nphi} flow-aligned grid of the 2-torus of w_0 (every "
              f"phase), V(s_(a+1)) <= e^(-2*{q_str(lam)} h) V(s_a) on every cell (exact: {4 * Ns * Nphi} Bernstein "
              f"inequalities with validated transitions, interpolation error {float(ball_bounds(e_int)[1]):.2g}; "
              f"{4 * Nphi} jump inequalities)")


ROUTE = Route(NAME, "(e')", accepts, propose, check, doc=__doc__)
