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


# -- bounds (19) for abs, sign, min, max, floor and piecewise signals (issue 9, item 3) --------------
import json  # noqa: E402

import flint  # noqa: E402

from formation_verify.arith import arb_eval, ball_bounds  # noqa: E402
from formation_verify.certification import Certificate, certify, recheck  # noqa: E402
from formation_verify.certification.family import family, floquet_rate  # noqa: E402
from formation_verify.spec import spec_from_dict  # noqa: E402
from formation_verify.certification.reference import NoEnclosure, interval_enclosure  # noqa: E402

BOUNDED = [("abs(sin(t))", 1), ("3 + sign(sin(t))", 4), ("min(sin(t), 0.5)", 1), ("max(sin(t), cos(t))", 1),
           ("floor(sin(t))", 1), ("floor(t) - 2*floor(t/2)", 2), ("2*sign(sin(t)) - abs(cos(2*t))", 3),
           ("1/(1 + abs(sin(t)))", 1), ("min(t, 1)", 1), ("max(abs(sin(t)), floor(cos(t)))", 1)]


def _samples(text):
    f = sp.lambdify(t, w(text), modules=[{"sign": np.sign, "floor": np.floor}, "numpy"])
    ts = np.concatenate([np.linspace(0, 200, 40001), np.array([0.0, np.pi, 2 * np.pi, 1e4 + 0.5])])
    return np.abs(np.broadcast_to(f(ts), ts.shape))


@pytest.mark.parametrize("text,bound", BOUNDED)
def test_bounds_19_piecewise(text, bound):
    """Each bound is established, is the stated value (or tighter), and no sample exceeds it."""
    chk, b = sup_bound(w(text), t, label="w0")
    assert chk.verdict == VERIFIED, chk.evidence
    assert b <= bound and float(b) >= _samples(text).max() - 1e-12


@pytest.mark.parametrize("text", ["t*abs(sin(t))", "abs(t*sin(t))", "t*sign(sin(t))", "floor(t)",
                                  "floor(t) - floor(t/2)", "max(t, 1)", "1/sin(t)", "sqrt(t)*sign(sin(t))",
                                  "floor(t)*sign(sin(t))", "max(sin(t), 1/t)"])
def test_bounds_19_unbounded_never_bounded(text):
    """Broken inputs: unbounded (or undefined) signals are refuted or inconclusive, never bounded.

    ``floor(t) - floor(t/2)`` grows like t/2; sympy's AccumBounds encloses it in [0, 0], which
    the bound used to report -- the piecewise enclosure now decides every floor.
    """
    chk, b = sup_bound(w(text), t, label="w0")
    assert chk.verdict != VERIFIED and b is None, chk.evidence


def test_bounds_19_jump_derivative_named():
    """|w0'| of a signal with jumps is not bounded: the reason names the impulse, the bound of |w0| stays."""
    chk, _ = sup_bound(sp.diff(w("3 + sign(sin(t))"), t), t, label="w0'")
    assert chk.verdict != VERIFIED and "jump" in chk.evidence
    chk, b = sup_bound(sp.diff(w("floor(t) - 2*floor(t/2)"), t), t, label="w0'")
    assert chk.verdict != VERIFIED and b is None
    chk, b = sup_bound(sp.diff(w("abs(sin(t))"), t), t, label="w0'")  # Lipschitz: |w0'| <= 1 a.e.
    assert chk.verdict == VERIFIED and b == 1


@pytest.mark.parametrize("text", [text for text, _ in BOUNDED] + ["exp(-t)*sign(cos(t))", "atan(t) - floor(t/3)"])
def test_interval_enclosure_contains_samples(text):
    lo, hi = interval_enclosure(w(text), t, sp.Integer(0), sp.Integer(50))
    f = sp.lambdify(t, w(text), modules=[{"sign": np.sign, "floor": np.floor}, "numpy"])
    vals = np.broadcast_to(f(np.linspace(0, 50, 20001)), (20001,))
    assert float(lo) <= vals.min() + 1e-12 and vals.max() - 1e-12 <= float(hi)


def test_interval_enclosure_refuses_what_it_cannot_enclose():
    for text in ("1/sin(t)", "tan(t)", "sqrt(sin(t))"):
        with pytest.raises(NoEnclosure):
            interval_enclosure(w(text), t)


def test_arb_sign_and_sympy_names():
    assert ball_bounds(arb_eval(w("sign(t - 1)"), flint.arb(3, 1))) == (1, 1)
    lo, hi = ball_bounds(arb_eval(w("sign(t - 1)"), flint.arb(1, 1)))
    assert lo <= -1 and hi >= 1  # a ball containing 0: [-1, 1]
    assert w("Abs(sin(t)) + Min(t, 1) + Max(t, 2)") == w("abs(sin(t)) + min(t, 1) + max(t, 2)")


def test_abs_sin_certified_below_floquet():
    """End to end: |sin t| passes (19) and PE, route (c) certifies a rate, never above the Floquet exponent."""
    cert = certify(spec_from_dict({"model": "kinematic", "robots": 1, "gains": {"c1": 2, "c2": 5},
                                   "reference": {"v0": "15", "w0": "abs(sin(t))"}}))
    assert cert.certified, cert.reason
    data = json.loads(json.dumps(cert.to_json()))
    assert recheck(Certificate.from_json(data)).ok  # the saved file re-checks in exact arithmetic
    rate = cert.nominal_rate
    truth = floquet_rate(family("kinematic", "nominal", {"c2": 5}), lambda s: abs(np.sin(s)), np.pi, rtol=1e-10)
    assert 0 < rate <= truth
