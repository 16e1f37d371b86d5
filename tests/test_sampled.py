"""The sampled-data (zero-order hold) certificate against independent ground truth (issue 9 item 5).

Ground truth is computed here, not by the package: the linearization of the pair R1 -> R0 is typed
in from the paper's error dynamics (3)/(25) (the package derives its own from the model
declarations), discretized exactly under the hold by the matrix exponential of the augmented
matrix [[A, B K], [0, 0]], and its spectral radius gives the true rate ``-ln rho / H`` and, by a
fine bisection, the true stability limit.  The nonlinear sampled loop is simulated in global
coordinates with the package's generated controller evaluated at the sample times and held.
"""
from __future__ import annotations

import html

import json
import math
from dataclasses import replace
from fractions import Fraction

import flint
import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from formation_verify.certification import Certificate, certify, recheck
from formation_verify.certification.falsify import falsification_search
from formation_verify.certification.falsify_sampled import sampled_search
from formation_verify.certification.family import family
from formation_verify.certification.pipeline import options_from_spec
from formation_verify.certification.sampled import check_sampled, propose_sampled, search_sampled
from formation_verify.cli import main
from formation_verify.numeric.functions import controller_function, plant_function
from formation_verify.spec import spec_from_dict
from formation_verify.symbolic.pair import closed_loop
from formation_verify.symbolic.sampled import held, sampled_closed_loop, sampled_split
from formation_verify.symbolic.symbols import PAIR

V0, W0 = 15.0, 3.0
KIN = {"c1": 2, "c2": 5}
DYN = {"c3": 12, "c4": 5, "c5": 10, "c6": 10}


def _spec(model: str, gains: dict, w0: str = "3", v0: str = "15"):
    return spec_from_dict({"model": model, "robots": 1, "gains": gains, "reference": {"v0": v0, "w0": w0}})


def _certify(spec, H):
    """certify with the spec's own [certify] options and the sample time H."""
    return certify(spec, replace(options_from_spec(spec), sample_time=sp.Rational(H)))


# -- independent ground truth -------------------------------------------------------------------------------
def _pair_linearization(model: str) -> tuple[np.ndarray, np.ndarray]:
    """Typed in from the paper: R1 following R0, e' = A e + B e_k (held command), linearized at e = 0."""
    if model == "kinematic":  # (3) with (5) held: e = (e_x, e_y, e_th)
        c1, c2 = KIN["c1"], KIN["c2"]
        A = np.array([[0, W0, 0], [-W0, 0, V0], [0, 0, 0]], float)
        B = np.array([[-c2, 0, 0], [0, 0, 0], [0, 0, -c1]], float)
    else:  # (25) with (26) held: e = (e_x, e_y, e_th, e_v, e_w)
        c3, c4, c5, c6 = (DYN[k] for k in ("c3", "c4", "c5", "c6"))
        A = np.zeros((5, 5))
        A[0, 1], A[0, 3] = W0, -1.0
        A[1, 0], A[1, 2] = -W0, V0
        A[2, 4] = -1.0
        B = np.zeros((5, 5))
        B[3, 0], B[3, 3] = c3, -c4
        B[4, 2], B[4, 4] = c5, -c6
    return A, B


def _radius(model: str, H: float) -> float:
    A, B = _pair_linearization(model)
    n = len(A)
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n], M[:n, n:] = A, B
    E = expm(M * H)
    return float(np.max(np.abs(np.linalg.eigvals(E[:n, :n] + E[:n, n:]))))


def true_rate(model: str, H: float) -> float:
    return -math.log(_radius(model, H)) / H


def true_limit(model: str) -> float:
    """First H at which the linearized sampled pair loses stability (scan, then bisection to 1e-9)."""
    h = 0.01
    while _radius(model, h) < 1:
        h += 0.001
    lo, hi = h - 0.001, h
    for _ in range(40):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if _radius(model, mid) < 1 else (lo, mid)
    return lo


def test_ground_truth_of_the_issue():
    """The issue's figure: kinematic, c1 = 2, c2 = 5, v0 = 15, w0 = 3, stable up to H of about 0.36 s."""
    assert 0.355 < true_limit("kinematic") < 0.365


