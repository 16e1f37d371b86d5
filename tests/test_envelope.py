"""The cascade envelope (certification/envelope.py): its pieces checked exactly, its bound held against a search.

The envelope is a comparison system along the tree, solved on a time grid in ball arithmetic.
Its two metrics are derived and checked exactly here (each against a deliberately broken
input), and the certified ``K_i``, ``M_i`` are held against an adversarial search of the full
nonlinear closed loop from the ball boundary (tests/envelope_search.py): a found ratio above
``K_i`` is a bug.
"""
from __future__ import annotations

import copy
import json
from fractions import Fraction

import flint
import numpy as np
import pytest
import sympy as sp
from envelope_search import search

from formation_verify.arith import principal_minors_nonneg, qlin, qmat, qmul, qT
from formation_verify.defaults import ENVELOPE_HORIZON
from formation_verify.certification import Certificate, certify, recheck
from formation_verify.certification.envelope import log_norm_bound, nonexpansive_metric
from formation_verify.certification.family import family
from formation_verify.scenarios import Scenario, poses_with_errors
from formation_verify.simulation.run import simulate
from formation_verify.spec import paper_spec, spec_from_dict


@pytest.fixture(scope="module")
def certs():
    return {m: certify(paper_spec(m)) for m in ("kinematic", "dynamic")}


def _fam(model, gains):
    f = family(model, "nominal", gains)
    rows = lambda M: tuple(tuple(str(M[a, b]) for b in range(M.shape[1])) for a in range(M.shape[0]))  # noqa: E731
    return rows(sp.Matrix(f.A0)), rows(sp.Matrix(f.A1))


def test_nonexpansive_metric_is_derived_and_exact():
    A0, A1 = _fam("kinematic", {"c1": 2, "c2": 5})
    P0, lo, hi = nonexpansive_metric(A0, A1)
    assert [[int(x) for x in r] for r in P0] == [[1, 0], [0, 1]]
    A0, A1 = _fam("dynamic", {"c3": 17, "c4": 5, "c5": 10, "c6": 10})
    P0, lo, hi = nonexpansive_metric(A0, A1)
    # proportional to diag(c3, 1, c3) in (e_x, e_v, e_y)
    d = [P0[k][k] for k in range(3)]
    assert all(P0[a][b] == 0 for a in range(3) for b in range(3) if a != b)
    assert d[0] == d[2] and d[0] == 17 * d[1]
    assert lo <= min(d) and hi >= max(d)
    # the properties themselves, exactly
    P, a0, a1 = [list(r) for r in P0], qmat(A0), qmat(A1)
    assert all(x == 0 for r in qlin((1, qmul(P, a1)), (1, qmul(qT(a1), P))) for x in r)
    assert principal_minors_nonneg(qlin((-1, qmul(P, a0)), (-1, qmul(qT(a0), P))))


def test_nonexpansive_metric_refuses_an_expanding_drift():
    """A0 with a positive diagonal entry: no P0 makes the drift non-expansive, so none is returned."""
    A0, A1 = (("1", "0"), ("0", "0")), (("0", "1"), ("-1", "0"))
    assert nonexpansive_metric(A0, A1) is None


def test_log_norm_bound_is_exact_at_the_nodes(certs):
    for c in certs.values():
        for lc in c.lyapunov.values():
            if lc.subsystem != "nominal":
                continue
            m = log_norm_bound(lc)
            up = float(m.mid()) + float(m.rad())
            mq = flint.fmpq(int(up * 2**40) + 1, 2**40)
            a1 = qmat(lc.A1)
            for node in lc.nodes:
                P = qmat(node)
                S = qlin((1, qmul(P, a1)), (1, qmul(qT(a1), P)))
                assert principal_minors_nonneg(qlin((2 * mq, P), (-1, S)))
                assert principal_minors_nonneg(qlin((2 * mq, P), (1, S)))
            # and it is not vacuous: strictly below the generic sqrt(kappa) |A1|_F
            kappa = float(flint.fmpq(*map(int, lc.pmax.split("/"))) / flint.fmpq(*map(int, lc.pmin.split("/"))))
            assert up < np.sqrt(kappa) * np.sqrt(2)


def test_log_norm_bound_without_nodes_is_the_generic_one(certs):
    lc = certs["kinematic"].lyapunov["nominal-1"]
    bare = lc.__class__(**{**{k: getattr(lc, k) for k in lc.keys()}, "nodes": ()})
    m = log_norm_bound(bare)
    kappa = float(flint.fmpq(*map(int, lc.pmax.split("/"))) / flint.fmpq(*map(int, lc.pmin.split("/"))))
    assert float(m.mid()) == pytest.approx(np.sqrt(kappa) * np.sqrt(2), rel=1e-9)


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_envelope_holds_against_an_adversarial_search(certs, model):
    """No simulated ratio max_t |e_i(t)| e^{lambda_i t}/|e_i(0)| from the ball boundary exceeds K_i, nor sup|x1_i| M_i."""
    c = certs[model]
    lam = np.array([r.closed_loop_rate for r in c.per_robot])
    # past the envelope's horizon T = ENVELOPE_HORIZON / min l2, where the analytic tail bound takes over
    heading = min(r.heading_rate for r in c.per_robot)
    t_end = max(10.0 / lam.min(), 1.5 * ENVELOPE_HORIZON / heading)
    res = search(paper_spec(model), lam, 1.0, random=60, rounds=2, climbers=8, t_end=t_end, dt=0.01)
    for r, found, sup in zip(c.per_robot, res.ratio, res.x1_sup):
        if r.overshoot is None:
            continue
        assert found <= r.overshoot, (model, r.robot, found, r.overshoot)
        assert sup <= r.x1_sup, (model, r.robot, sup, r.x1_sup)
    # the leader's K is within 10x of the worst ratio found (regression guard on the tightness)
    assert c.per_robot[0].overshoot <= 10 * res.ratio[0] or model != "kinematic"


