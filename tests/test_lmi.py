"""LMI decay rates against independent ground truth: eigenvalues and monodromy matrices."""
import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from formation_verify.certification.family import family
from formation_verify.certification.routes import constant, polytopic
from formation_verify.certification.subsystem import select_certificate
from formation_verify.expr import T as t, parse_expression


def subsystem_certificate(*args):
    sel = select_certificate(*args)
    return sel.certificate, sel.reason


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
    from formation_verify.certification import routes

    w0 = parse_expression("3 + exp(-t)", key="w0")  # in [3, 4], not periodic: route (b)
    with routes.without("converging"):  # route (f) takes a settling reference when it is registered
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
    import flint
    fam = family("kinematic", "nominal", {"c2": 5})
    assert not polytopic.propose_on(fam, flint.fmpq(-3), flint.fmpq(3), sp.Integer(0)).found


def test_unstable_constant_not_found():
    import flint
    assert not constant.propose_at(family("kinematic", "nominal", {"c2": 5}), flint.fmpq(0), sp.Integer(0)).found


# -- route (d): the explicit PE bound never exceeds the true rate -----------------------------
def _pe_bound_rates(c, mu, T, bw, bd):
    """Route (d) constants for exact (sympy) c, mu, T, bw, bd: (upper endpoints as floats, balls)."""
    import flint

    from formation_verify.arith import arb_eval, ball_bounds, rational_down
    from formation_verify.certification.routes.pe_bound import choose_parameters, decay_bound
    delta, a, _ = choose_parameters(*(float(x) for x in (c, mu, T, bw, bd)))
    ev = lambda x: arb_eval(sp.sympify(x), flint.arb(0))  # noqa: E731
    got = decay_bound(ev(c), ev(mu), ev(T), ev(bw), ev(bd), rational_down(delta, 6), rational_down(a, 6))
    return {k: float(ball_bounds(v)[1]) for k, v in got.items()}, got


@pytest.mark.parametrize("c", [sp.Rational(1, 2), 2, 5])
@pytest.mark.parametrize("w", [sp.Rational(1, 2), 3])
@pytest.mark.parametrize("T", [1, 2])
def test_pe_bound_below_eigenvalue_rate(c, w, T):
    """Route (d) applied to a constant w0 (mu = w^2 T exactly): below -alpha(A), and positive."""
    rates, _ = _pe_bound_rates(c, w**2 * T, T, w, 0)
    true = -max(np.linalg.eigvals(kin(float(c))(float(w))).real)
    assert 0 < rates["lambda_prime"] < rates["lambda"] <= true


@pytest.mark.parametrize("c", [1, 5])
@pytest.mark.parametrize("amp", [1, 3])
def test_pe_bound_below_floquet_rate(c, amp):
    """Route (d) applied to amp*sin t (mu = amp^2 pi exactly over T = 2 pi): below the Floquet rate."""
    rates, _ = _pe_bound_rates(c, amp**2 * sp.pi, 2 * sp.pi, amp, amp)
    true = monodromy_rate(kin(float(c)), lambda s: amp * np.sin(s), 2 * np.pi)
    assert 0 < rates["lambda"] <= true


def test_pe_bound_transition_bound_holds_quasi_periodic():
    """The claimed |Phi(t, t0)| <= k e^{-lambda (t - t0)} on sin t + sin(sqrt 2 t), several t0 (simulation)."""
    from formation_verify.certification.reference import pe_constants
    w0 = parse_expression("sin(t) + sin(sqrt(2)*t)", key="w0")
    pe = pe_constants(w0, t)
    rates, _ = _pe_bound_rates(5, pe.mu, pe.T, 2, 1 + sp.sqrt(2))
    lam, k = rates["lambda"], rates["k"]
    A = kin(5.0)
    f = lambda s: np.sin(s) + np.sin(np.sqrt(2) * s)  # noqa: E731
    for t0 in (0.0, 3.7, 111.0):
        ts = np.linspace(t0, t0 + 60, 121)
        sol = solve_ivp(lambda s, y: (A(f(s)) @ y.reshape(2, 2)).ravel(), (t0, t0 + 60), np.eye(2).ravel(),
                        t_eval=ts, rtol=1e-10, atol=1e-12)
        norms = [np.linalg.norm(sol.y[:, j].reshape(2, 2), 2) for j in range(len(ts))]
        assert np.all(np.array(norms) <= k * np.exp(-lam * (ts - t0)) * (1 + 1e-9))


def test_pe_bound_route_refusals(monkeypatch):
    """The dynamic (32) fails the Theorem 2.1 hypotheses: refused; an undecided PE reference: refused.

    Route (d) on its own: routes (e') torus-step and (e) torus, which certify both quasi-periodic cases, are taken out
    of the registry (tests/test_torus.py, tests/test_torus_step.py cover them).
    """
    import formation_verify.certification.routes as routes

    monkeypatch.setattr(routes, "REGISTRY", tuple(r for r in routes.REGISTRY if r.name not in ("torus", "torus-step")))
    q = parse_expression("sin(t) + sin(sqrt(2)*t)", key="w0")
    cert, why = subsystem_certificate("dynamic", "nominal", {"c3": 12, "c4": 5}, q)
    assert cert is None and "Theorem 2.1" in why
    cert, why = subsystem_certificate("kinematic", "nominal", {"c2": 5},
                                      parse_expression("sin(t)*(2 + sin(sqrt(2)*t))", key="w0"))
    assert cert is None and "PE (11) not validated" in why
    cert, why = subsystem_certificate("kinematic", "nominal", {"c2": 5}, q)
    assert cert is not None and cert.route == "pe-bound" and cert.pe_bound["conservative"] is True
