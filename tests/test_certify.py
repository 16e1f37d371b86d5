"""certify: paper gain sets, boundaries, refusals, Monte Carlo envelope, robustness, large chains."""
import json

import numpy as np
import pytest

from formation_verify.certification import (Certificate, CertifyOptions, certify, options_from_spec, recheck, render,
                                      simulate_errors)
from formation_verify.errors import SpecError
from formation_verify.spec import chain_spec, paper_spec, spec_from_dict


def spec(model="kinematic", gains=None, reference=None, robots=2, **extra):
    gains = gains or ({"c1": 2, "c2": 5} if model == "kinematic" else {"c3": 12, "c4": 5, "c5": 10, "c6": 10})
    data = {"model": model, "robots": robots, "gains": gains, "reference": reference or {"v0": "15", "w0": "3"}}
    data.update(extra)
    return spec_from_dict(data)


@pytest.fixture
def without_torus():
    """Route (d) as it was before routes (e') torus-step and (e) torus took the quasi-periodic references (issue 9)."""
    import formation_verify.certification.routes as routes

    with routes.without("torus-step", "torus"):
        yield


@pytest.fixture(scope="module")
def paper():
    return {m: certify(paper_spec(m)) for m in ("kinematic", "dynamic")}


def test_paper_gain_sets_certified(paper):
    for model, cert in paper.items():
        assert cert.certified, cert.reason
        assert len(cert.per_robot) == 5
        assert cert.closed_loop_rate == min(r["closed_loop_rate"] for r in cert.per_robot)
        assert cert.pe["mu"] == "9" and cert.pe["T"] == "1"
        data = cert.to_json()
        for key in ("certified", "model", "nominal_rate", "heading_rate", "closed_loop_rate", "overshoot", "pe"):
            assert key in data
        json.dumps(data)
        assert recheck(Certificate.from_json(json.loads(json.dumps(data)))).ok
        assert "CERTIFIED" in render(cert)
    assert paper["kinematic"].heading_rate == 2.0  # (17b): exactly c1
    assert 0.99 * 2.5 <= paper["kinematic"].nominal_rate <= 2.5


def _ball(rng, n, ns, rho):
    e = rng.normal(size=(n, ns))
    return e / np.linalg.norm(e, axis=1, keepdims=True) * rho * rng.uniform(0.2, 1.0, size=(n, 1))


@pytest.mark.parametrize("model,runs", [("kinematic", 12)])
def test_monte_carlo_inside_envelope(paper, model, runs):
    """Every stated K holds on simulations (robots whose K is not useful state none; the dynamic paper set-up
    states none, see test_honest_verdicts)."""
    cert, s = paper[model], paper_spec(model)
    rho = float(cert.ball_radius)
    rng = np.random.default_rng(1)
    ns = 3 if model == "kinematic" else 5
    worst_ratio = np.inf
    for _ in range(runs):
        e0 = _ball(rng, 5, ns, rho)
        times, E = simulate_errors(s, e0, 6.0, dt=0.1)
        stated = [r for r in cert.per_robot if r["overshoot"] is not None]
        assert stated, "the kinematic paper set-up states K for robot 1"
        for r in stated:
            i = r["robot"] - 1
            env = r["overshoot"] * np.exp(-r["closed_loop_rate"] * times) * np.linalg.norm(e0[i])
            actual = np.linalg.norm(E[:, i, :], axis=1)
            assert np.all(actual <= env), f"robot {i + 1} leaves its envelope"
            worst_ratio = min(worst_ratio, float(np.min(env / np.maximum(actual, 1e-300))))
    assert worst_ratio >= 1.0


def test_robustness_bound_covers_simulation(paper):
    cert = paper["kinematic"]
    ub = cert.robustness["ultimate_bounds"]
    rng = np.random.default_rng(3)
    for dist in (lambda t: np.array([0, 0.5, 0, 0, 0]),
                 lambda t: np.array([0, np.clip(rng.normal(0, 0.2), -0.5, 0.5), 0, 0, 0])):
        _, E = simulate_errors(paper_spec("kinematic"), np.zeros((5, 3)), 15.0, dt=0.05, disturbance=dist)
        tail = np.linalg.norm(E[-60:, :, :2], axis=2).max(axis=0)
        for i in range(5):
            assert tail[i] <= ub[str(i + 1)] + 1e-9


