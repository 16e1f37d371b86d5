"""Route (e') torus-step, dynamic model (32): issue 9's 80 % target on the four quasi-periodic cases, with the
default search, against an independent QR Lyapunov-exponent estimate (never above it)."""
import pytest

from formation_verify.certification.family import family
from formation_verify.certification.routes import torus_step
from formation_verify.expr import parse_expression
from test_torus import QP1, QP2, certified_and_truth


@pytest.mark.slow
@pytest.mark.parametrize("c3", [12, 17])
@pytest.mark.parametrize("text", [QP1, QP2])
def test_torus_step_dynamic_80_percent_never_above(c3, text):
    """c3 = 12 (paper robot 1) and 17 (robots 2-5), c4 = 5: route (e) reached 30 / 70 / 70 / 88 % here."""
    cert, truth = certified_and_truth(torus_step, family("dynamic", "nominal", {"c3": c3, "c4": 5}),
                                      parse_expression(text, key="w0"))
    assert 0.8 * truth <= cert.rate_float <= truth * 1.01 + 1e-3, (cert.rate_float, truth)
