"""Route (f) converging (w0 -> w_inf, e.g. 2 - exp(-t)): the exact checker on a fixed solver-free proposal (valid and
broken), the measured rate against an independent simulation, a counterexample search, and the tightness label."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from formation_verify.arith import grid_down, grid_up, parse_q, q_str
from formation_verify.certification import certify, recheck
from formation_verify.certification import routes
from formation_verify.certification.family import family
from formation_verify.certification.reference import tail_enclosure
from formation_verify.certification.routes import REGISTRY, check_lyapunov, converging
from formation_verify.certification.routes.base import round_nodes
from formation_verify.certification.routes.periodic import segment_enclosures
from formation_verify.certification.text import render
from formation_verify.claims import REFUTED, VERIFIED
from formation_verify.defaults import CONSERVATIVE_FRACTION
from formation_verify.expr import T, parse_expression
from formation_verify.spec import spec_from_dict

from test_routes import exact_lyapunov

GAINS = {"kinematic": {"c2": 5}, "dynamic": {"c3": 12, "c4": 5}}
W = "2 - exp(-t)"


def test_registered_before_the_fallback():
    names = [r.name for r in REGISTRY]
    assert names.index("converging") == names.index("pe-bound") - 1


def test_accepts_only_settling_references():
    fam = family("kinematic", "nominal", GAINS["kinematic"])
    for text in (W, "2 + exp(-t)*sin(t)", "2 + 1/(1 + t)"):
        assert converging.accepts(fam, parse_expression(text, key="w0")), text
    for text in ("3", "3*sin(t)", "2 + sin(t)/100", "sin(t) + sin(sqrt(2)*t)", "t"):
        assert not converging.accepts(fam, parse_expression(text, key="w0")), text
    assert not converging.accepts(family("kinematic", "heading", {"c1": 2}), parse_expression(W, key="w0"))


@pytest.fixture(scope="module")
def fixed():
    """A fixed proposal, no SDP solver: P_inf the exact Lyapunov matrix of A(2) at rate 1/2 (residual -I), P(t) on
    [0, 4] by the route's backward converse-Lyapunov integration (scipy), rounded exactly; rate 1/2 is more than
    twice what one constant P certifies on [1, 2] (0.208, route (b))."""
    fam = family("kinematic", "nominal", GAINS["kinematic"])
    w0 = parse_expression(W, key="w0")
    P_inf = exact_lyapunov(fam.A0 + 2 * fam.A1, sp.Rational(1, 2))
    Pf = np.array(P_inf.evalf(), dtype=float)
    N = 256
    nodes = converging.early_nodes(fam, w0, 4.0, N, 0.55, Pf, 1.0)
    segs = segment_enclosures(w0, sp.Integer(4), N)
    a, b = tail_enclosure(w0, T, 4)
    cert = round_nodes(fam, "converging", 0.5, nodes + [Pf], w0, (0, 0), sp.Integer(4),
                       list(segs) + [(grid_down(a), grid_up(b))])
    exact = tuple(tuple(q_str(sp.Rational(x)) for x in row) for row in P_inf.tolist())
    return dataclasses.replace(cert, nodes=tuple(cert.nodes[:-2]) + (exact, exact))


def test_fixed_proposal_verifies(fixed):
    chk = check_lyapunov(fixed)
    assert chk.verdict == VERIFIED, chk.evidence
    assert parse_q(fixed.rate) == parse_q("1/2")


def _scaled(cert, k, factor):
    nodes = list(cert.nodes)
    nodes[k] = tuple(tuple(q_str(parse_q(x) * factor[0] / factor[1]) for x in row) for row in nodes[k])
    return dataclasses.replace(cert, nodes=tuple(nodes))


def test_broken_proposals_rejected(fixed):
    """Deliberately broken inputs: each must be refuted by the exact check, with the failure named."""
    N = len(fixed.nodes) - 2
    segs = [list(s) for s in fixed.segments]
    narrow = [list(s) for s in segs]
    narrow[3][1] = narrow[3][0]
    tail = [list(s) for s in segs]
    tail[-1][0] = q_str(parse_q("1999/1000"))  # the tail enclosure no longer contains w0 on [4, oo)
    cases = {
        "rate above the tail's": (dataclasses.replace(fixed, rate="1"), ""),
        "other join time": (dataclasses.replace(fixed, period="8"), "enclosure"),
        "irrational join time": (dataclasses.replace(fixed, period="pi"), "rational"),
        "segment enclosure too narrow": (dataclasses.replace(fixed, segments=narrow), "segment 3"),
        "tail enclosure too narrow": (dataclasses.replace(fixed, segments=tail), "not enclosed"),
        "one enclosure missing": (dataclasses.replace(fixed, segments=fixed.segments[:-1]), "enclosures"),
        "other reference": (dataclasses.replace(fixed, w0="2 - exp(-t/2)"), ""),
        "V jumps up at T (P_inf enlarged)": (_scaled(fixed, N + 1, (11, 10)), "join"),
        "early node shrunk": (dataclasses.replace(_scaled(fixed, 10, (1, 2)), pmin=q_str(parse_q(fixed.pmin) / 4)),
                              "segment"),
        "no join time": (dataclasses.replace(fixed, period=None), "join time"),
    }
    for what, (cert, word) in cases.items():
        chk = check_lyapunov(cert)
        assert chk.verdict == REFUTED, what
        assert word in chk.evidence, (what, chk.evidence)


def true_rate(fam, w, t0s=(0.0, 3.0), horizon=(20.0, 100.0), chunk=0.5):
    """Independent estimate: the decay rate of |Phi(t, t0)| on [t0 + 20, t0 + 100] (scipy DOP853 in renormalized
    chunks), a least-squares slope of log |Phi| (an oscillating norm of a complex pair averages out)."""
    n = fam.size
    A0, A1 = fam.A0f, fam.A1f

    def rhs(t, y):
        return ((A0 + w(t) * A1) @ y.reshape(n, n)).ravel()

    rates = []
    for t0 in t0s:
        X, logn, t, marks = np.eye(n), 0.0, t0, {}
        while t < t0 + horizon[1] - 1e-9:
            sol = solve_ivp(rhs, (t, t + chunk), X.ravel(), method="DOP853", rtol=1e-11, atol=1e-13)
            X = sol.y[:, -1].reshape(n, n)
            s = np.linalg.norm(X, 2)
            logn, X, t = logn + np.log(s), X / s, t + chunk
            marks[round(t - t0, 6)] = logn
        ts = np.array([h for h in marks if h >= horizon[0] - 1e-9])
        rates.append(-np.polyfit(ts, [marks[h] for h in ts], 1)[0])
    return min(rates)


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_rate_approaches_the_limit_never_above(model):
    """Measured: the certified rate is >= 95 % of the simulated rate and never above it (1 % margin for its error)."""
    fam = family(model, "nominal", GAINS[model])
    w0 = parse_expression(W, key="w0")
    prop = converging.propose(fam, w0)
    assert prop is not None and prop.found, prop
    cert = prop.certificate
    chk = check_lyapunov(cert)
    assert chk.verdict == VERIFIED, chk.evidence
    truth = true_rate(fam, sp.lambdify(T, w0, "math"))
    assert 0.95 * truth <= cert.rate_float <= 1.01 * truth, (cert.rate_float, truth)
    # the counterexample search: |x(t)| <= K e^{-rate (t - t0)} |x(t0)| along simulated trajectories
    K, lam = cert.overshoot, cert.rate_float
    rng = np.random.default_rng(9)
    n = fam.size
    f = sp.lambdify(T, w0, "math")
    for _ in range(12):
        t0 = float(rng.uniform(0, 10))
        x0 = rng.normal(size=n)
        sol = solve_ivp(lambda t, x: (fam.A0f + f(t) * fam.A1f) @ x, (t0, t0 + 20), x0, method="DOP853",
                        rtol=1e-10, atol=1e-13, dense_output=True)
        ts = np.linspace(t0, t0 + 20, 400)
        ratio = np.linalg.norm(sol.sol(ts), axis=0) / (K * np.exp(-lam * (ts - t0)) * np.linalg.norm(x0))
        assert ratio.max() <= 1.0, (t0, ratio.max())


def _one_robot(model, w0):
    gains = {"kinematic": {"c1": 2, "c2": 5}, "dynamic": {"c3": 12, "c4": 5, "c5": 10, "c6": 10, "m": 1, "j": 1}}
    return spec_from_dict({"model": model, "robots": 1, "gains": gains[model], "reference": {"v0": "15", "w0": w0}})


def test_tightness_labels_the_interval_route_conservative(monkeypatch):
    """Without route (f), route (b) certifies 0.21 of the rate for 2 - exp(-t): labelled CONSERVATIVE in text and JSON."""
    with routes.without("converging"):
        cert = certify(_one_robot("kinematic", W))
    assert cert.certified
    entry = cert.tightness["subsystems"]["nominal-1"]
    assert entry["route"] == "polytopic" and entry["fraction"] < CONSERVATIVE_FRACTION and entry["conservative"]
    assert cert.to_json()["tightness"]["conservative"] is True
    assert "CONSERVATIVE (measured): nominal-1 route polytopic" in render(cert)
    assert recheck(cert).ok


def test_tightness_with_the_route_and_informational_in_check():
    cert = certify(_one_robot("kinematic", W))
    assert cert.certified and "converging" in cert.route
    entry = cert.tightness["subsystems"]["nominal-1"]
    assert entry["route"] == "converging" and entry["fraction"] >= 0.95 and not entry["conservative"]
    assert "tightness (measured): nominal-1 route converging" in render(cert)
    data = cert.to_json()
    assert recheck(cert).ok
    # informational: a file whose label is edited is still valid (check does not rely on it) ...
    data["tightness"]["subsystems"]["nominal-1"]["conservative"] = True
    data["tightness"]["subsystems"]["nominal-1"]["fraction"] = 0.1
    from formation_verify.certification.certificate import Certificate
    assert recheck(Certificate.from_json(data)).ok
    # ... while the rate it labels is still checked
    data["lyapunov"]["nominal-1"]["rate"] = "1"
    assert not recheck(Certificate.from_json(data)).ok
