"""The tight robustness bound against independent ground truth, and the falsification search built into certify.

Ground truth of the robustness bound (method ``impulse-l1``): the exact worst case of the linearized
loop, ``d sup_|u|=1 int_0^oo |u^T e^{A s} E| ds``, computed here independently on a fine grid with
scipy's ``expm`` (never with the certified code).  The search must never exceed a certified bound
(five set-ups: both paper set-ups, a branching tree, a periodic reference, other gains), and it must
find a planted violation.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.linalg import expm

from formation_verify.certification import Certificate, certify, recheck
from formation_verify.certification.falsify import (error_size, falsification_search, search_simulator,
                                                    simulate_errors, worst_disturbance_responses,
                                                    worst_transient_ratios)
from formation_verify.certification.family import family
from formation_verify.certification.robustness import disturbance_column, impulse_l1
from formation_verify.cli import main
from formation_verify.spec import paper_spec, spec_from_dict

SEARCH = 2.0  # seconds per set-up: enough to come within a few % of the exact worst disturbance (measured)


def exact_linearized_worst_case(A: np.ndarray, E: np.ndarray, d: float, *, dt: float = 5e-4, T: float = 30.0) -> float:
    """``d sup_u int |u^T e^{As} E| ds`` (scipy): impulse response by ``expm`` on a fine grid, trapezoid rule;
    the sup over unit u by a fine grid of the circle (m = 2) or a grid of the sphere refined by Nelder-Mead."""
    from scipy.optimize import minimize

    Phi = expm(A * dt)
    h = [E]
    for _ in range(int(T / dt)):
        h.append(Phi @ h[-1])
    h = np.array(h)
    m = len(E)

    def F(U):
        # in blocks of directions: the whole (60001 x 20001) table took 19 GB, and two at once under pytest-xdist
        # were killed by the OOM killer; each column is the same dot products, so the values are unchanged
        out = []
        for k in range(0, len(U), 500):
            vals = np.abs(h @ U[k:k + 500].T)
            out.append((vals.sum(0) - 0.5 * (vals[0] + vals[-1])) * dt)
        return np.concatenate(out)

    if m == 2:
        ph = np.linspace(0, np.pi, 20001)
        return d * float(F(np.stack([np.cos(ph), np.sin(ph)], 1)).max())
    unit = lambda a: np.array([[np.sin(a[0]) * np.cos(a[1]), np.sin(a[0]) * np.sin(a[1]), np.cos(a[0])]])  # noqa
    grid = [(a, b) for a in np.linspace(0, np.pi, 41) for b in np.linspace(0, np.pi, 41)]
    vals = list(F(np.concatenate([unit(g) for g in grid])))
    best = minimize(lambda a: -float(F(unit(a))[0]), grid[int(np.argmax(vals))], method="Nelder-Mead",
                    options={"xatol": 1e-7, "fatol": 1e-10})
    return d * max(max(vals), -float(best.fun))


def _spec(model="kinematic", robots=3, leaders=None, gains=None, w0="3", v0="15", **certify_opts):
    gains = gains or ({"c1": 2, "c2": 5} if model == "kinematic" else {"c3": 12, "c4": 5, "c5": 10, "c6": 10})
    data = {"model": model, "robots": robots, "gains": gains, "reference": {"v0": v0, "w0": w0}}
    if leaders is not None:
        data["formation"] = {"leaders": leaders, "offsets": [[0, 0, 0]] * robots}
    if certify_opts:
        data["certify"] = certify_opts
    return spec_from_dict(data)


@pytest.fixture(scope="module")
def paper():
    return {m: certify(paper_spec(m), search=SEARCH) for m in ("kinematic", "dynamic")}


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_robustness_within_1_25_of_exact_linearized_worst_case(paper, model):
    """Issue 8 item 5: paper set-up, |delta| <= 0.5 on R2: certified within 1.25x of the exact linearized
    worst case (measured 1.017x kinematic, 1.004x dynamic), and never below it."""
    cert = paper[model]
    spec = paper_spec(model)
    for i in (2, 3):  # R2 itself (E_F) and its follower R3 (E_L = -E_F)
        gi = {g: spec.gains.of(g, i) for g in _gain_names(model)}
        fam = family(model, "nominal", gi)
        A = fam.numeric(3.0)
        E = np.zeros(fam.size)
        E[fam.state.index("ex")] = -1.0 if i == 2 else 1.0
        exact = exact_linearized_worst_case(A, E, 0.5)
        stated = cert.robustness["ultimate_bounds"][str(i)]
        assert cert.robustness["method"][str(i)] == "impulse-l1"
        assert exact <= stated <= 1.25 * exact, (i, stated, exact)
        assert stated <= 1.03 * exact  # what the grid actually gives (a regression guard on the tightness)
    assert cert.robustness["ultimate_bounds"]["1"] == 0.0 and cert.robustness["ultimate_bounds"]["4"] == 0.0
    # the figures: exact 0.1767 m / 0.8485 m; before this bound 0.663 m / 2.713 m were certified
    assert cert.robustness["ultimate_bounds"]["2"] < {"kinematic": 0.19, "dynamic": 0.86}[model]


def _gain_names(model):
    from formation_verify.models import get_model

    return tuple(get_model(model).gains)


def test_impulse_l1_scalar_closed_form():
    """x' = -a x + delta: J = 1/a exactly; the bound is above it and tight; a faster decay gives a smaller bound."""
    for a in ("2", "1/3"):
        J, horizon, steps = impulse_l1((("-" + a,),), ("1",), "1", a)
        exact = 1 / float(eval(a))  # noqa: S307 -- test literal
        assert exact <= J <= 1.01 * exact and steps > 10 and horizon > 0


