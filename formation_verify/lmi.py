"""Decay-rate LMIs for the nominal subsystems (20)/(32) and the heading subsystems (17b)/(30).

The solver (cvxpy + Clarabel) only *proposes* a Lyapunov matrix; nothing here is a
certificate until :mod:`formation_verify.exact` has re-checked the rounded
matrices in exact rational arithmetic.

System matrices
---------------
The matrices are never typed in: :func:`family` takes the derived rows of the
cascade decomposition (4) (:func:`formation_verify.cascade.f1_rows` for x1,
:func:`~formation_verify.cascade.f2_rows` for x2) of robot 1 of a one-robot stack,
forms their sympy Jacobian with respect to the subsystem state, checks that the rows
are linear in the state and affine in the symbol ``w_0`` and returns
``A(w) = A0 + w A1`` with the gains substituted exactly.  This gives
``[[-c2, w], [-w, 0]]`` on (e_x, e_y) for (20), ``[[0, -1, w], [c3, -c4, 0],
[-w, 0, 0]]`` on (e_x, e_v, e_y) for (32), ``-c1`` for (17b) and
``[[0, -1], [c5, -c6]]`` for (30).  Every robot's nominal subsystem has the same
``w_0(t)`` (at x2 = 0 every ``w_k`` equals ``w_0``), so robots with equal gains share
one certificate.

Routes
------
All routes certify ``V(t, x) = x^T P(t) x`` with ``P(t) >= I`` and
``dV/dt <= -2 lambda V`` along ``x' = A(w_0(t)) x``, hence
``|x(t)| <= k e^{-lambda (t - t0)} |x(t0)|`` with ``k = sqrt(p_max / p_min)``.

(a) ``constant``: ``w_0 = w`` constant.  ``A^T P + P A + 2 lambda P <= 0``; bisection
    on lambda, bracketed by the spectral abscissa (the supremum of the feasible
    lambda is exactly ``-alpha(A)``).
(b) ``polytopic``: ``w_0(t)`` in ``[a, b]`` for all t >= 0 (an exact enclosure).  One
    constant P for both vertices ``A(a)``, ``A(b)``.  The LMI is affine in w, so it
    holds on the whole interval and for any variation of w_0 inside it.
(c) ``periodic``: ``w_0`` periodic with period T (it may cross zero, as 3 sin t,
    where no common quadratic Lyapunov function exists).  Grid
    ``t_k = k T / N``; ``P(t)`` is linear on each segment, ``P(t_N) = P(t_0)``, so it
    extends T-periodically.  On segment k write ``P(s) = (1 - s) P_k + s P_{k+1}``,
    ``h = T / N``, and let ``[lo_k, hi_k]`` enclose ``w_0`` on the *whole* closed
    segment.  Multiplying the decay condition by ``h > 0``::

        M(s, w, h) = (P_{k+1} - P_k) + h (A(w)^T P(s) + P(s) A(w) + 2 lambda P(s)) <= 0.

    For a fixed vector x, ``x^T M x`` is affine in each of s, w and h separately
    (multi-affine), so on the box ``[0, 1] x [lo_k, hi_k] x [h_lo, h_hi]`` its maximum
    is attained at a vertex.  Hence the 4 (numeric, h exact) or 8 (exact check, h
    enclosed by rationals) vertex LMIs imply ``P'(t) + A(w_0(t))^T P(t) + P(t)
    A(w_0(t)) + 2 lambda P(t) <= 0`` for *every* t of the segment, because
    ``(s(t), w_0(t), h)`` lies in the box.  This needs the enclosure to cover w_0 on
    the whole segment -- checking at grid points alone would not be sound -- which is
    why the enclosures are computed with ball arithmetic (arb) and re-checked by
    :mod:`formation_verify.exact`.  V is continuous and piecewise C^1 with
    ``V' <= -2 lambda V`` on each open segment, so ``V(t) <= e^{-2 lambda (t - t0)}
    V(t0)``.
(d) ``pe-bound``: anything else that is PE with validated constants (mu, T) and the
    bounds (19) -- e.g. the quasi-periodic ``sin t + sin(sqrt(2) t)``.  No LMI: the
    explicit, *conservative* bound of :func:`formation_verify.exact.pe_bound` (proof and
    literature there), whose hypotheses are the Theorem 2.1 structure with ``Q > 0``
    (kinematic (20) only: for (32) no P with ``P B = C^T`` gives ``Q > 0``, so the dynamic
    model is refused on this route), (19) and (11).  :func:`solve_pe_bound` only picks the
    free proof parameters ``delta, a``; the exact module computes and re-checks the constants.

Soundness of the float stage is irrelevant (the exact check decides); the bisection
tolerance and the final back-off ``RATE_BACKOFF`` trade tightness for an exact-check
margin: the solver's P at ``lambda_f`` satisfies the LMI at ``lambda_f (1 - backoff)``
with slack ``2 backoff lambda_f P >= 2 backoff lambda_f I``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Callable, Mapping, Sequence

import cvxpy as cp
import numpy as np
import sympy as sp

from formation_verify.expr import parse_constant

from formation_verify.cascade import f1_rows, f2_rows
from formation_verify.symbolic.stacked import Stack, robot
from formation_verify.symbolic.symbols import PAIR

__all__ = [
    "SUBSYSTEMS",
    "RATE_BACKOFF",
    "Family",
    "LmiCandidate",
    "family",
    "spectral_rate",
    "floquet_rate",
    "solve_constant",
    "solve_polytopic",
    "solve_periodic",
    "periodic_vertex_margin",
    "solve_pe_bound",
]

#: (model, subsystem) -> equation number of the subsystem in the paper.
SUBSYSTEMS: dict[tuple[str, str], str] = {
    ("kinematic", "nominal"): "(20)",
    ("kinematic", "heading"): "(17b)",
    ("dynamic", "nominal"): "(32)",
    ("dynamic", "heading"): "(30)",
}
#: Relative back-off from the largest feasible rate found, leaving an exact-check margin.
RATE_BACKOFF = 5e-4
#: Relative bisection tolerance, constant and polytopic routes.
BISECTION_TOL = 1e-3
#: Relative bisection tolerance of the periodic route (its own discretization loses more).
PERIODIC_TOL = 1e-2
#: Largest condition number bound p_max / p_min accepted for P (keeps K finite and sane).
P_CAP = 1e7
_SOLVER_OK = ("optimal",)  # never "optimal_inaccurate"


@dataclass(frozen=True)
class Family:
    """A linear subsystem ``x' = (A0 + w A1) x`` derived from the cascade rows.

    Attributes
    ----------
    model, subsystem : str
        ``"kinematic"``/``"dynamic"`` and ``"nominal"`` (x1) or ``"heading"`` (x2).
    equation : str
        The paper's equation number, e.g. ``"(20)"``.
    state : tuple of str
        Names of the state components in order.
    A0, A1 : sympy.Matrix
        Exact matrices with the gains substituted.
    gains : dict of str to sympy.Rational
        The gains used.
    """

    model: str
    subsystem: str
    equation: str
    state: tuple[str, ...]
    A0: sp.Matrix
    A1: sp.Matrix
    gains: Mapping[str, sp.Expr]

    @property
    def size(self) -> int:
        return self.A0.shape[0]

    @property
    def depends_on_w(self) -> bool:
        """Whether A depends on w_0 at all (the heading subsystems do not)."""
        return not self.A1.is_zero_matrix

    def numeric(self, w: float) -> np.ndarray:
        """A(w) as a float array."""
        return self._A0f + w * self._A1f

    @property
    def _A0f(self) -> np.ndarray:
        return np.array(self.A0.evalf(), dtype=float)

    @property
    def _A1f(self) -> np.ndarray:
        return np.array(self.A1.evalf(), dtype=float)


@lru_cache(maxsize=None)
def _symbolic(model: str, subsystem: str) -> tuple[sp.Matrix, sp.Matrix, tuple[str, ...], dict[sp.Symbol, str]]:
    """Jacobian of the derived rows of robot 1 w.r.t. its subsystem state, split as A0 + w_0 A1."""
    stack = Stack([0], model, dth={1: sp.Integer(0)})
    if subsystem == "nominal":
        rows, state = f1_rows(stack, 1), stack.x1(1)
    elif subsystem == "heading":
        rows, state = f2_rows(stack, 1), stack.x2(1)
    else:
        raise ValueError(f"subsystem must be 'nominal' or 'heading', got {subsystem!r}")
    rows = sp.Matrix(rows)
    J = rows.jacobian(state)
    if any(J.has(s) for s in state) or sp.simplify(rows - J * sp.Matrix(state)) != sp.zeros(len(state), 1):
        raise ValueError(f"{model} {subsystem} rows are not linear in the state: {rows}")
    A1 = J.diff(PAIR.w0)
    A0 = J.subs(PAIR.w0, 0)
    if A1.has(PAIR.w0) or sp.simplify(J - A0 - PAIR.w0 * A1) != sp.zeros(*J.shape):
        raise ValueError(f"{model} {subsystem} rows are not affine in w_0")
    stray = (A0.free_symbols | A1.free_symbols) - set(robot(1).gains.values())
    if stray:
        raise ValueError(f"{model} {subsystem} matrix depends on {sorted(map(str, stray))}")
    names = {sym: name for name, sym in robot(1).gains.items()}
    return A0, A1, tuple(str(s).replace("_1", "") for s in state), names


def family(model: str, subsystem: str, gains: Mapping[str, object]) -> Family:
    """The subsystem ``x' = A(w) x`` of (20)/(32) (``"nominal"``) or (17b)/(30) (``"heading"``).

    Parameters
    ----------
    model : {"kinematic", "dynamic"}
    subsystem : {"nominal", "heading"}
    gains : mapping
        Gain name -> exact value (sympy number, int, Fraction or string); only the gains
        that occur in the matrix are needed.
    """
    A0, A1, state, names = _symbolic(model, subsystem)
    used = {names[s] for s in (A0.free_symbols | A1.free_symbols)}
    values = {}
    for name in sorted(used):
        if name not in gains:
            raise KeyError(f"gain {name} is needed by {SUBSYSTEMS[(model, subsystem)]}")
        # gains may come from a certificate file: read them exactly, through the whitelist
        values[name] = parse_constant(gains[name] if isinstance(gains[name], (int, float)) else str(gains[name]),
                                      key=f"gains.{name}")
    sub = {s: values[n] for s, n in names.items() if n in values}
    return Family(model, subsystem, SUBSYSTEMS[(model, subsystem)], state,
                  A0.xreplace(sub), A1.xreplace(sub), values)


# -- independent numeric ground truths (bracketing and tests) ----------------------
def spectral_rate(A: np.ndarray) -> float:
    """``-alpha(A)``: minus the largest real part of the eigenvalues (true decay rate, constant w)."""
    return float(-np.max(np.linalg.eigvals(A).real))


def floquet_rate(fam: Family, w0: Callable[[float], float], period: float, *, rtol: float = 1e-10) -> float:
    """``-max log|mu| / T`` over the Floquet multipliers mu of ``x' = A(w0(t)) x`` (numeric)."""
    from scipy.integrate import solve_ivp

    n = fam.size
    A0, A1 = fam._A0f, fam._A1f

    def rhs(t, y):
        return ((A0 + w0(t) * A1) @ y.reshape(n, n)).ravel()

    sol = solve_ivp(rhs, (0.0, period), np.eye(n).ravel(), rtol=rtol, atol=rtol * 1e-2, method="DOP853")
    mono = sol.y[:, -1].reshape(n, n)
    return float(-np.log(np.max(np.abs(np.linalg.eigvals(mono)))) / period)


