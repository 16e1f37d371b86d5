"""PE constants (11) and bounds (19): exact values, validated lower bounds, refusals."""
import numpy as np
import pytest
import sympy as sp
from scipy.integrate import quad

from formation_verify.claims import REFUTED, VERIFIED
from formation_verify.expr import T as t, parse_expression
from formation_verify.certification.reference import mu_curve, mu_of_T, pe_constants, persistently_exciting, sup_bound
from formation_verify.report.plots import plot_mu_curve


def w(text):
    return parse_expression(text, key="reference.w0")


def test_constant_and_periodic_exact():
    r = pe_constants(w("3"), t)
    assert r.check.verdict == VERIFIED and r.mu == 9 and r.T == 1 and r.exact
    r = pe_constants(w("3*sin(t)"), t)
    assert r.check.verdict == VERIFIED and r.exact and sp.simplify(r.mu - 9 * sp.pi) == 0
    assert sp.simplify(r.T - 2 * sp.pi) == 0
    check, pair = persistently_exciting(w("3*sin(t)"), t)  # signature kept for the proofs
    assert check.holds and pair == (r.mu, r.T)


@pytest.mark.parametrize("text", ["0", "exp(-t)", "1/(1+t)", "sin(sqrt(t))", "sin(sqrt(t))**2"])
def test_non_pe_refused(text):
    r = pe_constants(w(text), t)
    assert r.check.verdict == REFUTED, r.check.evidence
    assert persistently_exciting(w(text), t)[1] is None


def test_undecided_is_not_verified():
    # a product of incommensurate oscillations: PE in truth, but not of a form the module can bound
    assert pe_constants(w("sin(t)*(2 + sin(sqrt(2)*t))"), t).check.verdict != VERIFIED


def _brute_inf(f, T, horizon=4000.0, n=1_000_001):
    from scipy.integrate import cumulative_trapezoid
    ts = np.linspace(0, horizon, n)
    F = cumulative_trapezoid(f(ts) ** 2, ts, initial=0)
    k = int(round(T / (ts[1] - ts[0])))
    return float(np.min(F[k:] - F[:-k]))


@pytest.mark.parametrize("text,f", [
    ("sin(t) + sin(sqrt(2)*t)", lambda s: np.sin(s) + np.sin(np.sqrt(2) * s)),
    ("2 + sin(t) + cos(sqrt(3)*t)", lambda s: 2 + np.sin(s) + np.cos(np.sqrt(3) * s)),
    ("sin(t + 1) - 3*cos(sqrt(5)*t)/2", lambda s: np.sin(s + 1) - 1.5 * np.cos(np.sqrt(5) * s)),
])
def test_quasi_periodic_validated_lower_bound(text, f):
    """Incommensurate frequencies: mu is a validated lower bound for ALL t (torus), below brute force."""
    from formation_verify.certification.reference import window_bound_holds
    r = pe_constants(w(text), t)
    assert r.check.verdict == VERIFIED and not r.exact and r.method == "torus"
    brute = _brute_inf(f, float(r.T))
    assert 0 < float(r.mu) <= brute
    assert float(r.mu) >= 0.5 * brute  # and not uselessly loose
    assert window_bound_holds(w(text), t, r.T, r.mu)
    assert not window_bound_holds(w(text), t, r.T, sp.nsimplify(1.05 * brute))  # a false claim is rejected


def test_trig_sup_bound():
    chk, b = sup_bound(w("sin(t) + sin(sqrt(2)*t)"), t, label="w0")
    assert chk.holds and b == 2


def test_mu_curve_quasi_periodic():
    f = lambda s: np.sin(s) + np.sin(np.sqrt(2) * s)  # noqa: E731
    curve = mu_curve(w("sin(t) + sin(sqrt(2)*t)"), t, [sp.pi, 4 * sp.pi])
    for c in curve:
        assert not c["exact"] and 0 <= c["mu"] <= _brute_inf(f, c["T"])


def test_bounds_19():
    chk, b = sup_bound(w("3*sin(t)"), t, label="w0")
    assert chk.holds and b == 3
    chk, b = sup_bound(sp.diff(w("sin(t**2)"), t), t, label="w0'")
    assert chk.verdict == REFUTED and b is None  # 2 t cos(t^2) is unbounded


def test_enclosure_lower_bound():
    r = pe_constants(w("3 + exp(-t)"), t)
    assert r.check.holds and r.mu == 9 and not r.exact


@pytest.mark.parametrize("T", [0.5, 1.0, 2.0, 4.0])
def test_mu_curve_is_a_lower_bound(T):
    sig = lambda s: (3 * np.sin(s)) ** 2  # noqa: E731
    brute = min(quad(sig, s, s + T)[0] for s in np.linspace(0, 2 * np.pi, 721))
    mu, exact = mu_of_T(w("3*sin(t)"), t, sp.nsimplify(T))
    assert not exact and 0 <= mu <= brute + 1e-9
    assert mu >= brute - 0.2 * T  # and not uselessly loose


def test_mu_exact_at_period_multiples(tmp_path):
    mu, exact = mu_of_T(w("3*sin(t)"), t, 4 * sp.pi)
    assert exact and mu == pytest.approx(18 * np.pi)
    curve = mu_curve(w("3*sin(t)"), t, [1, 2 * sp.pi], grid=50)
    assert curve[1]["exact"] and not curve[0]["exact"]
    fig = plot_mu_curve(curve, tmp_path / "mu.png")
    assert fig.axes and (tmp_path / "mu.png").read_bytes()[:4] == b"\x89PNG"
