"""Every route's exact checker against FIXED proposals (hand-made exact P, no solver), and registry dispatch.

Like a mocked solver: the matrices below are exact rationals built in the test (an exact
Lyapunov equation solved by sympy, or P = 1), never by cvxpy.  Each route gets a valid
certificate that must be accepted and broken ones that must be rejected.
"""
from __future__ import annotations

import dataclasses
import re
from fractions import Fraction
from pathlib import Path

import flint
import numpy as np
import pytest
import sympy as sp

import formation_verify
from formation_verify.arith import q_str
from formation_verify.certification import routes
from formation_verify.certification.certificate import LyapunovCertificate
from formation_verify.certification.family import family
from formation_verify.certification.routes import Route, check_lyapunov, register, route_named, unregister
from formation_verify.certification.routes.base import Acceptance, Proposal, matrix_text
from formation_verify.certification.routes.pe_bound import decay_bound
from formation_verify.certification.routes.periodic import segment_enclosures
from formation_verify.arith import ceil_q, floor_q
from formation_verify.claims import VERIFIED, Check
from formation_verify.expr import parse_expression


def exact_lyapunov(A: sp.Matrix, lam: sp.Rational) -> sp.Matrix:
    """The exact rational P with (A + lam I)^T P + P (A + lam I) = -I (a linear solve, no solver)."""
    n = A.shape[0]
    syms = sp.symbols(f"p0:{n * (n + 1) // 2}")
    P = sp.zeros(n, n)
    k = 0
    for i in range(n):
        for j in range(i, n):
            P[i, j] = P[j, i] = syms[k]
            k += 1
    Ab = A + lam * sp.eye(n)
    sol = sp.solve(list(Ab.T * P + P * Ab + sp.eye(n)), syms, dict=True)[0]
    return P.xreplace(sol)


def eig_bounds(P: sp.Matrix) -> tuple[str, str]:
    e = np.linalg.eigvalsh(np.array(P.evalf(), dtype=float))
    lo = Fraction(float(e.min()) * 0.99).limit_denominator(10**6)
    hi = Fraction(float(e.max()) * 1.01).limit_denominator(10**6)
    return str(min(lo, Fraction(float(e.min()) * 0.98))), str(max(hi, Fraction(float(e.max()) * 1.02)))


def make(model, subsystem, gains, route, P_nodes, rate, w0, **kw) -> LyapunovCertificate:
    fam = family(model, subsystem, gains)
    pmin, pmax = kw.pop("bounds", None) or eig_bounds(P_nodes[0])
    nodes = tuple(tuple(tuple(q_str(sp.Rational(x)) for x in row) for row in P.tolist()) for P in P_nodes)
    return LyapunovCertificate(model, subsystem, fam.equation, route, {k: str(v) for k, v in fam.gains.items()},
                               matrix_text(fam.A0), matrix_text(fam.A1), str(rate), pmin, pmax, nodes, str(w0), **kw)


def rejected(cert) -> bool:
    return not check_lyapunov(cert).holds


# -- scalar -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def scalar_cert():
    return make("kinematic", "heading", {"c1": 2}, "scalar", [sp.Matrix([[1]])], 2, 3, bounds=("1", "1"))


def test_scalar_valid(scalar_cert):
    assert check_lyapunov(scalar_cert).holds


@pytest.mark.parametrize("change", [
    {"rate": "201/100"},                       # rate too high: V' = -4 V only
    {"nodes": ((("-1",),),)},                  # P not positive definite (wrong sign)
    {"pmin": "2", "pmax": "2"},                # p_min above P
    {"A0": (("-3",),)},                        # wrong A(w): not the derivation's (17b) with c1 = 2
    {"gains": {"c1": "1"}},                    # other gains
    {"nodes": ((("1",),), (("1",),))},         # two nodes: not the scalar route
])
def test_scalar_broken_rejected(scalar_cert, change):
    assert rejected(dataclasses.replace(scalar_cert, **change))