def test_target_rate_boundary_heading_gain():
    # heading rate of (17b) is exactly c1: just above the target certifies, just below does not
    tau = 1.5
    ok = certify(spec(gains={"c1": tau * 1.001, "c2": 5}, certify={"target_rate": tau}))
    no = certify(spec(gains={"c1": tau * 0.999, "c2": 5}, certify={"target_rate": tau}))
    assert ok.certified and not no.certified and "below the target" in no.reason


def test_target_rate_boundary_nominal_gain():
    # nominal rate of (20) with w0 = 3 is c2/2 for c2 < 6 (true value, eigenvalues)
    tau = 2.0
    ok = certify(spec(gains={"c1": 10, "c2": 4 * 1.01}, certify={"target_rate": tau}))
    no = certify(spec(gains={"c1": 10, "c2": 4 * 0.999}, certify={"target_rate": tau}))
    assert ok.certified and not no.certified


@pytest.mark.parametrize("value,certified", [("1/1000", True), (0, False), ("-1/1000", False)])
def test_gain_sign_boundary(value, certified):
    cert = certify(spec(gains={"c1": 2, "c2": value}))
    assert cert.certified == certified
    if not certified:
        assert cert.reason.startswith("non-positive gain")


@pytest.mark.parametrize("w0,word", [("0", "not PE"), ("exp(-t)", "not PE"), ("1/(1+t)", "not PE"),
                                     ("sin(sqrt(t + 1))", "not PE"), ("sin(t**2)", "unbounded")])
def test_refusals(w0, word):
    cert = certify(spec(reference={"v0": "15", "w0": w0}))
    assert not cert.certified and word in cert.reason


def test_unbounded_v0_and_heading_offset():
    assert "unbounded" in certify(spec(reference={"v0": "t", "w0": "3"})).reason
    s = spec(formation={"leaders": [0, 1], "offsets": [[0, 0, 0], [1, 0, "1/10"]]})
    assert "heading offset" in certify(s).reason


def test_optimal_inaccurate_is_not_certified(monkeypatch):
    import cvxpy as cp
    original = cp.Problem.solve

    def inaccurate(self, *a, **k):
        out = original(self, *a, **k)
        self._status = "optimal_inaccurate"
        return out

    monkeypatch.setattr(cp.Problem, "solve", inaccurate)
    cert = certify(spec(gains={"c1": 2, "c2": "37/10"}))
    assert not cert.certified and "solver could not certify" in cert.reason


def test_options_validation():
    with pytest.raises(SpecError, match="certify.ball_radius"):
        options_from_spec(spec(certify={"ball_radius": -1}))
    with pytest.raises(SpecError, match="certify.bogus"):
        options_from_spec(spec(certify={"bogus": 1}))
    with pytest.raises(SpecError, match="certify.disturbance_robot"):
        options_from_spec(spec(certify={"disturbance_robot": 9}))
    assert options_from_spec(spec(certify={"ball_radius": 0.5})).ball_radius == CertifyOptions().ball_radius / 2


def test_periodic_reference_certified():
    cert = certify(spec(reference={"v0": "1", "w0": "3*sin(t)"}))
    assert cert.certified and "periodic" in cert.route


def test_thousand_robot_chain():
    cert = certify(chain_spec(1000, "kinematic"))
    assert cert.certified and len(cert.lyapunov) == 2 and len(cert.per_robot) == 1000
    json.dumps(cert.to_json())


def test_route_d_quasi_periodic_kinematic_conservative(without_torus):
    cert = certify(spec(reference={"v0": "1", "w0": "sin(t) + sin(sqrt(2)*t)"}))
    assert cert.certified and cert.conservative and "pe-bound" in cert.route
    data = cert.to_json()
    assert data["conservative"] is True and data["lyapunov"]["nominal-1"]["pe_bound"]["conservative"] is True
    assert "CONSERVATIVE" in render(cert)
    assert 0 < cert.nominal_rate < 0.05  # far below the truth (~ c2/2-ish), and labelled so
    assert recheck(Certificate.from_json(json.loads(json.dumps(data)))).ok
    bad = json.loads(json.dumps(data))
    bad["lyapunov"]["nominal-1"]["rate"] = "1/10"
    assert not recheck(Certificate.from_json(bad)).ok


def test_route_d_refusals(without_torus):
    dyn = certify(spec("dynamic", reference={"v0": "1", "w0": "sin(t) + sin(sqrt(2)*t)"}))
    assert not dyn.certified and "Theorem 2.1" in dyn.reason
    und = certify(spec(reference={"v0": "1", "w0": "sin(t)*(2 + sin(sqrt(2)*t))"}))
    assert not und.certified and "not decided" in und.reason