# -- the derivation ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_sampled_loop_is_the_closed_loop_when_nothing_is_held(model):
    """Substituting e_k = e into the derived sampled loop gives the closed loop (16)/(27) exactly."""
    from formation_verify.models import get_model

    rhs, cl = sampled_closed_loop(model), closed_loop(model).rhs
    same = {held(s): s for s in get_model(model).error_state}
    for s in rhs:
        assert sp.simplify(rhs[s].xreplace(same) - cl[s]) == 0, s


@pytest.mark.parametrize("model,gains", [("kinematic", KIN), ("dynamic", DYN)])
def test_split_matches_the_paper_linearization(model, gains):
    """The derived Ac, Bs are the blocks of the typed-in pair linearization, and Ac + Bs = A(w0) of (20)/(32)."""
    A, B = _pair_linearization(model)
    order = {"kinematic": {"e_x": 0, "e_y": 1, "e_th": 2},
             "dynamic": {"e_x": 0, "e_y": 1, "e_th": 2, "e_v": 3, "e_w": 4}}[model]
    sub = {**{PAIR.gain(k): v for k, v in gains.items()}, PAIR.w0: 3}
    for subsystem in ("nominal", "heading"):
        split = sampled_split(model, subsystem)
        idx = [order[str(s)] for s in split.state]
        Ac = np.array(split.Ac.xreplace(sub).evalf(), float)
        Bs = np.array(split.Bs.xreplace(sub).evalf(), float)
        assert np.array_equal(Ac, A[np.ix_(idx, idx)]) and np.array_equal(Bs, B[np.ix_(idx, idx)])
    fam = family(model, "nominal", gains)
    split = sampled_split(model, "nominal")
    assert (split.Ac + split.Bs).xreplace(sub) == fam.A0 + 3 * fam.A1


# -- the certificate against the truth -----------------------------------------------------------------------
@pytest.fixture(scope="module")
def certs():
    out = {}
    for model, gains in (("kinematic", KIN), ("dynamic", DYN)):
        c = _certify(_spec(model, gains), sp.Rational(1, 10))
        assert c.certified, c.reason
        out[model] = c
    return out


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_targets_rate_at_0_1_and_max_sample_time(certs, model):
    """Measured: certified rate >= 90 % of the true rate at H = 0.1 s; max_sample_time in [80 %, 100 %] of the limit."""
    s = certs[model].sampled
    rate, limit = true_rate(model, 0.1), true_limit(model)
    assert s.rate <= rate and s.rate >= 0.9 * rate, (s.rate, rate)
    assert 0.8 * limit <= s.max_sample_time_float <= limit, (s.max_sample_time_float, limit)
    print(f"{model}: rate {s.rate:.6g} / true {rate:.6g} = {s.rate / rate:.4f}; max_sample_time "
          f"{s.max_sample_time_float:.6g} / true {limit:.6g} = {s.max_sample_time_float / limit:.4f}")


@pytest.mark.parametrize("model,gains", [("kinematic", KIN), ("dynamic", DYN)])
def test_a_sample_time_above_the_true_limit_is_not_certified(model, gains):
    limit = true_limit(model)
    H = flint.fmpq(int(limit * 1.02 * 1e6), 10**6)
    c = _certify(_spec(model, gains), sp.Rational(int(H.p), int(H.q)))
    assert not c.certified and "not certified" in c.reason
    assert c.sampled.max_sample_time_float <= limit
    # the exact checker refuses a valid limit certificate moved above the true limit
    assert all(check_sampled(sc).holds for sc in c.sampled.limit.values())
    moved = [_edit(sc, sample_time=f"{H.p}/{H.q}") for sc in c.sampled.limit.values()]
    assert any(not check_sampled(m).holds for m in moved)


def test_search_never_certifies_beyond_the_truth_on_a_grid():
    """Every sample time of a grid across the limit: certified only where the typed-in linearization is stable."""
    problems = {"nominal-1": ("kinematic", "nominal", {"c2": "5"}, "3"),
                "heading-1": ("kinematic", "heading", {"c1": "2"}, "3")}
    for H in (flint.fmpq(3, 10), flint.fmpq(35, 100), flint.fmpq(36, 100), flint.fmpq(37, 100), flint.fmpq(2, 1)):
        certs = {cid: propose_sampled(*p, H) for cid, p in problems.items()}
        if all(c is not None for c in certs.values()):
            assert _radius("kinematic", float(H)) < 1, float(H)
    assert propose_sampled("kinematic", "nominal", {"c2": "5"}, "3", flint.fmpq(37, 100)) is None