def test_scalar_mismatched_route():
    # a 2x2 family without w dependence is not the scalar route's, even with a valid P
    fam = family("dynamic", "heading", {"c5": 10, "c6": 10})
    P = exact_lyapunov(fam.A0, sp.Integer(1))
    cert = make("dynamic", "heading", {"c5": 10, "c6": 10}, "constant", [P], 1, 3)
    assert check_lyapunov(cert).holds
    assert rejected(dataclasses.replace(cert, route="scalar"))


# -- constant (a) ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def constant_cert():
    fam = family("kinematic", "nominal", {"c2": 5})
    P = exact_lyapunov(fam.A0 + 3 * fam.A1, sp.Integer(1))  # -alpha(A(3)) = 5/2 > 1
    return make("kinematic", "nominal", {"c2": 5}, "constant", [P], 1, 3, interval=("3", "3"))


def test_constant_valid(constant_cert):
    assert check_lyapunov(constant_cert).holds


def _scaled(cert, k, factor):
    nodes = [list(map(list, P)) for P in cert.nodes]
    nodes[k] = [[q_str(flint.fmpq(*(Fraction(x) * Fraction(factor)).as_integer_ratio())) for x in r] for r in nodes[k]]
    return nodes


@pytest.mark.parametrize("change", [
    {"rate": "5/2"},                           # rate too high: at the spectral rate no P works
    {"rate": "0"},                             # not positive
    {"w0": "2"},                               # w0 is not the stored constant
    {"interval": ("2", "3")},                  # not a single constant
    {"A1": (("0", "-1"), ("1", "0"))},         # wrong A(w): A1 sign flipped
    {"pmin": "1/1000", "pmax": "1/100"},       # p_max below P
    {"route": "no-such-route"},                # unknown route
    {"route": "periodic"},                     # mismatched route: no period, no segments
])
def test_constant_broken_rejected(constant_cert, change):
    assert rejected(dataclasses.replace(constant_cert, **change))


def test_constant_wrong_sign_P_rejected(constant_cert):
    assert rejected(dataclasses.replace(constant_cert, nodes=_scaled(constant_cert, 0, -1)))
    nodes = [list(map(list, P)) for P in constant_cert.nodes]
    nodes[0][0][1] = q_str(flint.fmpq(*(Fraction(nodes[0][0][1]) + 1).as_integer_ratio()))  # not symmetric
    assert rejected(dataclasses.replace(constant_cert, nodes=nodes))


# -- polytopic (b) --------------------------------------------------------------------------
W_POLY = "3 + exp(-t)"  # in [3, 4] for t >= 0


@pytest.fixture(scope="module")
def polytopic_cert():
    fam = family("kinematic", "nominal", {"c2": 5})
    P = exact_lyapunov(fam.A0 + sp.Rational(7, 2) * fam.A1, sp.Integer(1))
    cert = make("kinematic", "nominal", {"c2": 5}, "polytopic", [P], sp.Rational(1, 2), W_POLY, interval=("3", "4"))
    return cert


def test_polytopic_valid(polytopic_cert):
    assert check_lyapunov(polytopic_cert).holds


@pytest.mark.parametrize("change", [
    {"interval": ("3", "7/2")},                # enclosure too narrow: w0(0) = 4
    {"interval": ("-4", "4")},                 # w = 0 inside: A(0) is not Hurwitz, the vertex LMI fails
    {"w0": "3 + 2*exp(-t)"},                   # another reference, leaves [3, 4]
    {"rate": "5/2"},                           # rate too high
    {"nodes": ()},                             # no P at all
])
def test_polytopic_broken_rejected(polytopic_cert, change):
    assert rejected(dataclasses.replace(polytopic_cert, **change))


def test_polytopic_mismatched_route(polytopic_cert):
    assert rejected(dataclasses.replace(polytopic_cert, route="constant"))   # w0 is not a constant
    heading = make("kinematic", "heading", {"c1": 2}, "polytopic", [sp.Matrix([[1]])], 2, W_POLY,
                   bounds=("1", "1"), interval=("3", "4"))
    assert rejected(heading)  # the heading family does not depend on w


# -- periodic (c) ---------------------------------------------------------------------------
W_PER = "3 + sin(t)"
N_SEG = 8