# -- candidates ------------------------------------------------------------------
@dataclass(frozen=True)
class LmiCandidate:
    """A solver proposal, to be rounded and re-checked by :mod:`formation_verify.exact`.

    Attributes
    ----------
    route : {"constant", "polytopic", "periodic", "scalar"}
    rate : float
        Proposed decay rate (already backed off by :data:`RATE_BACKOFF`).
    nodes : list of ndarray
        ``[P]`` or the periodic nodes ``P_0 .. P_{N-1}``.
    vertices : list of (float, float)
        ``[(w, w)]``, ``[(a, b)]`` or the per-segment enclosures ``(lo_k, hi_k)``.
    status : str
        ``"optimal"`` or why no candidate was found.
    solves : int
        Number of SDP solves used.
    """

    route: str
    rate: float
    nodes: list
    vertices: list
    status: str
    solves: int = 0

    @property
    def found(self) -> bool:
        return self.status == "optimal" and self.rate > 0


class _Problem:
    """A parametrized decay-rate SDP: nodes P_k, vertex LMIs, lambda as a cvxpy Parameter.

    ``constraints`` holds tuples ``(a, b, h, A, s)``: the LMI
    ``(P_b - P_a) + h (A^T P(s) + P(s) A + 2 lambda P(s)) <= 0`` with
    ``P(s) = (1 - s) P_a + s P_b``; ``h = 0`` means the plain ``A^T P + P A + 2 lambda P <= 0``
    on ``P_a`` (constant P).
    """

    def __init__(self, n: int, nodes: int, constraints: Sequence[tuple[int, int, float, np.ndarray, float]]):
        self.P = [cp.Variable((n, n), symmetric=True) for _ in range(nodes)]
        self.lam = cp.Parameter(nonneg=True)
        self.t = cp.Variable()
        eye = np.eye(n)
        cons = []
        for P in self.P:
            cons += [P >> eye, P << self.t * eye]
        for a, b, h, A, s in constraints:
            Ps = self.P[a] if s == 0 else (self.P[b] if s == 1 else (1 - s) * self.P[a] + s * self.P[b])
            body = A.T @ Ps + Ps @ A + 2 * self.lam * Ps
            M = (self.P[b] - self.P[a]) + h * body if h > 0 else body
            cons.append(0.5 * (M + M.T) << 0)
        cons.append(self.t <= P_CAP)
        self.problem = cp.Problem(cp.Minimize(self.t), cons)

    def solve(self, lam: float) -> list | None:
        self.lam.value = lam
        try:
            self.problem.solve(solver=cp.CLARABEL)
        except cp.error.SolverError:
            return None
        if self.problem.status not in _SOLVER_OK:
            return None
        return [np.array(P.value, dtype=float) for P in self.P]


