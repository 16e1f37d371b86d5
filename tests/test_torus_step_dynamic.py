"""Route (e') torus-step, dynamic model (32): issue 9's 80 % target on the four quasi-periodic cases, with the
default search, against an independent QR Lyapunov-exponent estimate (never above it)."""
import pytest
import sympy as sp

from formation_verify.certification.family import family
from formation_verify.certification.routes import check_lyapunov, torus_step
from formation_verify.claims import VERIFIED
from formation_verify.expr import T, parse_expression
from test_torus import QP1, QP2, qr_exponent


@pytest.mark.slow
@pytest.mark.parametrize("c3", [12, 17])
@pytest.mark.parametrize("text", [QP1, QP2])
def test_torus_step_dynamic_80_percent_never_above(c3, text):
    """c3 = 12 (paper robot 1) and 17 (robots 2-5), c4 = 5: route (e) reached 30 / 70 / 70 / 88 % here."""
    fam = family("dynamic", "nominal", {"c3": c3, "c4": 5})
    w0 = parse_expression(text, key="w0")
    prop = torus_step.propose(fam, w0)
    assert prop is not None and prop.found
    chk = check_lyapunov(prop.certificate)
    assert chk.verdict == VERIFIED, chk.evidence
    rate, truth = prop.certificate.rate_float, qr_exponent(fam, sp.lambdify(T, w0, "numpy"))
    assert 0.8 * truth <= rate <= truth * 1.01 + 1e-3, (rate, truth)