@pytest.fixture(scope="module")
def periodic_cert():
    # a constant P(t) = P, common Lyapunov matrix on [2, 4], on 8 segments of the period 2 pi
    fam = family("kinematic", "nominal", {"c2": 5})
    P = exact_lyapunov(fam.A0 + 3 * fam.A1, sp.Integer(1))
    segs = segment_enclosures(parse_expression(W_PER, key="w0"), 2 * sp.pi, N_SEG)
    return make("kinematic", "nominal", {"c2": 5}, "periodic", [P] * N_SEG, sp.Rational(1, 2), W_PER,
                period="2*pi", segments=tuple((q_str(a), q_str(b)) for a, b in segs))


def test_periodic_valid(periodic_cert):
    assert check_lyapunov(periodic_cert).holds


def test_periodic_broken_rejected(periodic_cert):
    assert rejected(dataclasses.replace(periodic_cert, period="pi"))        # wrong period
    assert rejected(dataclasses.replace(periodic_cert, period="4*pi"))      # the enclosures are not 4 pi / 8 wide
    segs = [list(s) for s in periodic_cert.segments]
    segs[2][1] = segs[2][0]                                                  # enclosure too narrow
    assert rejected(dataclasses.replace(periodic_cert, segments=segs))
    assert rejected(dataclasses.replace(periodic_cert, segments=periodic_cert.segments[:-1]))  # one missing
    assert rejected(dataclasses.replace(periodic_cert, rate="5/2"))          # rate too high
    jump = dataclasses.replace(periodic_cert, nodes=_scaled(periodic_cert, 3, 10),
                               pmax=str(Fraction(periodic_cert.pmax) * 10))
    assert "vertex LMI fails" in check_lyapunov(jump).evidence                # P(t) jumps up: P' too large
    assert rejected(dataclasses.replace(periodic_cert, nodes=_scaled(periodic_cert, 5, -1)))     # P_5 not PD
    assert rejected(dataclasses.replace(periodic_cert, w0="3 + sin(t) + sin(sqrt(2)*t)"))  # not periodic
    assert rejected(dataclasses.replace(periodic_cert, route="polytopic", interval=("2", "4")))  # 8 nodes


# -- pe-bound (d) ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def pe_cert():
    # hand-picked proof parameters for x' = [[-5, w], [-w, 0]] x with w0 = 3: mu = 9 over T = 1, (19): 3, 0
    c, mu, T, bw, bd, delta, a, frac = (flint.fmpq(*x) for x in ((5, 1), (9, 1), (1, 1), (3, 1), (0, 1),
                                                                  (1, 2), (1, 2), (1, 2)))
    got = decay_bound(c, mu, T, bw, bd, delta, a, frac)
    data = {"mu": "9", "T": "1", "bw": "3", "bd": "0", "delta": "1/2", "a": "1/2", "fraction": "1/2",
            "lambda": q_str(floor_q(got["lambda"])), "k": q_str(ceil_q(got["k"])), "pe_method": "constant",
            "conservative": True, "theorem": "test"}
    fam = family("kinematic", "nominal", {"c2": 5})
    return LyapunovCertificate("kinematic", "nominal", fam.equation, "pe-bound", {"c2": "5"}, matrix_text(fam.A0),
                               matrix_text(fam.A1), q_str(floor_q(got["lambda_prime"])), q_str(floor_q(got["pmin"])),
                               q_str(ceil_q(got["pmax"])), (), "3", pe_bound=data)


def test_pe_bound_valid(pe_cert):
    assert check_lyapunov(pe_cert).holds
    lam = Fraction(pe_cert.rate)
    assert 0 < lam < Fraction(5, 2)  # below the true rate -alpha(A(3)) = 5/2