def _maximize(problem: _Problem, upper: float, tol: float = 1e-3) -> tuple[float, list | None, int]:
    """Largest lambda in (0, upper] found feasible: first try just below ``upper``, then bisect."""
    solves = 1
    first = upper * (1 - 2 * tol)
    nodes = problem.solve(first)
    if nodes is not None:
        return first, nodes, solves
    lo, hi, best = 0.0, first, None
    while hi - lo > tol * upper:
        mid = 0.5 * (lo + hi)
        got = problem.solve(mid)
        solves += 1
        if got is None:
            hi = mid
        else:
            lo, best = mid, got
    return lo, best, solves


def _finish(route: str, lam: float, nodes: list | None, vertices: list, solves: int) -> LmiCandidate:
    if nodes is None or lam <= 0:
        return LmiCandidate(route, 0.0, [], vertices, "infeasible: no positive decay rate found", solves)
    return LmiCandidate(route, lam * (1 - RATE_BACKOFF), nodes, vertices, "optimal", solves)


def _scalar(fam: Family, w: float | None) -> LmiCandidate | None:
    """1x1 subsystem without w dependence ((17b)): P = 1 and lambda = -a exactly."""
    if fam.size == 1 and not fam.depends_on_w:
        a = float(fam.A0[0, 0])
        if a < 0:
            return LmiCandidate("scalar", -a, [np.eye(1)], [(0.0, 0.0)], "optimal", 0)
        return LmiCandidate("scalar", 0.0, [], [], f"not stable: a = {fam.A0[0, 0]} >= 0", 0)
    return None