def test_impulse_l1_is_an_upper_bound_of_a_rotation_system():
    """A = [[-1, 3], [-3, -1]], E = (1, 0): |h(s)| = e^{-s}, so J <= int e^{-s} = 1, and J >= sup_u... (fine grid)."""
    J, _, _ = impulse_l1((("-1", "3"), ("-3", "-1")), ("1", "0"), "1", "1")
    exact = exact_linearized_worst_case(np.array([[-1.0, 3.0], [-3.0, -1.0]]), np.array([1.0, 0.0]), 1.0)
    assert exact <= J <= 1.02 * exact and J <= 1.0 + 1e-9


def test_an_impulse_enclosure_that_outgrows_floats_falls_back_to_the_lyapunov_bound():
    """Dynamic c3 = 74/9, c4 = 1 (a point of the benchmark's 40 x 40 sweep): the ball recursion's enclosure is not
    finite; impulse_l1 says so (NoImpulseBound, not a ValueError, which was an internal error of certify), and
    certify states the Lyapunov-certificate bound instead."""
    import dataclasses

    import sympy as sp

    from formation_verify.certification.robustness import NoImpulseBound
    from formation_verify.spec import Gains
    base = paper_spec("dynamic")
    values = {name: list(row) for name, row in base.gains.values.items()}
    values["c3"], values["c4"] = [sp.Rational(74, 9)] * 5, [sp.Integer(1)] * 5
    cert = certify(dataclasses.replace(base, gains=Gains(values, 5)), necessity=False)
    assert cert.certified
    lyap = cert.lyapunov[cert.per_robot[1].nominal]
    A = [[sp.Rational(a) + 3 * sp.Rational(b) for a, b in zip(r0, r1)] for r0, r1 in zip(lyap.A0, lyap.A1)]
    E = disturbance_column("dynamic", base.formation.leaders, 2, 2)
    with pytest.raises(NoImpulseBound):
        impulse_l1(tuple(map(tuple, A)), tuple(E), str(sp.Rational(lyap.pmax) / sp.Rational(lyap.pmin)), lyap.rate)
    rb = cert.robustness
    assert rb["method"]["2"] == rb["method"]["3"] == "lyapunov"
    assert 0 < rb["ultimate_bounds"]["2"] < float("inf")

