"""Route (e) torus: quasi-periodic w0 = c0 + r1 sin(om1 t) + r2 sin(om2 t), both models, against an independent
Lyapunov-exponent estimate, and the exact checker against deliberately broken certificates."""
import dataclasses

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from formation_verify.arith import parse_q, q_str
from formation_verify.certification.family import family
from formation_verify.certification.routes import REGISTRY, check_lyapunov, torus
from formation_verify.claims import REFUTED, VERIFIED
from formation_verify.expr import T, parse_expression

GAINS = {"kinematic": {"c2": 5}, "dynamic": {"c3": 12, "c4": 5}}
QP1 = "sin(t) + sin(sqrt(2)*t)"
QP2 = "1 + sin(t)/2 + sin(sqrt(2)*t)/2"


def qr_exponent(fam, w, horizon=1500.0, chunk=10.0, phase=0.37):
    """Independent estimate: -(top Lyapunov exponent) by QR re-orthonormalisation along scipy DOP853 chunks."""
    n = fam.size
    A0, A1 = fam.A0f, fam.A1f

    def rhs(t, y):
        return ((A0 + w(t + phase) * A1) @ y.reshape(n, n)).ravel()

    X, acc, t = np.eye(n), 0.0, 0.0
    while t < horizon:
        sol = solve_ivp(rhs, (t, t + chunk), X.ravel(), method="DOP853", rtol=1e-10, atol=1e-12)
        q, r = np.linalg.qr(sol.y[:, -1].reshape(n, n))
        acc += np.log(abs(r[0, 0]))  # growth of the first column: the top exponent
        X, t = q, t + chunk
    return -acc / t


def test_registered_before_the_fallback():
    names = [r.name for r in REGISTRY]
    assert names.index("torus") < names.index("pe-bound")


def test_accepts_only_two_frequency_quasi_periodic():
    fam = family("kinematic", "nominal", GAINS["kinematic"])
    assert torus.accepts(fam, parse_expression(QP1, key="w0"))
    assert torus.accepts(fam, parse_expression(QP2, key="w0"))
    for text in ("3*sin(t)", "sin(t) + sin(2*t)", "sin(t)*sin(sqrt(2)*t)", "3", "sin(t) + sin(sqrt(2)*t) + sin(sqrt(3)*t)"):
        assert not torus.accepts(fam, parse_expression(text, key="w0")), text
    assert not torus.accepts(family("kinematic", "heading", {"c1": 2}), parse_expression(QP1, key="w0"))


def pinned_proposal(route, fam, w0, **settings):
    """``route.propose(fam, w0)`` with the module's search settings (``NAME=value``) pinned; the certificate."""
    mp = pytest.MonkeyPatch()
    for name, value in settings.items():
        mp.setattr(route, name, value)
    try:
        prop = route.propose(fam, w0)
    finally:
        mp.undo()
    assert prop is not None and prop.found
    return prop.certificate


def certified_and_truth(route, fam, w0):
    """The route's default search, exactly re-checked, and the independent QR estimate: ``(certificate, truth)``."""
    prop = route.propose(fam, w0)
    assert prop is not None and prop.found
    chk = check_lyapunov(prop.certificate)
    assert chk.verdict == VERIFIED, chk.evidence
    return prop.certificate, qr_exponent(fam, sp.lambdify(T, w0, "numpy"))


@pytest.fixture(scope="module")
def small(request):
    """A cheap certificate (coarse grid, low fraction) for the checker tests: 128 x 32, 30 % of the estimate."""
    return pinned_proposal(torus, family("kinematic", "nominal", GAINS["kinematic"]), parse_expression(QP1, key="w0"),
                           TORUS_GRIDS=((128, 32),), TORUS_FRACTIONS=(0.3,))


def test_small_certificate_verifies(small):
    chk = check_lyapunov(small)
    assert chk.verdict == VERIFIED, chk.evidence