# -- the exact checker rejects broken certificates ---------------------------------------------------------------
def _edit(sc, **kw):
    return type(sc)(**{**{f: getattr(sc, f) for f in sc.keys()}, **kw})


def test_checker_rejects_broken_certificates():
    sc = propose_sampled("kinematic", "nominal", {"c2": "5"}, "3", flint.fmpq(1, 10))
    assert sc is not None and check_sampled(sc).holds
    lam = Fraction(sc.rate)
    bad = [
        _edit(sc, rate=str(lam * Fraction(11, 10))),                      # rate above the true one
        _edit(sc, gamma2="1"),                                           # intersample factor too small
        _edit(sc, Bs=(("-6", "0"), ("0", "0"))),                        # another gain than the derivation's
        _edit(sc, gains={"c2": "6"}),                                    # matrices of c2 = 5 stated for c2 = 6
        _edit(sc, w0="2"),
        _edit(sc, sample_time="3/10"),                                   # H moved
        _edit(sc, P=((sc.P[0][0], sc.P[0][1]), (sc.P[0][1], str(-Fraction(sc.P[1][1]))))),  # not PD
        _edit(sc, P=((sc.P[0][0], "0"), ("0", sc.P[1][1]))),             # another P
        _edit(sc, pmin=str(Fraction(sc.pmin) * 2)),
        _edit(sc, pieces=17),
        _edit(sc, subsystem="heading"),
    ]
    for b in bad:
        assert not check_sampled(b).holds, b


# -- simulation of the sampled nonlinear loop ---------------------------------------------------------------------
def _rotation_errors(lp, p):
    dx, dy, dth = lp[0] - p[0], lp[1] - p[1], lp[2] - p[2]
    c, s = math.cos(p[2]), math.sin(p[2])
    return np.array([c * dx + s * dy, -s * dx + c * dy, dth])


def simulate_sampled(model: str, e0: np.ndarray, H: float, t_end: float, per_step: int = 8):
    """R0 and R1 in global coordinates; R1's controller (the package's generated one) evaluated at t_k and held.

    Returns times and the error state (e_x, e_y, e_th[, e_v, e_w]) on ``per_step`` points per sample interval.
    """
    ctl, plant = controller_function(model), plant_function(model)
    lead = np.zeros(3)
    # follower pose from the errors: invert the rotation (2) of (13) with zero offsets
    th = lead[2] - e0[2]
    c, s = math.cos(th), math.sin(th)
    dx, dy = c * e0[0] - s * e0[1], s * e0[0] + c * e0[1]
    pose = np.array([lead[0] - dx, lead[1] - dy, th])
    if model == "kinematic":
        gains = [KIN["c1"], KIN["c2"]]
        z = np.concatenate([lead, pose])
    else:
        gains = [DYN[k] for k in ("c3", "c4", "c5", "c6")]
        z = np.concatenate([lead, pose, [V0 + e0[3], W0 + e0[4]]])
    times, errs = [], []
    t = 0.0
    while t < t_end - 1e-12:
        lp, fz = z[:3], z[3:]
        if model == "kinematic":
            u = np.array(ctl(lp, [V0, W0], fz[:3], [0, 0, 0], gains)).ravel()
        else:
            u = np.array(ctl(lp, [V0, W0], [0, 0], fz[:3], fz[3:], [0, 0, 0], gains, [1, 1])).ravel()

        def rhs(_t, y, u=u):
            ldot = [V0 * math.cos(y[2]), V0 * math.sin(y[2]), W0]
            fdot = np.array(plant(y[3:], u) if model == "kinematic" else plant(y[3:], u, [1, 1])).ravel()
            return np.concatenate([ldot, fdot])

        grid = np.linspace(t, t + H, per_step + 1)
        sol = solve_ivp(rhs, (t, t + H), z, t_eval=grid, rtol=1e-11, atol=1e-13, method="DOP853")
        for k in range(per_step):
            y = sol.y[:, k]
            e = _rotation_errors(y[:3], y[3:6])
            if model == "dynamic":
                e = np.concatenate([e, [y[6] - V0, y[7] - W0]])
            times.append(sol.t[k])
            errs.append(e)
        z, t = sol.y[:, -1], t + H
    return np.array(times), np.array(errs)