def test_search_simulator_matches_cvodes():
    """The batched RK4 of the search against the CVODES error simulation (both from the same derived closed loop)."""
    spec = _spec("dynamic", robots=3)
    sim = search_simulator(spec, 3.0)
    rng = np.random.default_rng(5)
    e0 = rng.normal(size=(3, error_size("dynamic"))) * 0.4
    X = sim.run(e0.reshape(1, -1))[0]
    times, E = simulate_errors(spec, e0, sim.times[-1], dt=sim.dt)
    assert np.max(np.abs(X - E.reshape(len(times), -1))) < 1e-5


SETUPS = {
    "paper-kinematic": None, "paper-dynamic": None,
    "branching-tree": dict(model="kinematic", robots=5, leaders=[0, 1, 1, 2, 2]),
    "periodic": dict(model="kinematic", robots=2, gains={"c1": 2, "c2": 4}, v0="1", w0="3*sin(t)"),
    "dynamic-other-gains": dict(model="dynamic", robots=3, gains={"c3": 8, "c4": 4, "c5": 6, "c6": 5},
                                disturbance_robot=1, disturbance_bound="1/4"),
}


@pytest.mark.parametrize("name", list(SETUPS))
def test_search_never_exceeds_a_certified_bound(paper, name, monkeypatch):
    """Five set-ups (a branching tree with the disturbance on R2 feeding R4 and R5; a periodic reference;
    the disturbance on the leader R1): no violation, every worst value below its certified bound, and for a
    constant reference the worst disturbance found within a few % of the certified bound (the bound is tight
    and the search strong)."""
    if name.startswith("paper"):
        cert = paper[name.split("-")[1]]
    else:
        if name == "periodic":
            import formation_verify.certification.routes.periodic as periodic
            monkeypatch.setattr(periodic, "PERIODIC_GRIDS", (512,))
        kw = dict(SETUPS[name])
        opts = {k: kw.pop(k) for k in ("disturbance_robot", "disturbance_bound") if k in kw}
        cert = certify(_spec(**kw, **opts), search=SEARCH)
    assert cert.certified, cert.reason
    s = cert.search
    assert s and not s["violations"], s.get("violations")
    for i, r in s["transient"]["robots"].items():
        assert r["worst_ratio"] >= 1.0
        if r["certified_K"] is not None:
            assert r["worst_ratio"] <= r["certified_K"]
    dist = s["disturbance"]["robots"]
    rb = cert.robustness
    assert set(dist) == {i for i, m in rb["method"].items() if m != "unaffected"}
    for i, r in dist.items():
        assert 0 < r["worst_response"] <= r["certified_ultimate_bound"] == rb["ultimate_bounds"][i]
        if rb["method"][i] == "impulse-l1":
            assert r["worst_response"] >= 0.95 * r["certified_ultimate_bound"], (i, r)
    if name == "branching-tree":
        assert set(dist) == {"2", "4", "5"}
    # informational: check accepts the file with the search in it, and a forged search result changes nothing
    data = json.loads(json.dumps(cert.to_json()))
    if name in ("branching-tree", "paper-kinematic"):
        assert recheck(Certificate.from_json(data)).ok
        data["search"]["transient"]["robots"]["1"]["worst_ratio"] = 1e9
        assert recheck(Certificate.from_json(data)).ok


def test_a_planted_violation_is_found():
    """A deliberately broken certificate (ultimate bounds shrunk 10x, robot 1's K set to 1.5): the search reports
    each as a violation."""
    cert = certify(_spec("kinematic", robots=2))
    per = tuple(r.__class__(**{**{f: getattr(r, f) for f in r.keys()},
                               "ultimate_bound": (r.ultimate_bound or 0) / 10,
                               "overshoot": 1.5 if r.robot == 1 else r.overshoot}) for r in cert.per_robot)
    broken = cert.with_(per_robot=per)
    report = falsification_search(_spec("kinematic", robots=2), broken, 1.5)
    text = " ".join(report.violations)
    assert "robot 1: simulated transient ratio" in text and "certified K = 1.5" in text
    assert "robot 2: simulated disturbance response" in text


