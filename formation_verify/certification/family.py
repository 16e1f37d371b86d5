"""The linear subsystems ``x' = (A0 + w A1) x`` of (20)/(32) and (17b)/(30), derived, never typed in.

:func:`family` takes the derived rows of the cascade decomposition (4)
(:func:`formation_verify.symbolic.cascade.f1_rows` for x1, :func:`~formation_verify.symbolic.cascade.f2_rows`
for x2) of robot 1 of a one-robot stack, forms their sympy Jacobian with respect to the
subsystem state, checks that the rows are linear in the state and affine in the symbol
``w_0`` and returns ``A(w) = A0 + w A1`` with the gains substituted exactly.  This gives
``[[-c2, w], [-w, 0]]`` on (e_x, e_y) for (20), ``[[0, -1, w], [c3, -c4, 0], [-w, 0, 0]]`` on
(e_x, e_v, e_y) for (32), ``-c1`` for (17b) and ``[[0, -1], [c5, -c6]]`` for (30).  Every
robot's nominal subsystem has the same ``w_0(t)`` (at x2 = 0 every ``w_k`` equals ``w_0``), so
robots with equal gains share one certificate.

Independent numeric ground truths, used to bracket the solver, to label tightness and by the
tests (never as a proof): :func:`spectral_rate` (constant w), :func:`floquet_rate` (periodic w),
:func:`torus_lyapunov_rate` (two-frequency quasi-periodic w, QR Lyapunov exponent) and
:func:`rate_estimate`, which picks one of them for a reference (the limit's spectral rate for a
settling reference such as ``2 - exp(-t)``).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Callable, Mapping

import numpy as np
import sympy as sp
from scipy.integrate import solve_ivp

from formation_verify.certification.reference import period_of, settling_limit, trig_terms
from formation_verify.defaults import FLOQUET_RTOL, TORUS_ESTIMATE_HORIZON, TORUS_ESTIMATE_PHASES, TORUS_STEP
from formation_verify.expr import T, parse_constant
from formation_verify.models import get_model
from formation_verify.symbolic.cascade import f1_rows, f2_rows
from formation_verify.symbolic.stacked import Stack, robot
from formation_verify.symbolic.symbols import PAIR

__all__ = ["SUBSYSTEMS", "Family", "family", "gain_dependence", "spectral_rate", "floquet_rate", "rk4",
           "torus_lyapunov_rate", "RateEstimate", "rate_estimate"]

#: The two subsystems of the cascade split (4): x1 (``"nominal"``) and x2 (``"heading"``).
SUBSYSTEMS = ("nominal", "heading")


@dataclass(frozen=True)
class Family:
    """A linear subsystem ``x' = (A0 + w A1) x`` derived from the cascade rows.

    Attributes
    ----------
    model, subsystem : str
        The registered model's name and ``"nominal"`` (x1) or ``"heading"`` (x2).
    equation : str
        The equation label the model declares for the subsystem, e.g. ``"(20)"``.
    state : tuple of str
        Names of the state components in order (``"ex", "ey"``, ...).
    A0, A1 : sympy.Matrix
        Exact matrices with the gains substituted.
    gains : mapping of str to sympy.Rational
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
        return self.A0f + w * self.A1f

    @property
    def A0f(self) -> np.ndarray:
        """A0 as floats."""
        return np.array(self.A0.evalf(), dtype=float)

    @property
    def A1f(self) -> np.ndarray:
        """A1 as floats."""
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
    model : str
        The name of a registered model (:func:`formation_verify.models.get_model`).
    subsystem : {"nominal", "heading"}
    gains : mapping
        Gain name -> exact value (sympy number, int, Fraction or string); only the gains
        that occur in the matrix are needed.  Strings (from a certificate file) are read
        through the whitelist parser.
    """
    A0, A1, state, names = _symbolic(model, subsystem)
    equation = get_model(model).equations[subsystem]
    used = {names[s] for s in (A0.free_symbols | A1.free_symbols)}
    values = {}
    for name in sorted(used):
        if name not in gains:
            raise KeyError(f"gain {name} is needed by {equation}")
        # gains may come from a certificate file: read them exactly, through the whitelist
        values[name] = parse_constant(gains[name] if isinstance(gains[name], (int, float)) else str(gains[name]),
                                      key=f"gains.{name}")
    sub = {s: values[n] for s, n in names.items() if n in values}
    return Family(model, subsystem, equation, state,
                  A0.xreplace(sub), A1.xreplace(sub), values)


def gain_dependence(model: str, subsystem: str) -> tuple[sp.Matrix, sp.Matrix, dict[str, sp.Symbol]]:
    """The derived ``A0(g), A1(g)`` of the subsystem with the gains left symbolic, and gain name -> symbol.

    Region certificates (:mod:`formation_verify.certification.regions`) read the gain dependence
    from here to decide multi-affinity on the derivation itself.
    """
    A0, A1, _, names = _symbolic(model, subsystem)
    return A0, A1, {name: sym for sym, name in names.items()}


def spectral_rate(A: np.ndarray) -> float:
    """``-alpha(A)``: minus the largest real part of the eigenvalues (true decay rate, constant w)."""
    return float(-np.max(np.linalg.eigvals(A).real))


def floquet_rate(fam: Family, w0: Callable[[float], float], period: float, *, rtol: float = FLOQUET_RTOL) -> float:
    """``-max log|mu| / T`` over the Floquet multipliers mu of ``x' = A(w0(t)) x`` (numeric)."""
    n = fam.size
    A0, A1 = fam.A0f, fam.A1f

    def rhs(t, y):
        return ((A0 + w0(t) * A1) @ y.reshape(n, n)).ravel()

    sol = solve_ivp(rhs, (0.0, period), np.eye(n).ravel(), rtol=rtol, atol=rtol * 1e-2, method="DOP853")
    mono = sol.y[:, -1].reshape(n, n)
    return float(-np.log(np.max(np.abs(np.linalg.eigvals(mono)))) / period)