def test_envelope_on_a_small_ball_is_smaller():
    """K depends on the ball: a smaller ball gives a smaller (never larger) K for every robot."""
    base = {"model": "kinematic", "robots": 3, "gains": {"c1": 2, "c2": 5}, "reference": {"v0": "15", "w0": "3"}}
    big = certify(spec_from_dict({**base, "certify": {"ball_radius": 1}}))
    small = certify(spec_from_dict({**base, "certify": {"ball_radius": "1/10"}}))
    for a, b in zip(big.per_robot, small.per_robot):
        assert b.overshoot <= a.overshoot
        assert b.x1_sup <= a.x1_sup


def test_check_rejects_a_lowered_K(certs):
    data = json.loads(json.dumps(certs["kinematic"].to_json()))
    assert recheck(Certificate.from_json(data)).ok
    for field in ("overshoot", "x1_sup", "log10_overshoot"):
        bad = copy.deepcopy(data)
        bad["per_robot"][2][field] *= 0.99
        r = recheck(Certificate.from_json(bad))
        assert not r.ok and "is below the recomputed" in r.reason, (field, r.reason)


# -- certified separation ------------------------------------------------------------------------------------


def _triangle_spec(radius):
    return spec_from_dict({"model": "kinematic", "robots": 3, "gains": {"c1": 2, "c2": 5},
                           "reference": {"v0": "15", "w0": "3"},
                           "formation": {"leaders": [0, 1, 2],
                                         "offsets": [[0, 0, 0], ["sqrt(3)/2", "1/2", 0], [0, -1, 0]]},
                           "certify": {"ball_radius": radius}})


def test_separation_holds_against_simulated_trajectories():
    """From the ball boundary, no pair of robots comes closer than the certified separation."""

    radius = "1/40"
    spec = _triangle_spec(radius)
    c = certify(spec)
    sep = c.separation
    assert sep is not None and sep["collision_free"] and len(sep["phases"]) == 1
    bound = sep["phases"][0]["min_distance"]
    assert 0 < bound < 1
    rng = np.random.default_rng(3)
    rho = 1 / 40
    worst = np.inf
    for _ in range(6):
        e = rng.normal(size=(3, 3))
        e = rho * e / np.linalg.norm(e, axis=1, keepdims=True)
        sc = Scenario(spec, poses_with_errors(spec.formation, e), duration=6.0, step=0.005, output_step=0.005)
        traj = simulate(sc)
        np.testing.assert_allclose(np.linalg.norm(traj.errors[0], axis=1), rho, rtol=1e-9)
        pos = traj.states[:, 1:, :2]
        for i in range(3):
            for j in range(i + 1, 3):
                worst = min(worst, float(np.min(np.linalg.norm(pos[:, i] - pos[:, j], axis=1))))
    assert worst >= bound, (worst, bound)


def test_separation_schedule_switch_and_forgery():
    """The paper's schedule: the 6 m offset jump of the switch is stated; a forged larger separation is rejected."""
    c = certify(paper_spec("kinematic"))
    sep = c.separation
    assert [p["start"] for p in sep["phases"]] == ["0", "70"]
    assert not sep["collision_free"] and sep["collision_free_radius"] == "0" and "6 m" in sep["note"]
    first = sep["first_phase_radius"]
    assert first != "0"
    data = json.loads(json.dumps(c.to_json()))
    assert recheck(Certificate.from_json(data)).ok
    for edit in (lambda d: d["separation"]["phases"][0].__setitem__("min_distance", 0.5),
                 lambda d: d["separation"].__setitem__("first_phase_radius", str(2 * Fraction(first))),
                 lambda d: d["separation"].__setitem__("collision_free", True),
                 lambda d: d["separation"]["phases"][1].__setitem__("ball_radius", "1")):
        bad = copy.deepcopy(data)
        edit(bad)
        assert not recheck(Certificate.from_json(bad)).ok
    # a phase-1-only set-up at the certified first-phase radius is collision-free, just above it is not
    base = {"model": "kinematic", "robots": 5, "gains": {"c1": 2, "c2": 5}, "reference": {"v0": "15", "w0": "3"},
            "formation": {"leaders": [0, 1, 2, 3, 4], "offsets": [[str(v) for v in r] for r in paper_spec().formation.offsets]}}
    at = certify(spec_from_dict({**base, "certify": {"ball_radius": first}}))
    assert at.separation["collision_free"] and at.separation["phases"][0]["min_distance"] > 0
    above = certify(spec_from_dict({**base, "certify": {"ball_radius": str(Fraction(first) * Fraction(5, 4) * Fraction(101, 100))}}))
    assert not above.separation["collision_free"]
