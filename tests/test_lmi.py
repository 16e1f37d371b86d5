"""LMI decay rates against independent ground truth: eigenvalues and monodromy matrices."""
import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from formation_verify.certify import subsystem_certificate
from formation_verify.expr import T as t, parse_expression
from formation_verify.lmi import family, solve_constant


def monodromy_rate(A, w0, period):
    """Independent Floquet rate: integrate Phi' = A(w0(t)) Phi over one period (rtol 1e-12)."""
    n = A(0.0).shape[0]
    sol = solve_ivp(lambda s, y: (A(w0(s)) @ y.reshape(n, n)).ravel(), (0, period), np.eye(n).ravel(),
                    rtol=1e-12, atol=1e-14, method="DOP853")
    mu = np.linalg.eigvals(sol.y[:, -1].reshape(n, n))
    return -np.log(np.max(np.abs(mu))) / period


def kin(c2):
    return lambda w: np.array([[-c2, w], [-w, 0.0]])


def dyn(c3, c4):
    return lambda w: np.array([[0, -1, w], [c3, -c4, 0], [-w, 0, 0]], dtype=float)


def test_matrices_are_derived():
    f = family("kinematic", "nominal", {"c2": 5})
    assert f.A0 == sp.Matrix([[-5, 0], [0, 0]]) and f.A1 == sp.Matrix([[0, 1], [-1, 0]])
    f = family("dynamic", "nominal", {"c3": 12, "c4": 5})
    assert f.A0 + 3 * f.A1 == sp.Matrix([[0, -1, 3], [12, -5, 0], [-3, 0, 0]])
    assert family("kinematic", "heading", {"c1": 2}).A0 == sp.Matrix([[-2]])
    assert family("dynamic", "heading", {"c5": 10, "c6": 10}).A0 == sp.Matrix([[0, -1], [10, -10]])


@pytest.mark.parametrize("model,gains,w0", [
    ("kinematic", {"c1": 2, "c2": 5}, 3), ("kinematic", {"c1": 1, "c2": 10}, 3),
    ("kinematic", {"c1": 1, "c2": 1}, "1/2"), ("dynamic", {"c3": 12, "c4": 5}, 3),
    ("dynamic", {"c3": 17, "c4": 5}, 3), ("dynamic", {"c3": 2, "c4": 3}, 1)])
def test_constant_route_sound_and_tight(model, gains, w0):
    full = {"c1": 1, "c2": 1, "c3": 1, "c4": 1, "c5": 10, "c6": 10, **gains}
    cert, why = subsystem_certificate(model, "nominal", full, sp.Rational(w0))
    assert cert is not None, why
    A = (kin(full["c2"]) if model == "kinematic" else dyn(full["c3"], full["c4"]))(float(sp.Rational(w0)))
    true = -np.max(np.linalg.eigvals(A).real)
    assert 0.99 * true <= cert.rate_float <= true


@pytest.mark.parametrize("model,gains", [("kinematic", {"c1": 3}), ("dynamic", {"c5": 10, "c6": 10}),
                                         ("dynamic", {"c5": 4, "c6": 1})])
def test_heading_rates(model, gains):
    fam = family(model, "heading", gains)
    cert, _ = subsystem_certificate(model, "heading", gains, sp.Integer(3))
    true = -np.max(np.linalg.eigvals(np.array(fam.A0.evalf(), dtype=float)).real)
    assert 0.99 * true <= cert.rate_float <= true


def test_polytopic_route_sound():
    w0 = parse_expression("3 + exp(-t)", key="w0")  # in [3, 4], not periodic: route (b)
    cert, why = subsystem_certificate("kinematic", "nominal", {"c2": 5}, w0)
    assert cert is not None and cert.route == "polytopic", why
    for w in (3.0, 3.5, 4.0):  # every constant signal in [3, 4] is admissible
        assert cert.rate_float <= -np.max(np.linalg.eigvals(kin(5)(w)).real)
    assert cert.rate_float >= 0.7 * 2.5  # frozen rates are all 2.5; one common P costs some rate


def test_periodic_positive_signal_best_route_sound():
    w0 = parse_expression("3 + sin(t)", key="w0")  # polytopic and periodic both apply; best kept
    cert, why = subsystem_certificate("kinematic", "nominal", {"c2": 5}, w0)
    assert cert is not None, why
    assert cert.rate_float <= monodromy_rate(kin(5), lambda s: 3 + np.sin(s), 2 * np.pi)


@pytest.mark.slow
@pytest.mark.parametrize("model,gains,A", [
    ("kinematic", {"c2": 5}, kin(5)),
    ("dynamic", {"c3": 12, "c4": 5}, dyn(12, 5))])
def test_periodic_route_sound_and_tight(model, gains, A):
    w0 = parse_expression("3*sin(t)", key="w0")
    cert, why = subsystem_certificate(model, "nominal", gains, w0)
    assert cert is not None and cert.route == "periodic", why
    floquet = monodromy_rate(A, lambda s: 3 * np.sin(s), 2 * np.pi)
    assert 0.9 * floquet <= cert.rate_float <= floquet


def test_no_common_quadratic_lyapunov_for_sign_changing_w0():
    # with w0 in [-3, 3] the vertex w = 0 of the kinematic family is not Hurwitz: route (b) must fail
    from formation_verify.lmi import solve_polytopic
    assert not solve_polytopic(family("kinematic", "nominal", {"c2": 5}), -3.0, 3.0).found


def test_unstable_constant_not_found():
    assert not solve_constant(family("kinematic", "nominal", {"c2": 5}), 0.0).found