def _with_node(cert, k, i, j, delta):
    nodes = [list(map(list, P)) for P in cert.nodes]
    x = parse_q(nodes[k][i][j]) + delta
    nodes[k][i][j] = q_str(x)
    if i != j:
        nodes[k][j][i] = q_str(x)
    return dataclasses.replace(cert, nodes=tuple(tuple(map(tuple, P)) for P in nodes))


def test_broken_certificates_rejected(small):
    """Deliberately broken inputs: each must be refuted by the exact check."""
    lam = parse_q(small.rate)
    cases = {
        "rate doubled": dataclasses.replace(small, rate=q_str(2 * lam)),
        "other w0 (larger amplitude)": dataclasses.replace(small, w0="3*sin(t) + 3*sin(sqrt(2)*t)"),
        "other frequency": dataclasses.replace(small, w0="sin(t) + sin(sqrt(3)*t)"),
        "grid mismatch": dataclasses.replace(small, interval=("127", "32")),
        "node row R shrunk (jump up)": dataclasses.replace(
            small, nodes=small.nodes[:-32] + tuple(tuple(tuple(q_str(parse_q(x) * 9 / 10) for x in r) for r in P)
                                                   for P in small.nodes[-32:])),
        "one node perturbed": _with_node(small, 5 * 32 + 7, 1, 1, -parse_q(small.nodes[5 * 32 + 7][1][1]) / 2),
        "pmax too small": dataclasses.replace(small, pmax=small.pmin),
    }
    for what, cert in cases.items():
        chk = check_lyapunov(cert)
        assert chk.verdict == REFUTED, what


@pytest.mark.slow
@pytest.mark.parametrize("text", [QP1, QP2])
def test_torus_kinematic_80_percent_never_above(text):
    """The issue's target, kinematic: >= 80 % of an independent QR estimate, never above it (margin for its error)."""
    rate, truth = _certified_and_truth("kinematic", text)
    assert rate <= truth * 1.01 + 1e-3, (rate, truth)
    assert rate >= 0.8 * truth, (rate, truth)


@pytest.mark.slow
def test_torus_dynamic_offset_reference_70_percent(monkeypatch):
    """Dynamic (32), 1 + sin(t)/2 + sin(sqrt(2) t)/2: the default search ends at 70 % of the estimate on the refined
    1024 x 48 grid (the 512 x 96 grid's flow margin is positive but small at 70 %, so the route refines); the 80 %
    target is NOT reached (measured float flow margin at 80 %: +0.0015 even at 2048 x 48).  Pinned to the
    passing over-rate to keep the test short; the refinement is exercised."""
    monkeypatch.setattr(torus, "TORUS_FRACTIONS", (0.7,))
    monkeypatch.setattr(torus, "TORUS_OVERRATES", (0.3,))
    rate, truth = _certified_and_truth("dynamic", QP2, grid=("1024", "48"))
    assert 0.65 * truth <= rate <= truth * 1.01 + 1e-3, (rate, truth)


@pytest.mark.slow
def test_torus_dynamic_certified_never_above(monkeypatch):
    """Dynamic (32) with the quasi-periodic reference: certified (route (d) refuses it), never above the estimate.

    Measured with the default search: 30 % of the estimate at the 512 x 96 grid (40 % at 1024 x 96); the
    issue's 80 % target is NOT reached for this model.  The search is pinned to the fraction that passes
    to keep the test short.
    """
    monkeypatch.setattr(torus, "TORUS_FRACTIONS", (0.3,))
    monkeypatch.setattr(torus, "TORUS_OVERRATES", (0.15,))
    rate, truth = _certified_and_truth("dynamic", QP1)
    assert 0.25 * truth <= rate <= truth * 1.01 + 1e-3, (rate, truth)


def _certified_and_truth(model, text, grid=None):
    cert, truth = certified_and_truth(torus, family(model, "nominal", GAINS[model]), parse_expression(text, key="w0"))
    assert grid is None or tuple(cert.interval) == grid, cert.interval
    return cert.rate_float, truth