@pytest.mark.parametrize("w0", ["0", "exp(-t)"])
@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_necessity_demo_on_non_pe_refusal(w0, model):
    cert = certify(spec(model, reference={"v0": "15", "w0": w0}))
    nec = cert.to_json()["necessity"]
    assert not cert.certified and "not PE" in cert.reason
    assert nec["e_y"][0] == 1.0 and not nec["converged"]
    assert abs(nec["e_y"][1]) > 0.5 and nec["norm_second_half_min"] > 0.5  # e_y does not converge
    if w0 == "0" and model == "kinematic":
        assert nec["e_y"][1] == pytest.approx(1.0)  # e_y' = -w0 e_x = 0
    assert "necessity" in render(cert)


def test_necessity_default_off_when_certified_and_forced_on():
    assert certify(spec()).necessity is None
    forced = certify(spec(reference={"v0": "15", "w0": "3"}), necessity=True)
    assert forced.necessity["converged"]  # with a PE reference the same experiment converges
    assert certify(spec(reference={"v0": "15", "w0": "0"}), necessity=False).necessity is None


def test_pe_curve_data():
    cert = certify(spec(reference={"v0": "1", "w0": "3*sin(t)"}), pe_curve=True)
    curve = cert.pe["curve"]
    assert any(c["exact"] for c in curve) and all(c["mu"] >= 0 for c in curve)
    refused = certify(spec(reference={"v0": "1", "w0": "exp(-t)"}), pe_curve=True)
    assert all(c["mu"] == 0 for c in refused.pe["curve"])