NOMINAL = {"kinematic": [0, 1], "dynamic": [0, 3, 1]}   # x1 = (e_x, e_y) / (e_x, e_v, e_y)
HEADING = {"kinematic": [2], "dynamic": [2, 4]}          # x2 = e_th / (e_th, e_w)


def bound_violation(times, norms, k: float, rate: float) -> float:
    """Largest ``|x(t)| / (k e^(-rate t) |x(0)|)`` (> 1: the stated bound is violated)."""
    return float(np.max(norms / (k * np.exp(-rate * times) * norms[0])))


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_nonlinear_sampled_loop_respects_each_certified_subsystem_bound(certs, model):
    """x2 = 0 stays 0 in the nonlinear sampled loop and x1 then obeys its certified bound (intersample included);
    x2 alone obeys its own.  A falsification search over directions; the same search flags a forged rate."""
    s = certs[model].sampled
    nom, head = s.certificates["nominal-1"], s.certificates["heading-1"]
    rng = np.random.default_rng(9)
    n = 3 if model == "kinematic" else 5
    worst = {"nominal": 0.0, "heading": 0.0}
    forged = 0.0
    for trial in range(4):
        for part, idx, sc in (("nominal", NOMINAL[model], nom), ("heading", HEADING[model], head)):
            e0 = np.zeros(n)
            e0[idx] = rng.normal(size=len(idx)) * 0.2
            times, errs = simulate_sampled(model, e0, 0.1, 4.0)
            other = HEADING[model] if part == "nominal" else NOMINAL[model]
            if part == "nominal":
                assert np.max(np.abs(errs[:, other])) < 1e-9  # x2 stays at 0 under the hold
            norms = np.linalg.norm(errs[:, idx], axis=1)
            worst[part] = max(worst[part], bound_violation(times, norms, sc.overshoot, sc.rate_float))
            if part == "nominal":
                forged = max(forged, bound_violation(times, norms, sc.overshoot, 2.5 * sc.rate_float))
    assert worst["nominal"] <= 1 + 1e-6 and worst["heading"] <= 1 + 1e-6, worst
    print(f"{model}: worst |x(t)| / bound: nominal {worst['nominal']:.4f}, heading {worst['heading']:.4f}; "
          f"forged rate: {forged:.3g}")
    assert forged > 1, "a rate 2.5 times the certified one (same K) must be violated somewhere"


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_nonlinear_sampled_loop_decays_no_slower_than_certified(certs, model):
    """Small errors in every coordinate: the decay rate measured at the sample times is >= the certified loop rate."""
    rate = certs[model].sampled.rate
    n = 3 if model == "kinematic" else 5
    e0 = np.full(n, 1e-3)
    times, errs = simulate_sampled(model, e0, 0.1, 8.0, per_step=1)
    norms = np.linalg.norm(errs, axis=1)
    a, b = len(times) // 2, len(times) - 1
    measured = -math.log(norms[b] / norms[a]) / (times[b] - times[a])
    print(f"{model}: measured decay rate {measured:.4g} at the sample times, certified {rate:.6g}")
    assert measured >= rate * 0.98, (measured, rate)


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_held_loop_search_beside_the_section(certs, model):
    """certify's search simulates the held pair loop: nothing contradicts the section, and its simulated rate is
    the independent truth (expm of the typed-in linearization) -- the search measures what it says."""
    c = certs[model]
    held = sampled_search(c)
    assert held.violations == ()
    assert held.loop["certificates"]["simulated_rate"] == pytest.approx(true_rate(model, 0.1), rel=1e-7)
    limit = float(Fraction(c.sampled.max_sample_time))
    assert held.loop["limit"]["simulated_rate"] == pytest.approx(true_rate(model, limit), rel=1e-6)
    for part in ("certificates", "limit"):
        for cid, r in held.subsystems[part].items():
            assert 1.0 <= r["worst_ratio"] <= r["certified_K"] and r["certified_rate"] <= r["simulated_rate"], (cid, r)