def solve_constant(fam: Family, w: float = 0.0) -> LmiCandidate:
    """Route (a): constant ``w_0 = w``; ``A^T P + P A + 2 lambda P <= 0``, bisection on lambda."""
    scalar = _scalar(fam, w)
    if scalar is not None:
        return scalar
    A = fam.numeric(w)
    upper = spectral_rate(A)
    if upper <= 0:
        return LmiCandidate("constant", 0.0, [], [(w, w)], f"not Hurwitz: spectral abscissa {-upper:.6g} >= 0")
    problem = _Problem(fam.size, 1, [(0, 0, 0.0, A, 0)])
    lam, nodes, solves = _maximize(problem, upper, tol=BISECTION_TOL)
    return _finish("constant", lam, nodes, [(w, w)], solves)


def solve_polytopic(fam: Family, lo: float, hi: float) -> LmiCandidate:
    """Route (b): ``w_0(t)`` in ``[lo, hi]``; one P for both vertices (affine in w)."""
    A_lo, A_hi = fam.numeric(lo), fam.numeric(hi)
    upper = min(spectral_rate(A_lo), spectral_rate(A_hi))
    if upper <= 0:
        return LmiCandidate("polytopic", 0.0, [], [(lo, hi)], "a vertex matrix is not Hurwitz")
    problem = _Problem(fam.size, 1, [(0, 0, 0.0, A_lo, 0), (0, 0, 0.0, A_hi, 0)])
    lam, nodes, solves = _maximize(problem, upper, tol=BISECTION_TOL)
    return _finish("polytopic", lam, nodes, [(lo, hi)], solves)


