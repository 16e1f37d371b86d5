"""The exact checker accepts true certificates and rejects every kind of tampering."""
import dataclasses
from fractions import Fraction

import flint
import pytest
import sympy as sp

from formation_verify.arith import arb_eval, principal_minors_nonneg, q_str
from formation_verify.certification.routes import check_lyapunov
from formation_verify.certification.routes.periodic import segment_enclosures
from formation_verify.certification.subsystem import select_certificate


def subsystem_certificate(*args):
    sel = select_certificate(*args)
    return sel.certificate, sel.reason
from formation_verify.expr import parse_expression


@pytest.fixture(scope="module")
def const_cert():
    cert, why = subsystem_certificate("dynamic", "nominal", {"c3": 12, "c4": 5}, sp.Integer(3))
    assert cert is not None, why
    return cert


@pytest.fixture(scope="module")
def periodic_cert():
    cert, why = subsystem_certificate("kinematic", "nominal", {"c2": 5}, parse_expression("3*sin(t)", key="w0"))
    assert cert is not None and cert.route == "periodic", why
    return cert


def _bump(text, factor):
    return q_str(flint.fmpq(*(Fraction(text) * Fraction(factor)).as_integer_ratio()))


def test_valid_certificates_pass(const_cert, periodic_cert):
    assert check_lyapunov(const_cert).holds
    assert check_lyapunov(periodic_cert).holds


def test_rate_increase_rejected(const_cert):
    bad = dataclasses.replace(const_cert, rate=_bump(const_cert.rate, "1.01"))
    assert not check_lyapunov(bad).holds


def test_altered_matrix_rejected(const_cert):
    nodes = [[list(r) for r in const_cert.nodes[0]]]
    nodes[0][0][0] = _bump(nodes[0][0][0], "0.5")
    assert not check_lyapunov(dataclasses.replace(const_cert, nodes=nodes)).holds
    nodes = [[list(r) for r in const_cert.nodes[0]]]
    nodes[0][0][1] = _bump(nodes[0][0][1], "1.0001")  # breaks symmetry
    assert not check_lyapunov(dataclasses.replace(const_cert, nodes=nodes)).holds


def test_other_gains_or_system_rejected(const_cert):
    assert not check_lyapunov(dataclasses.replace(const_cert, gains={"c3": "1", "c4": "5"})).holds
    A0 = [list(r) for r in const_cert.A0]
    A0[1][1] = "-50"
    assert not check_lyapunov(dataclasses.replace(const_cert, A0=A0)).holds
    assert not check_lyapunov(dataclasses.replace(const_cert, w0="2")).holds
    assert not check_lyapunov(dataclasses.replace(const_cert, pmin="0")).holds


def test_periodic_tampering_rejected(periodic_cert):
    segs = [list(s) for s in periodic_cert.segments]
    segs[10][1] = segs[10][0]  # shrink an enclosure: it no longer covers w0 on the segment
    assert not check_lyapunov(dataclasses.replace(periodic_cert, segments=segs)).holds
    assert not check_lyapunov(dataclasses.replace(periodic_cert, period="pi")).holds  # 3 sin t is not pi-periodic
    nodes = list(periodic_cert.nodes)
    nodes[5] = [[_bump(x, "1.2") for x in r] for r in nodes[5]]
    assert not check_lyapunov(dataclasses.replace(periodic_cert, nodes=nodes)).holds


def test_enclosures_cover_the_signal():
    import numpy as np
    w0 = parse_expression("3*sin(t) + cos(2*t)", key="w0")
    N = 64
    enc = segment_enclosures(w0, 2 * sp.pi, N)
    for k, (lo, hi) in enumerate(enc):
        s = np.linspace(2 * np.pi * k / N, 2 * np.pi * (k + 1) / N, 200)
        v = 3 * np.sin(s) + np.cos(2 * s)
        assert float(lo) <= v.min() + 1e-12 and v.max() - 1e-12 <= float(hi)
    assert arb_eval(sp.pi, flint.arb(0)).contains(flint.arb.pi())


def test_semidefinite_check():
    q = flint.fmpq
    assert principal_minors_nonneg([[q(1), q(1)], [q(1), q(1)]])
    assert not principal_minors_nonneg([[q(1), q(2)], [q(2), q(1)]])
    assert not principal_minors_nonneg([[q(0), q(0)], [q(0), q(-1)]])  # leading minors alone would pass


@pytest.fixture(scope="module")
def pe_bound_cert():
    import formation_verify.certification.routes as routes

    w0 = parse_expression("sin(t) + sin(sqrt(2)*t)", key="w0")
    with routes.without("torus-step", "torus"):  # route (d): the fallback when routes (e'), (e) do not apply
        cert, why = subsystem_certificate("kinematic", "nominal", {"c2": 5}, w0)
    assert cert is not None and cert.route == "pe-bound", why
    return cert


def test_pe_bound_certificate_checks(pe_bound_cert):
    assert check_lyapunov(pe_bound_cert).holds


@pytest.mark.parametrize("change", [
    {"rate": "1/100"},                       # a better rate than the bound gives
    {"pmax": "1"},                           # a smaller overshoot
    {"pmin": "1"},
    {"route": "pe-bound", "w0": "sin(t)*(2 + sin(sqrt(2)*t))"},  # a reference whose PE is not validated
    {"model": "dynamic", "gains": {"c3": "12", "c4": "5"},
     "A0": [["0", "-1", "0"], ["12", "-5", "0"], ["0", "0", "0"]],
     "A1": [["0", "0", "1"], ["0", "0", "0"], ["-1", "0", "0"]], "equation": "(32)"},  # (H1) fails
])
def test_pe_bound_tampering_rejected(pe_bound_cert, change):
    bad = dataclasses.replace(pe_bound_cert, **change)
    assert not check_lyapunov(bad).holds


@pytest.mark.parametrize("key,value", [("mu", "12"), ("bw", "1"), ("bd", "1"), ("T", "pi"), ("a", "1")])
def test_pe_bound_constants_tampering_rejected(pe_bound_cert, key, value):
    data = dict(pe_bound_cert.pe_bound)
    data[key] = value
    assert not check_lyapunov(dataclasses.replace(pe_bound_cert, pe_bound=data)).holds