def test_held_loop_search_flags_a_forged_rate_and_a_forged_constant(certs):
    """A sampled certificate claiming 1.5x its rate, or a 10x smaller intersample factor, and a loop rate above the
    truth: the search reports each as a violation (a bug), and certify's search carries them."""
    c = certs["kinematic"]
    s = c.sampled
    nom = s.certificates["nominal-1"]
    fast = replace(nom, rate=str(Fraction(nom.rate) * Fraction(3, 2)))
    small = replace(nom, gamma2=str(Fraction(nom.gamma2) / 100))
    for forged, word in ((fast, "simulated rate"), (small, "exceeds the certified K")):
        bad = replace(c, sampled=replace(s, certificates={**s.certificates, "nominal-1": forged}))
        v = sampled_search(bad).violations
        assert any("nominal-1" in x and word in x for x in v), v
    loop = replace(c, sampled=replace(s, rate=1.01 * true_rate("kinematic", 0.1)))
    assert any("loop rate" in x for x in sampled_search(loop).violations)
    report = falsification_search(_spec("kinematic", KIN), replace(c, sampled=replace(
        s, certificates={**s.certificates, "nominal-1": fast})), 0.2)
    assert any("sampled nominal-1" in x for x in report.violations)
    assert "sampled" in report.to_json()


# -- time-varying references, the CLI, the file ----------------------------------------------------------------
def test_time_varying_reference_is_refused_with_the_reason():
    c = _certify(_spec("kinematic", KIN, w0="3*sin(t)", v0="1"), sp.Rational(1, 10))
    assert not c.certified and "constant reference" in c.reason and "w0(t) - w0(t_k)" in c.reason
    c = _certify(_spec("kinematic", KIN, w0="3", v0="15 + sin(t)"), sp.Rational(1, 10))
    assert not c.certified and "constant reference" in c.reason


def test_file_round_trip_and_check(certs, tmp_path, capsys):
    data = json.loads(json.dumps(certs["kinematic"].to_json()))
    assert recheck(Certificate.from_json(data)).ok
    path = tmp_path / "c.json"
    path.write_text(json.dumps(data))
    capsys.readouterr()
    assert main(["check", str(path)]) == 0


@pytest.mark.parametrize("edit,word", [
    (lambda s: s.__setitem__("max_sample_time", "9/10"), "max_sample_time"),
    (lambda s: s.__setitem__("rate", s["rate"] * 1.2), "rate"),
    (lambda s: s.__setitem__("limit_rate", s["limit_rate"] + 1), "limit_rate"),
    (lambda s: [c.__setitem__("sample_time", "9/10") for c in s["limit"].values()], "limit"),
    (lambda s: s["certificates"]["nominal-1"].__setitem__("rate", "4"), "nominal-1"),
    (lambda s: s["certificates"].__setitem__("nominal-1", s["limit"]["nominal-1"]), "sample time"),
    (lambda s: s["certificates"].pop("heading-1"), "one certificate per"),
])
def test_forged_sampled_sections_are_rejected(certs, edit, word):
    data = json.loads(json.dumps(certs["kinematic"].to_json()))
    edit(data["sampled"])
    try:
        cert = Certificate.from_json(data)
    except ValueError:
        return
    r = recheck(cert)
    assert not r.ok and word in r.reason, r.reason


def test_cli_sample_time_option(tmp_path, capsys):
    cfg = tmp_path / "k.toml"
    cfg.write_text('model = "kinematic"\nrobots = 1\n[reference]\nv0 = "15"\nw0 = "3"\n[gains]\nc1 = 2\nc2 = 5\n')
    capsys.readouterr()
    assert main(["certify", str(cfg), "--sample-time", "0.1", "--json", str(tmp_path / "c.json"),
                 "--report", str(tmp_path / "r.html")]) == 0
    out = capsys.readouterr().out
    assert "sampled-data loop" in out and "max_sample_time" in out
    line = next(x for x in out.splitlines() if x.startswith("sampled-data loop"))
    page = (tmp_path / "r.html").read_text(encoding="utf-8")  # the HTML report shows the same line
    assert "<h3>Sampled-data loop</h3>" in page and html.escape(line.strip(), quote=True) in page
    assert main(["check", str(tmp_path / "c.json")]) == 0
    assert main(["certify", str(cfg), "--sample-time", "-1"]) == 2
    assert "--sample-time" in capsys.readouterr().err