#: Grid sizes N tried by the periodic route, in order.
PERIODIC_GRIDS = (512, 2048, 8192)
#: Fractions of the Floquet rate tried by the periodic route, in order.
PERIODIC_FRACTIONS = (0.97, 0.94, 0.91, 0.85, 0.75, 0.6, 0.4, 0.2)


def _periodic_lyapunov(fam: Family, w0: Callable[[float], float], period: float, lam: float,
                       N: int) -> list[np.ndarray] | None:
    """Nodes ``P(t_k)`` of the periodic solution of ``P' + (A + lam I)^T P + P (A + lam I) = -I``.

    The converse-Lyapunov construction: with ``Abar = A(w_0(t)) + lam I``, monodromy ``M``
    and ``W = int_0^T Phi(tau, 0)^T Phi(tau, 0) dtau``, ``P(0) = X`` solves the Stein equation
    ``X = M^T X M + W`` (solvable iff ``lam`` is below the Floquet rate); then P is
    integrated backward.  The exact residual is ``-I``, the margin that absorbs the
    piecewise-linear interpolation between the nodes.
    """
    from scipy.integrate import solve_ivp
    from scipy.linalg import solve_discrete_lyapunov

    n = fam.size
    A0, A1, eye = fam._A0f, fam._A1f, np.eye(n)

    def fwd(t, y):
        Phi = y[: n * n].reshape(n, n)
        Ab = A0 + w0(t) * A1 + lam * eye
        return np.concatenate([(Ab @ Phi).ravel(), (Phi.T @ Phi).ravel()])

    sol = solve_ivp(fwd, (0.0, period), np.concatenate([eye.ravel(), np.zeros(n * n)]),
                    rtol=1e-11, atol=1e-13, method="DOP853")
    M, W = sol.y[: n * n, -1].reshape(n, n), sol.y[n * n:, -1].reshape(n, n)
    if np.max(np.abs(np.linalg.eigvals(M))) >= 1:
        return None
    X = solve_discrete_lyapunov(M.T, 0.5 * (W + W.T))

    def bwd(t, y):
        P = y.reshape(n, n)
        Ab = A0 + w0(t) * A1 + lam * eye
        return (-(Ab.T @ P) - P @ Ab - eye).ravel()

    grid = np.linspace(0.0, period, N + 1)
    sol = solve_ivp(bwd, (period, 0.0), X.ravel(), t_eval=grid[::-1], rtol=1e-11, atol=1e-13, method="DOP853")
    if not sol.success:
        return None
    nodes = [sol.y[:, -1 - k].reshape(n, n) for k in range(N)]
    return [0.5 * (P + P.T) for P in nodes]