def test_pe_bound_broken_rejected(pe_cert):
    twice = q_str(flint.fmpq(*(Fraction(pe_cert.rate) * 2).as_integer_ratio()))
    assert rejected(dataclasses.replace(pe_cert, rate=twice))                       # rate too high
    assert rejected(dataclasses.replace(pe_cert, pmax=q_str(flint.fmpq(*(Fraction(pe_cert.pmax) / 2)
                                                                    .as_integer_ratio()))))  # p_max too small
    for key, value in (("mu", "10"), ("bw", "2"), ("T", "1/2"), ("fraction", "1"), ("a", "0")):
        data = dict(pe_cert.pe_bound)
        data[key] = value
        assert rejected(dataclasses.replace(pe_cert, pe_bound=data)), key
    assert rejected(dataclasses.replace(pe_cert, pe_bound=None))
    assert rejected(dataclasses.replace(pe_cert, w0="2"))                           # (H3): mu = 9 > 4 * 1


def test_pe_bound_mismatched_structure(pe_cert):
    # the dynamic (32) family fails (H1): decided on the matrices, whatever the model is called
    fam = family("dynamic", "nominal", {"c3": 12, "c4": 5})
    bad = dataclasses.replace(pe_cert, model="dynamic", gains={"c3": "12", "c4": "5"}, equation="(32)",
                              A0=matrix_text(fam.A0), A1=matrix_text(fam.A1))
    assert rejected(bad)
    assert not route_named("pe-bound").accepts(fam, sp.Integer(3))
    assert route_named("pe-bound").accepts(family("kinematic", "nominal", {"c2": 5}), sp.Integer(3))


# -- registry dispatch ------------------------------------------------------------------------
def test_check_dispatches_through_the_registry(scalar_cert):
    seen = []

    def dummy_check(cert, fam):
        seen.append((cert.route, fam.equation))
        return Check(VERIFIED, "dummy route says yes")

    dummy = Route("dummy", "(x)", lambda fam, w0: Acceptance(False, "never"),
                  lambda fam, w0: Proposal("dummy", None, "never"), dummy_check)
    cert = dataclasses.replace(scalar_cert, route="dummy")
    assert not check_lyapunov(cert).holds            # not registered: unknown route
    register(dummy)
    try:
        assert routes.REGISTRY[-1] is dummy
        chk = check_lyapunov(cert)
        assert chk.holds and "dummy route" in chk.evidence and seen == [("dummy", "(17b)")]
        assert rejected(dataclasses.replace(cert, A0=(("-3",),)))  # the shared checks still run first
    finally:
        unregister("dummy")
    assert route_named("dummy") is None and not check_lyapunov(cert).holds


def test_registry_order_and_one_file_per_route():
    assert [r.name for r in routes.REGISTRY] == ["scalar", "constant", "polytopic", "periodic", "torus-step", "torus",
                                                "converging", "pe-bound"]
    assert [r.fallback for r in routes.REGISTRY] == [False, False, False, False, False, True, False, True]
    for r in routes.REGISTRY:
        assert r.doc and ("Soundness" in r.doc or "Proof" in r.doc), r.name


ROUTE_NAMES = ("scalar", "constant", "polytopic", "periodic", "torus-step", "torus", "converging", "pe-bound")


def test_no_branching_on_route_names_outside_the_route_modules():
    package = Path(formation_verify.__file__).parent
    pattern = re.compile(r"""(==|!=|\bin\s*\(|startswith\()\s*f?["'](route|%s)""" % "|".join(map(re.escape, ROUTE_NAMES)))
    offenders = []
    for path in package.rglob("*.py"):
        if path.parent.name == "routes" and path.name not in ("__init__.py", "base.py"):
            continue  # a route module may name itself
        for k, line in enumerate(path.read_text().splitlines(), 1):
            if pattern.search(line):
                offenders.append(f"{path.relative_to(package)}:{k}: {line.strip()}")
    assert not offenders, offenders


def test_without_restores_the_registry_exactly():
    """Disabling a route for a block leaves REGISTRY as it was, in order, even if the block raises."""
    before = routes.REGISTRY
    with routes.without("torus", "scalar"):
        assert route_named("torus") is None and route_named("scalar") is None
        assert len(routes.REGISTRY) == len(before) - 2
    assert routes.REGISTRY == before
    with pytest.raises(RuntimeError):
        with routes.without("torus"):
            raise RuntimeError("boom")
    assert routes.REGISTRY == before
    with pytest.raises(KeyError):
        with routes.without("torus", "no-such-route"):
            pass
    assert routes.REGISTRY == before
