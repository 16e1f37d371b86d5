"""Explicit Runge-Kutta methods: Butcher tableaux, fixed-step and embedded steps, DOP853's dense output.

The one definition of the stage combinations in Python (:func:`explicit_stages`, used by
:func:`runge_kutta_step` and by the C export's RK4 steps) and of the coefficients every
integrator reads (:func:`butcher_tableau`, :func:`dop853_error_weights`,
:func:`dop853_dense_coefficients`, packed for the C driver by :func:`method_coefficients`).
The adaptive C driver (``numeric/c/adaptive_driver.c``) takes its coefficients from here
as data.
"""
from __future__ import annotations

import operator
from functools import reduce
from typing import Any, Callable, Sequence

import casadi as ca
import numpy as np

from formation_verify.errors import FormationVerifyError, SpecError

__all__ = [
    "RK_METHODS", "ADAPTIVE_METHODS", "butcher_tableau", "explicit_stages", "runge_kutta_step",
    "dop853_error_weights", "dop853_dense_coefficients", "embedded_runge_kutta_step", "method_coefficients",
]

#: Explicit Runge-Kutta methods of :func:`runge_kutta_step` and their order.  The
#: adaptive ones (:data:`ADAPTIVE_METHODS`) use the same propagation formula with an
#: embedded error estimate (:func:`embedded_runge_kutta_step`) and step-size control.
RK_METHODS: dict[str, int] = {"rk4": 4, "dop853": 8, "dop853-adaptive": 8}
#: Methods integrated with error control (:mod:`formation_verify.numeric.adaptive`).
ADAPTIVE_METHODS: tuple[str, ...] = ("dop853-adaptive",)


def butcher_tableau(method: str) -> tuple[list[list[float]], list[float], list[float]]:
    """Coefficients ``(A, b, c)`` of an explicit Runge-Kutta method.

    ``"rk4"``: the classical fourth-order method.  ``"dop853"``: the eighth-order
    propagation formula of Dormand-Prince 8(5,3) (Hairer, Norsett & Wanner, *Solving
    ODEs I*, Section II.10), 12 stages, used here with a fixed step (no error
    estimate); the coefficients are read from SciPy's table
    ``scipy.integrate._ivp.dop853_coefficients``.
    """
    if method == "rk4":
        return [[0, 0, 0, 0], [0.5, 0, 0, 0], [0, 0.5, 0, 0], [0, 0, 1, 0]], [1 / 6, 1 / 3, 1 / 3, 1 / 6], \
            [0, 0.5, 0.5, 1]
    if method in ("dop853", "dop853-adaptive"):
        from scipy.integrate._ivp import dop853_coefficients as dop
        s = dop.N_STAGES
        return [[float(v) for v in row[:s]] for row in dop.A[:s]], [float(v) for v in dop.B], \
            [float(v) for v in dop.C[:s]]
    raise SpecError("simulation.method", f"expected one of {', '.join(RK_METHODS)}, got {method!r}")


def explicit_stages(f: Callable[[Any, Any], Any], t: Any, x: Any, h: Any,
                    tableau: tuple[Any, Any, Any]) -> Any:
    """One explicit Runge-Kutta step ``x + h sum_s b_s k_s`` with ``k_s = f(t + c_s h, x + h sum_j A_sj k_j)``.

    Zero coefficients are skipped; sums run in stage order.  ``f`` maps ``(t, x)`` to ``x'``.
    """
    A, b, c = tableau
    k: list[Any] = []
    for s in range(len(b)):
        xs = x
        for j in range(s):
            if A[s][j] != 0:
                xs = xs + (h * A[s][j]) * k[j]
        k.append(f(t + c[s] * h, xs))
    xn = x
    for s in range(len(b)):
        if b[s] != 0:
            xn = xn + (h * b[s]) * k[s]
    return xn