def periodic_vertex_margin(fam: Family, nodes: Sequence[np.ndarray], enclosures: Sequence[tuple[float, float]],
                           period: float, lam: float) -> float:
    """Largest eigenvalue over all vertex matrices ``M(s, w)`` of route (c) (negative = pass, float)."""
    N = len(nodes)
    h = period / N
    worst = -np.inf
    P = np.array(nodes)
    Pn = np.roll(P, -1, axis=0)
    lo = np.array([e[0] for e in enclosures])[:, None, None]
    hi = np.array([e[1] for e in enclosures])[:, None, None]
    A0, A1 = fam._A0f[None], fam._A1f[None]
    for w in (lo, hi):
        A = A0 + w * A1
        for Ps in (P, Pn):
            body = np.transpose(A, (0, 2, 1)) @ Ps + Ps @ A + 2 * lam * Ps
            M = (Pn - P) + h * body
            M = 0.5 * (M + np.transpose(M, (0, 2, 1)))
            worst = max(worst, float(np.max(np.linalg.eigvalsh(M))))
    return worst


def solve_periodic(fam: Family, w0: Callable[[float], float], period: float,
                   enclose: Callable[[int], Sequence[tuple[float, float]]], upper: float) -> LmiCandidate:
    """Route (c): periodic piecewise-linear P(t) on N equal segments of the period.

    The proposal is the converse-Lyapunov ``P(t)`` of :func:`_periodic_lyapunov` sampled at
    the nodes (its residual ``-I`` is the margin left for the interpolation); the rate is
    the largest of :data:`PERIODIC_FRACTIONS` of ``upper`` (the Floquet rate) whose vertex
    LMIs pass numerically on the first grid of :data:`PERIODIC_GRIDS` that works.  The
    vertex LMIs are then re-checked exactly by :mod:`formation_verify.exact`.

    Parameters
    ----------
    w0 : callable
        Float evaluation of w_0 (integration only).
    period : float
        T.
    enclose : callable
        ``enclose(N)`` returns outward-rounded enclosures ``(lo_k, hi_k)`` of w_0 on the
        closed segments ``[k T/N, (k+1) T/N]``.
    upper : float
        The (numeric) Floquet rate; the certified rate is below it.
    """
    if upper <= 0:
        return LmiCandidate("periodic", 0.0, [], [], "the Floquet rate is not positive")
    tries = 0
    cache: dict[int, list] = {}
    for fraction in PERIODIC_FRACTIONS:
        lam = fraction * upper
        for N in PERIODIC_GRIDS:
            if N not in cache:
                cache[N] = list(enclose(N))
            for g in (0.2, 0.5):
                # generated for a larger rate: the residual -I - 2 (lam_gen - lam) P is a margin
                # proportional to P, which absorbs the interpolation and enclosure error O(h^2) P
                nodes = _periodic_lyapunov(fam, w0, period, lam + g * (upper - lam), N)
                tries += 1
                if nodes is not None and periodic_vertex_margin(fam, nodes, cache[N], period, lam) < 0:
                    scale = 1.0 / min(float(np.min(np.linalg.eigvalsh(P))) for P in nodes)
                    return LmiCandidate("periodic", lam, [scale * P for P in nodes], cache[N], "optimal", tries)
    return LmiCandidate("periodic", 0.0, [], [], "no periodic piecewise-linear P(t) found", tries)


def solve_pe_bound(c: float, mu: float, T: float, bw: float, bd: float) -> tuple[float, float, float]:
    """Route (d): free parameters ``(delta, a)`` of :func:`formation_verify.exact.pe_bound` maximizing
    its rate (a float grid search; the bound itself is computed rigorously there).

    Returns ``(delta, a, lambda_estimate)``.  Any ``delta > 0``, ``a in (0, 1)`` gives a valid
    bound, so the search needs no rigour.
    """
    best = (1.0, 0.5, 0.0)
    L = math.sqrt(c * c + bw * bw)
    for delta in np.geomspace(1e-3 * max(T, 1e-3), 2 * max(T, 1e-3), 48):
        Tp = T + 2 * delta
        G = 2 * bw / math.sqrt(delta) + (c * bw + bd) * math.sqrt(Tp) + bw**3 * Tp**1.5 * 2 / 3
        for a in np.linspace(0.02, 0.98, 49):
            tau = min(Tp, a / L)
            phi = (a**3 - (a - L * tau) ** 3) / (3 * L)
            beta = min(phi, mu * mu * (1 - a * a) / (G * G))
            q2 = 1 - 2 * c * beta
            if not 0 < q2 < 1:
                continue
            lam = -math.log(q2) / (2 * Tp)
            if lam > best[2]:
                best = (float(delta), float(a), lam)
    return best