def rk4(f: Callable, y: np.ndarray, t0: float, t1: float, steps: int) -> np.ndarray:
    """Classical Runge-Kutta with ``steps`` fixed steps from t0 to t1 (float stage of the torus route and estimates)."""
    h = (t1 - t0) / steps
    t = t0
    for _ in range(steps):
        k1 = f(t, y)
        k2 = f(t + h / 2, y + h / 2 * k1)
        k3 = f(t + h / 2, y + h / 2 * k2)
        k4 = f(t + h, y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += h
    return y


_TORUS_CACHE: dict = {}


def torus_lyapunov_rate(fam: Family, c0: float, om1: float, r1: float, om2: float, r2: float, *,
                        horizon: float = TORUS_ESTIMATE_HORIZON, phases: int = TORUS_ESTIMATE_PHASES,
                        step: float = TORUS_STEP) -> float:
    """Top Lyapunov exponent (as a decay rate) of ``x' = A(c0 + r1 sin(om1 t) + r2 sin(om2 t + phi)) x`` (numeric).

    QR re-orthonormalisation (RK4, step ``step``) over ``horizon`` seconds for ``phases``
    phases phi; the slowest phase's rate.  Memoized (the torus route and the tightness label ask twice).
    """
    key = (fam.model, fam.subsystem, tuple(sorted((k, str(v)) for k, v in fam.gains.items())),
           c0, om1, r1, om2, r2, horizon, phases, step)
    if key in _TORUS_CACHE:
        return _TORUS_CACHE[key]
    n = fam.size
    A0, A1 = fam.A0f, fam.A1f
    ph = np.linspace(0.0, 2 * np.pi, phases, endpoint=False)

    def f(t, X):
        w = (c0 + r1 * np.sin(om1 * t) + r2 * np.sin(ph + om2 * t))[:, None, None]
        return (A0 + w * A1) @ X

    X = np.broadcast_to(np.eye(n), (phases, n, n)).copy()
    acc = np.zeros((phases, n))
    chunk, t = 2.0, 0.0
    while t < horizon:
        X = rk4(f, X, t, t + chunk, max(1, int(round(chunk / step))))
        q, r = np.linalg.qr(X)
        acc += np.log(np.abs(np.diagonal(r, axis1=1, axis2=2)))
        X = q
        t += chunk
    out = float(-np.max(acc / t))
    _TORUS_CACHE[key] = out
    return out


@dataclass(frozen=True)
class RateEstimate:
    """A numeric estimate of the true uniform decay rate of ``x' = A(w_0(t)) x`` and how it was obtained."""

    rate: float
    method: str


def rate_estimate(fam: Family, w0: sp.Expr) -> RateEstimate | None:
    """The numeric ground truth for the tightness label (never a proof), or None when there is none.

    Constant ``A`` (or constant ``w_0``): ``-alpha(A)``; periodic ``w_0``: the Floquet rate; a settling
    ``w_0 -> w_inf`` (:func:`~formation_verify.certification.reference.settling_limit`): ``-alpha(A(w_inf))``
    (a slow start on a bounded interval does not change the uniform rate); a two-frequency
    trigonometric polynomial: :func:`torus_lyapunov_rate`.
    """
    w0 = sp.sympify(w0)
    if not fam.depends_on_w or not w0.has(T):
        return RateEstimate(spectral_rate(fam.numeric(float(w0) if fam.depends_on_w else 0.0)), "spectral abscissa")
    period = period_of(w0, T)
    if period is not None:
        return RateEstimate(floquet_rate(fam, sp.lambdify(T, w0, "math"), float(period)), "Floquet multipliers")
    limit = settling_limit(w0, T)
    if limit is not None:
        return RateEstimate(spectral_rate(fam.numeric(limit)), f"spectral abscissa of the limit A({limit:.6g})")
    trig = trig_terms(w0, T)
    if trig is not None and len(trig[1]) == 2 and trig[0].is_real:
        (o1, r1), (o2, r2) = trig[1]
        return RateEstimate(torus_lyapunov_rate(fam, float(trig[0]), float(o1), float(r1), float(o2), float(r2)),
                            f"QR Lyapunov exponent over {TORUS_ESTIMATE_HORIZON:g} s, {TORUS_ESTIMATE_PHASES} phases")
    return None