def runge_kutta_step(rhs: ca.Function, h: float, method: str = "dop853",
                     tableau: tuple[Any, Any, Any] | None = None) -> ca.Function:
    """One explicit Runge-Kutta step of ``x' = rhs(t, x, p, d)`` with the time carried along.

    Parameters
    ----------
    rhs : casadi.Function
        ``(t, x, p, d) -> (xdot, ...)`` as :func:`formation_rhs` with ``disturbance=True``
        (only the first output is used; ``p`` and ``d`` are held over the step).
    h : float
        Step length [s].
    method : str
        A key of :data:`RK_METHODS`.
    tableau : (A, b, c), optional
        Explicit coefficients overriding ``method`` (used by the tests).

    Returns
    -------
    casadi.Function
        ``step(z, p, d) -> z_next`` with ``z = [t; x]``.  SX (inlined, with common
        subexpressions eliminated) when ``rhs`` is an SX Function, else MX.
    """
    tableau = tableau if tableau is not None else butcher_tableau(method)
    sym = ca.SX if rhs.is_a("SXFunction") else ca.MX
    nx = rhs.numel_in(1)
    z, p, d = sym.sym("z", nx + 1), sym.sym("p", rhs.numel_in(2)), sym.sym("d", rhs.numel_in(3))
    t, x = z[0], z[1:]
    xn = explicit_stages(lambda ts, xs: rhs.call([ts, xs, p, d])[0], t, x, h, tableau)
    opts = {"cse": True} if sym is ca.SX else {}
    return ca.Function("rk_step", [z, p, d], [ca.vertcat(t + h, xn)], ["z", "p", "d"], ["z_next"], opts)


def dop853_error_weights() -> tuple[list[float], list[float]]:
    """Weights ``(E5, E3)`` (13 each, the last for f(t+h, x_next)) of DOP853's two error estimates.

    From SciPy's table ``scipy.integrate._ivp.dop853_coefficients`` (Hairer, Norsett &
    Wanner, *Solving ODEs I*, Section II.10).
    """
    from scipy.integrate._ivp import dop853_coefficients as dop
    return [float(v) for v in dop.E5], [float(v) for v in dop.E3]


def dop853_dense_coefficients() -> tuple[list[list[float]], list[float], list[list[float]]]:
    """DOP853's dense output: ``(A_extra, c_extra, D)`` of the 3 extra stages and the interpolant.

    From SciPy's table ``scipy.integrate._ivp.dop853_coefficients`` (``A[13:16]``,
    ``C[13:16]``, ``D``; Hairer, Norsett & Wanner, *Solving ODEs I*, Section II.10).  With
    the stages ``K`` (the 12 of the step, ``f(t+h, x_next)``, then the 3 extra ones,
    ``K_s = f(t + c_s h, x + h sum_j A_sj K_j)``), the 7 coefficient vectors of the
    interpolant are ``F0 = dx``, ``F1 = h K_0 - dx``, ``F2 = 2 dx - h (K_12 + K_0)``,
    ``F(3+r) = h sum_j D_rj K_j``, and ``x(t + th h) = x + th (F0 + (1-th) (F1 + th (F2 + ...))))``.
    """
    from scipy.integrate._ivp import dop853_coefficients as dop
    s = dop.N_STAGES + 1
    return ([[float(v) for v in row] for row in dop.A[s:]], [float(v) for v in dop.C[s:]],
            [[float(v) for v in row] for row in dop.D])