def test_certificate_is_frozen_and_hypothesis_ids_survive_the_file(paper):
    import dataclasses

    cert = paper["kinematic"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        cert.certified = False
    with pytest.raises(TypeError):
        cert.pe["mu"] = "1"  # FrozenMap: no item assignment
    assert isinstance(cert.per_robot, tuple) and isinstance(cert.hypotheses, tuple)
    ids = [h.id for h in cert.hypotheses]
    assert ids[:2] == ["gains-positive", "bounds-19-v0"] and "pe-11" in ids and "cascade-envelope" in ids
    assert "nominal-lyapunov" in ids and "heading-lyapunov" in ids and "unknown" not in ids
    back = Certificate.from_json(json.loads(json.dumps(cert.to_json())))
    assert [h.id for h in back.hypotheses] == ids
    assert back.to_json() == cert.to_json()
    assert "id" not in cert.to_json()["hypotheses"][0]  # the file format is unchanged


def test_refusal_reason_kinds_are_typed(without_torus):
    from formation_verify.certification import Outcome, select_certificate
    from formation_verify.expr import parse_expression

    q = parse_expression("sin(t) + sin(sqrt(2)*t)", key="w0")
    refused = select_certificate("dynamic", "nominal", {"c3": 12, "c4": 5}, q)
    assert refused.outcome is Outcome.REFUSED and refused.certificate is None
    ok = select_certificate("kinematic", "nominal", {"c2": 5}, q)
    assert ok.outcome is Outcome.CERTIFIED and ok.certificate.route == "pe-bound"


def test_toy_model_certified_without_library_knowledge():
    """The test suite's toy model (tests/test_models.py) certifies and re-checks like the paper's."""
    from test_models import TOY, TOY_CONFIG

    from formation_verify.certification.family import family, spectral_rate
    from formation_verify.models import register_model, unregister_model

    register_model(TOY)
    try:
        cert = certify(spec_from_dict(TOY_CONFIG))
        assert cert.certified, cert.reason
        assert recheck(Certificate.from_json(json.loads(json.dumps(cert.to_json())))).ok
        fam = family("toy_cross", "nominal", {"k_x": 4, "k_y": 1})
        assert fam.equation == "(toy-20)"
        true = spectral_rate(np.array((fam.A0 + 3 * fam.A1).evalf(), dtype=float))
        assert 0.99 * true <= cert.nominal_rate <= true
        bad = cert.to_json()
        bad["lyapunov"]["nominal-1"]["rate"] = str(true * 1.01)
        assert not recheck(Certificate.from_json(bad)).ok
    finally:
        unregister_model(TOY.name)


def test_package_attribute_certify_stays_callable():
    """``fv.certify`` is the function in every import order: the package is named ``certification``."""
    import formation_verify as fv
    import formation_verify.certification.reference  # noqa: F401  (the proofs import it)

    assert callable(fv.certify) and not isinstance(fv.certify, type(fv))
    cert = fv.certify(spec(), necessity=False)
    assert cert.certified and isinstance(cert, Certificate)


def test_honest_verdicts(paper):
    """The rate and the transient constant are separate statements; K above TRANSIENT_K_MAX is 'no useful
    transient bound' in the text and the JSON, never inf or null."""
    from formation_verify.certification.certificate import NO_USEFUL_TRANSIENT
    from formation_verify.defaults import TRANSIENT_K_MAX

    for model, cert in paper.items():
        text, data = render(cert), cert.to_json()
        assert "exponentially stable on the ball" in text and "(certified)" in text
        assert "inf" not in text.replace("info", "")
        dumped = json.dumps(data, allow_nan=False)
        assert "null" not in dumped
        assert data["verdict"]["stability"].startswith("exponentially stable")
        for r in data["per_robot"]:
            if r["overshoot"] == NO_USEFUL_TRANSIENT:
                assert "log10_overshoot" not in r and "x1_sup" not in r
            else:
                assert 1 <= r["overshoot"] <= TRANSIENT_K_MAX
    # the paper's kinematic set-up states a K for every robot (the comparison-system envelope), so the
    # transient verdict is a K; the dynamic one still has robots above the threshold or not -- either way
    # the verdict says which of the two it is
    for model, cert in paper.items():
        data = cert.to_json()
        useful = all(r["overshoot"] != NO_USEFUL_TRANSIENT for r in data["per_robot"])
        assert (data["verdict"]["transient"] == NO_USEFUL_TRANSIENT) == (not useful), model
    assert all(isinstance(r["overshoot"], float) for r in paper["kinematic"].to_json()["per_robot"])


def test_slow_reference_states_no_useful_transient_bound():
    """A quasi-periodic reference (route torus, slow rate): a finite K or "no useful transient bound", never
    inf or null; the text says which of the two; the rate stays certified."""
    from formation_verify.certification.certificate import NO_USEFUL_TRANSIENT
    from formation_verify.defaults import TRANSIENT_K_MAX

    ref = {"v0": "1", "w0": "sin(t) + sin(sqrt(2)*t)"}
    cert = certify(spec(reference=ref))
    data = cert.to_json()
    assert cert.certified and "null" not in json.dumps(data, allow_nan=False)
    assert all(r["overshoot"] == NO_USEFUL_TRANSIENT or 1 <= r["overshoot"] <= TRANSIENT_K_MAX
               for r in data["per_robot"])
    useful = all(r["overshoot"] != NO_USEFUL_TRANSIENT for r in data["per_robot"])
    assert ("transient: no useful transient bound" in render(cert)) == (not useful)
    # (the threshold itself: tests/test_forgery.py, a 20 m ball of the dynamic paper set-up)


def test_irrational_gain_never_crashes_certify():
    """spec.py may reject irrational gains at parse time; if one arrives, certify refuses it (no traceback)."""
    import dataclasses

    import sympy as sp

    from types import MappingProxyType

    s = spec()
    values = dict(s.gains.values)
    values["c2"] = (sp.sqrt(2),) + tuple(values["c2"][1:])
    with pytest.raises(SpecError, match="gains.c2"):  # the boundary refuses it (exit 2 from a config)
        dataclasses.replace(s.gains, values=values)
    # defence in depth: a Gains built past its validation still never crashes certify
    gains = dataclasses.replace(s.gains)
    object.__setattr__(gains, "values", MappingProxyType(values))
    cert = certify(dataclasses.replace(s, gains=gains))
    assert not cert.certified and "not an exact rational" in cert.reason
    assert "null" not in json.dumps(cert.to_json(), allow_nan=False)


def test_certificate_reprs_are_compact_and_escaped():
    """Notebook display: a one-line repr and an HTML table whose user texts are escaped."""
    cert = certify(paper_spec("kinematic"), necessity=False)
    assert repr(cert).startswith("Certificate(kinematic, 5 robot(s)") and "CERTIFIED, rate 2" in repr(cert)
    assert len(repr(cert)) < 300
    page = cert._repr_html_()
    assert "CERTIFIED" in page and "exponentially stable" in page
    hostile = cert.with_(certified=False, reason="<script>alert(1)</script>")
    assert "<script>" not in hostile._repr_html_() and "&lt;script&gt;" in hostile._repr_html_()
    assert "NOT CERTIFIED" in repr(hostile)