def test_cli_violation_is_loud_and_exits_1(monkeypatch, capsys):
    """`certify --search`: a planted wrong bound (the robustness bounds cut to a tenth): printed loudly, exit 1."""
    import formation_verify.certification.pipeline as pipeline
    from formation_verify.certification.robustness import RobustBound

    real = pipeline.robustness_bounds

    def tenth(*args, **kw):
        return {i: RobustBound(b.robot, b.method, b.bound / 10) for i, b in real(*args, **kw).items()}

    monkeypatch.setattr(pipeline, "robustness_bounds", tenth)
    rc = main(["certify", "--model", "kinematic", "--search", "1.5"])
    out, err = capsys.readouterr()
    assert rc == 1
    assert "!!! FALSIFIED (kinematic): robot 2: simulated disturbance response" in err and "VIOLATION" in out


def test_cli_search_option_and_config_key(tmp_path, capsys):
    assert main(["certify", "--model", "kinematic", "--search", "-1"]) == 2
    assert "--search" in capsys.readouterr().err
    assert main(["certify", "--model", "kinematic", "--search", "abc"]) == 2
    capsys.readouterr()
    path = tmp_path / "c.json"
    assert main(["certify", "--model", "kinematic", "--search", "0", "--json", str(path)]) == 0
    out = capsys.readouterr().out
    assert "search (" not in out and "search" not in json.loads(path.read_text())
    cfg = tmp_path / "f.toml"
    cfg.write_text('model = "kinematic"\nrobots = 2\n[gains]\nc1 = 2\nc2 = 5\n[reference]\nv0 = "15"\nw0 = "3"\n'
                   "[certify]\nsearch = 1\nsearch_seed = 7\n")
    assert main(["certify", str(cfg), "--json", str(path)]) == 0
    out = capsys.readouterr().out
    assert "search (simulation, not a proof" in out and "certified <=" in out and "worst found" in out
    data = json.loads(path.read_text())
    assert data["search"]["seed"] == 7 and data["search"]["violations"] == []
    cfg.write_text(cfg.read_text().replace("search = 1", "search = -2"))
    assert main(["certify", str(cfg)]) == 2
    assert "certify.search" in capsys.readouterr().err


def test_every_start_of_the_transient_search_is_in_the_ball(monkeypatch):
    """Regression: the random phase drew 'smaller radius' and 'on the boundary' independently, so some starts
    had radius up to 2 rho -- outside the ball the bound is stated on (a ratio there is no counterexample)."""
    from formation_verify.certification import falsify as F
    spec = _spec("kinematic", robots=3)
    worst = []
    orig = F._Batch.run

    def spy(self, x0, *args, **kw):
        worst.append(float(np.linalg.norm(x0.reshape(x0.shape[0], -1, self.ns), axis=2).max()))
        return orig(self, x0, *args, **kw)
    monkeypatch.setattr(F._Batch, "run", spy)
    rho = 0.5
    worst_transient_ratios(spec, {1: 2.0, 2: 2.0, 3: 2.0}, rho, 0.5, seed=3)
    assert worst and max(worst) <= rho * (1 + 1e-12), max(worst)


def test_worst_transient_ratios_api_per_robot():
    """The search exposed for the envelope: robot -> worst ratio, seeded (the same seed and budget: the same
    random starts), each ratio at least 1 (t = 0) and its witness inside the ball."""
    spec = _spec("kinematic", robots=3)
    res = worst_transient_ratios(spec, {1: 2.0, 2: 2.0, 3: 2.0}, 1.0, 1.0, seed=3)
    assert set(res.ratios) == {1, 2, 3} and all(r > 1.0 for r in res.ratios.values())
    for i, w in res.witnesses.items():
        assert max(np.linalg.norm(np.array(w), axis=1)) <= 1.0 + 1e-12
    dist = worst_disturbance_responses(spec, 2, 0.5, [2, 3], 1.0, rate=2.49)
    assert dist.responses[2] > 0.15