def embedded_runge_kutta_step(rhs: ca.Function, method: str = "dop853-adaptive",
                              tableau: tuple[Any, Any, Any] | None = None,
                              error_weights: tuple[Any, Any] | None = None) -> ca.Function:
    """One DOP853 step with its error estimate, for step-size control; the step ``h`` is an input.

    ``x_next`` is the 8th-order propagation formula (as :func:`runge_kutta_step`); the
    error norm is DOP853's (as SciPy's ``DOP853``): with ``sc = atol + rtol *
    max(|x|, |x_next|)``, ``e5 = h sum_j E5_j k_j / sc``, ``e3 = h sum_j E3_j k_j / sc``,
    ``err = |e5|^2 / sqrt((|e5|^2 + 0.01 |e3|^2) * nx)`` (0 when both vanish), where
    ``k_12 = f(t + h, x_next)`` is also returned (first stage of the next step, FSAL).
    A step is acceptable when ``err <= 1``.

    Parameters
    ----------
    rhs : casadi.Function
        ``(t, x, p, d) -> (xdot, ...)`` as for :func:`runge_kutta_step`.
    method : str
        ``"dop853-adaptive"`` (the only embedded pair).
    tableau, error_weights : optional
        Overrides of ``(A, b, c)`` and ``(E5, E3)`` (used by the tests).

    Returns
    -------
    casadi.Function
        ``astep(z, p, d, h, k0, tol) -> (z_next, k_next, err)`` with ``z = [t; x]``,
        ``k0 = f(t, x)``, ``tol = [rtol, atol]``.  SX when ``rhs`` is an SX Function.
    """
    if method not in ADAPTIVE_METHODS:
        raise SpecError("simulation.method", f"expected one of {', '.join(ADAPTIVE_METHODS)}, got {method!r}")
    A, b, c = tableau if tableau is not None else butcher_tableau(method)
    E5, E3 = error_weights if error_weights is not None else dop853_error_weights()
    sym = ca.SX if rhs.is_a("SXFunction") else ca.MX
    nx = rhs.numel_in(1)
    z, p, d = sym.sym("z", nx + 1), sym.sym("p", rhs.numel_in(2)), sym.sym("d", rhs.numel_in(3))
    h, k0, tol = sym.sym("h"), sym.sym("k0", nx), sym.sym("tol", 2)
    t, x = z[0], z[1:]

    def combine(base: Any, weights: Sequence[float], ks: Sequence[Any]) -> Any:
        terms = [(h * float(w)) * kk for w, kk in zip(weights, ks) if w != 0]
        total = reduce(operator.add, terms) if terms else 0
        return total if base is None else base + total

    k: list[Any] = [k0]
    for s in range(1, len(b)):
        xs = combine(x, A[s][:s], k)
        k.append(rhs.call([t + float(c[s]) * h, xs, p, d])[0])
    xn = combine(x, b, k)
    kn = rhs.call([t + h, xn, p, d])[0]
    ks = k + [kn]
    scale = tol[1] + tol[0] * ca.fmax(ca.fabs(x), ca.fabs(xn))
    e5 = ca.sumsqr(combine(None, E5, ks) / scale)
    e3 = ca.sumsqr(combine(None, E3, ks) / scale)
    denom = e5 + 0.01 * e3
    err = ca.if_else(denom > 0, e5 / ca.sqrt(denom * nx), 0)
    opts = {"cse": True} if sym is ca.SX else {}
    return ca.Function("astep", [z, p, d, h, k0, tol], [ca.vertcat(t + h, xn), kn, err],
                       ["z", "p", "d", "h", "k0", "tol"], ["z_next", "k_next", "err"], opts)




def method_coefficients(method: str = "dop853-adaptive", *, tableau: Any = None, error_weights: Any = None,
                        dense_coefficients: Any = None) -> tuple[int, int, int, np.ndarray]:
    """The coefficient array the adaptive C driver reads: ``(stages, extra, dense_rows, coef)``.

    ``coef`` concatenates A (stages x stages, row-major), b, c, E5, E3, A_extra, c_extra and
    D (see ``numeric/c/adaptive_driver.c``); from :func:`butcher_tableau`,
    :func:`dop853_error_weights` and :func:`dop853_dense_coefficients` unless overridden (tests).
    """
    if method not in ADAPTIVE_METHODS:
        raise FormationVerifyError(f"no adaptive integrator for method {method!r}")
    A, b, c = tableau if tableau is not None else butcher_tableau(method)
    E5, E3 = error_weights if error_weights is not None else dop853_error_weights()
    AX, CX, DD = dense_coefficients if dense_coefficients is not None else dop853_dense_coefficients()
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
