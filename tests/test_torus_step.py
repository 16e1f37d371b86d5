"""Route (e') torus-step: its rigorous pieces against independent computations, the exact checker against
deliberately broken certificates, a simulated counterexample search on V, and the kinematic rate target.
(The dynamic targets: tests/test_torus_step_dynamic.py.)"""
import dataclasses

import flint
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from formation_verify.arith import ball_bounds, parse_q, q_str
from formation_verify.certification.family import family
from formation_verify.certification.routes import REGISTRY, check_lyapunov, torus, torus_step
from formation_verify.claims import REFUTED, VERIFIED
from formation_verify.expr import parse_expression
from test_torus import QP1, QP2, _with_node, certified_and_truth, pinned_proposal

KIN = {"c2": 5}


def transition(fam, terms, s0, s1, phi):
    """Independent: the transition over [s0, s1] on the line phi by scipy DOP853 at tight tolerances."""
    c0, o1, r1, o2, r2 = (float(terms[0]), float(terms[1][0][0]), float(terms[1][0][1]),
                          float(terms[1][1][0]), float(terms[1][1][1]))
    n = fam.size

    def rhs(t, y):
        w = c0 + r1 * np.sin(o1 * t) + r2 * np.sin(phi + o2 * t)
        return ((fam.A0f + w * fam.A1f) @ y.reshape(n, n)).ravel()

    sol = solve_ivp(rhs, (s0, s1), np.eye(n).ravel(), method="DOP853", rtol=1e-13, atol=1e-15)
    return sol.y[:, -1].reshape(n, n)


def test_registered_before_route_e():
    names = [r.name for r in REGISTRY]
    assert names.index("torus-step") < names.index("torus") < names.index("pe-bound")
    assert not torus_step.ROUTE.hull_of_nodes  # P(t) inside a cell is a transported node


def test_ball_arithmetic_contains_the_exact_result():
    """Products and sums of float balls contain the exact rational result (fmpq), on random data."""
    rng = np.random.default_rng(3)
    B = torus_step._Ball
    rounded = 0
    for _ in range(20):
        X, Y = rng.normal(size=(3, 3)) * 10.0 ** rng.integers(-5, 5), rng.normal(size=(3, 3))
        bx, by = B(X, np.zeros_like(X)), B(Y, np.zeros_like(Y))
        for ball, exact in ((bx @ by, flint.fmpq_mat(_q(X)) * flint.fmpq_mat(_q(Y))),
                            (bx + by, flint.fmpq_mat(_q(X)) + flint.fmpq_mat(_q(Y)))):
            for i in range(3):
                for j in range(3):
                    err = abs(exact[i, j] - _q1(ball.mid[i, j]))
                    assert err <= _q1(ball.rad[i, j]), (i, j)
                    rounded += err > 0
    assert rounded > 0  # the data did round: the radii were needed, not vacuous


def _q1(x):
    return flint.fmpq(*float(x).as_integer_ratio())


def _q(M):
    return [[_q1(x) for x in row] for row in M]


@pytest.mark.parametrize("order", [6, 24])
def test_line_transitions_enclose_an_independent_solution(order):
    """The validated Taylor transitions contain scipy's (to its tolerance), at the default order and at a low
    order where the tail bound carries the truncation error: an unsound tail would fail here."""
    fam = family("dynamic", "nominal", {"c3": 17, "c4": 5})
    terms = torus.torus_terms(parse_expression(QP1, key="w0"))
    Ns, lines = 64, 8
    ball = torus_step.line_transitions(fam, terms, Ns, lines, order=order)
    h = 2 * np.pi / Ns
    worst_gap, worst_rad = 0.0, 0.0
    for a in (0, 21, 63):
        for l in (0, 3, 7):
            ref = transition(fam, terms, a * h, (a + 1) * h, l * 2 * np.pi / lines)
            gap = np.abs(ref - ball.mid[a, l]) - ball.rad[a, l]
            worst_gap, worst_rad = max(worst_gap, gap.max()), max(worst_rad, ball.rad[a, l].max())
    assert worst_gap <= 1e-11, worst_gap
    if order == 24:
        assert worst_rad < 1e-9, worst_rad
    else:
        assert worst_rad > 1e-8, worst_rad  # the tail is visible: the truncation is really bounded


def test_interpolation_error_bounds_the_quadratic_interpolant():
    """``e_int`` is above the measured error of the quadratic interpolation in eta of the transitions."""
    fam = family("dynamic", "nominal", {"c3": 12, "c4": 5})
    terms = torus.torus_terms(parse_expression(QP1, key="w0"))
    Ns, Nphi = 16, 12
    h, k = 2 * np.pi / Ns, 2 * np.pi / Nphi
    e_int = float(torus_step.interpolation_error(fam, terms, Ns, Nphi).mid()) * (1 + 1e-9)
    worst = 0.0
    for a, j in ((0, 0), (7, 5), (15, 11)):
        F = {eta: transition(fam, terms, a * h, (a + 1) * h, (j + eta) * k) for eta in (0.0, 0.5, 1.0)}
        Y1 = 2 * F[0.5] - (F[0.0] + F[1.0]) / 2
        for eta in np.linspace(0.05, 0.95, 7):
            quad = (1 - eta) ** 2 * F[0.0] + 2 * eta * (1 - eta) * Y1 + eta ** 2 * F[1.0]
            true = transition(fam, terms, a * h, (a + 1) * h, (j + eta) * k)
            worst = max(worst, np.linalg.norm(true - quad, "fro"))
    assert 0 < worst <= e_int, (worst, e_int)


def test_exact_psd_decision():
    B = torus_step._Ball
    P = np.array([[[2.0, 1.0], [1.0, 2.0]], [[1.0, 2.0], [2.0, 1.0]], [[1e-3, 0.0], [0.0, 1.0]]])
    rad = np.zeros_like(P)
    assert list(torus_step._exact_psd(B(P, rad))) == [True, False, True]
    rad[2] = 2e-3  # the ball around the third reaches indefinite matrices
    assert list(torus_step._exact_psd(B(P, rad))) == [True, False, False]


@pytest.fixture(scope="module")
def small():
    """A cheap certificate (64 x 96, 60 % of the estimate) for the checker tests, kinematic."""
    return pinned_proposal(torus_step, family("kinematic", "nominal", KIN), parse_expression(QP1, key="w0"),
                           TORUS_STEP_GRIDS=((64, 96),), TORUS_STEP_FRACTIONS=(0.6,))


def test_small_certificate_verifies(small):
    chk = check_lyapunov(small)
    assert chk.verdict == VERIFIED, chk.evidence
    assert small.route == "torus-step" and tuple(small.interval) == ("64", "96")


def _scaled_rows(cert, rows, factor):
    nodes = list(cert.nodes)
    for r in rows:
        nodes[r] = tuple(tuple(q_str(parse_q(x) * factor) for x in row) for row in nodes[r])
    return dataclasses.replace(cert, nodes=tuple(nodes))


def test_broken_certificates_rejected(small):
    """Deliberately broken inputs: each must be refuted by the exact check (never an exception)."""
    lam = parse_q(small.rate)
    Nphi = 96
    node_pmin = min(np.linalg.eigvalsh(np.array([[float(parse_q(x)) for x in r] for r in P])).min() for P in small.nodes)
    cases = {
        "rate doubled": dataclasses.replace(small, rate=q_str(2 * lam)),
        "other w0 (larger amplitude)": dataclasses.replace(small, w0="3*sin(t) + 3*sin(sqrt(2)*t)"),
        "other frequency": dataclasses.replace(small, w0="sin(t) + sin(sqrt(3)*t)"),
        "not two frequencies": dataclasses.replace(small, w0="sin(t)"),
        "grid mismatch": dataclasses.replace(small, interval=("63", "96")),
        "grid not integers": dataclasses.replace(small, interval=("64", "x")),
        "node row R halved (jump up)": _scaled_rows(small, range(64 * Nphi, 65 * Nphi), flint.fmpq(1, 2)),
        "one interior row grown (a cell increases V)": _scaled_rows(small, range(20 * Nphi, 21 * Nphi), flint.fmpq(11, 10)),
        "one node perturbed": _with_node(small, 5 * Nphi + 7, 0, 0, -parse_q(small.nodes[5 * Nphi + 7][0][0]) / 2),
        "pmax too small": dataclasses.replace(small, pmax=small.pmin),
        # the nodes' own bound, without the widening to P(t) inside the cells
        "pmin not widened": dataclasses.replace(small, pmin=q_str(flint.fmpq(*float(node_pmin * 0.999).as_integer_ratio()))),
    }
    for what, cert in cases.items():
        chk = check_lyapunov(cert)
        assert chk.verdict == REFUTED, what
    # a subsystem larger than the exact minors handle is refused with a reason, not an exception
    assert torus.open_certificate(small, "torus-step", 4).verdict == REFUTED
    # the core inequalities themselves, with p_min / p_max widened so that the node bounds do not decide:
    wide = dict(pmin=q_str(parse_q(small.pmin) / 100), pmax=q_str(parse_q(small.pmax) * 100))
    mu = torus.lyapunov_estimate(family("kinematic", "nominal", KIN), torus.torus_terms(parse_expression(QP1, key="w0")))
    core = {
        # above the Lyapunov exponent: no P whatever can certify it
        "rate 1.1 x the exponent": (dataclasses.replace(small, rate=q_str(flint.fmpq(*(1.1 * mu).as_integer_ratio())),
                                                        **wide), "Bernstein coefficient"),
        "node row R halved": (dataclasses.replace(_scaled_rows(small, range(64 * Nphi, 65 * Nphi), flint.fmpq(1, 2)),
                                                  **wide), "jump at s = T1"),
        "an interior row grown by 10 %": (dataclasses.replace(
            _scaled_rows(small, range(20 * Nphi, 21 * Nphi), flint.fmpq(11, 10)), **wide), "Bernstein coefficient"),
    }
    for what, (cert, reason) in core.items():
        chk = check_lyapunov(cert)
        assert chk.verdict == REFUTED and reason in chk.evidence, (what, chk.evidence)


def test_no_simulated_trajectory_breaks_the_decay(small):
    """Counterexample search: along simulated trajectories from random phases and states, V at the nodes
    (P interpolated in phi) never decays slower than certified: V(s_(a+1)) <= e^(-2 lam h) V(s_a)."""
    fam = family("kinematic", "nominal", KIN)
    terms = torus.torus_terms(parse_expression(QP1, key="w0"))
    Ns, Nphi = 64, 96
    lam = float(parse_q(small.rate))
    h, k = 2 * np.pi / Ns, 2 * np.pi / Nphi
    nodes = np.array([[[float(parse_q(x)) for x in r] for r in P] for P in small.nodes]).reshape(Ns + 1, Nphi, 2, 2)
    rng = np.random.default_rng(11)
    worst = -np.inf
    for _ in range(12):
        phi = rng.uniform(0, 2 * np.pi)
        j, eta = int(phi // k), (phi % k) / k
        P = (1 - eta) * nodes[:, j] + eta * nodes[:, (j + 1) % Nphi]
        x = rng.normal(size=2)
        for a in range(Ns):
            y = transition(fam, terms, a * h, (a + 1) * h, phi) @ x
            ratio = (y @ P[a + 1] @ y) / (x @ P[a] @ x) * np.exp(2 * lam * h)
            worst = max(worst, ratio)
            x = y / np.linalg.norm(y)
    assert worst <= 1 + 1e-9, worst


@pytest.mark.slow
@pytest.mark.parametrize("text", [QP1, QP2])
def test_torus_step_kinematic_80_percent_never_above(text):
    """Issue 9's target, kinematic: >= 80 % of an independent QR estimate, never above it (margin for its error)."""
    cert, truth = certified_and_truth(torus_step, family("kinematic", "nominal", KIN), parse_expression(text, key="w0"))
    assert 0.8 * truth <= cert.rate_float <= truth * 1.01 + 1e-3, (cert.rate_float, truth)


def test_route_e_is_the_fallback_when_torus_step_withdraws(monkeypatch):
    """With route (e') withdrawing (no fraction to try), the selection falls back to route (e), checked exactly."""
    from formation_verify.certification.subsystem import _select

    monkeypatch.setattr(torus_step, "TORUS_STEP_FRACTIONS", ())
    monkeypatch.setattr(torus, "TORUS_GRIDS", ((128, 32),))
    monkeypatch.setattr(torus, "TORUS_FRACTIONS", (0.3,))
    sel = _select(family("kinematic", "nominal", KIN), parse_expression(QP1, key="w0"))
    assert sel.certificate is not None and sel.certificate.route == "torus", sel.reason
    assert "no preferred route applies" in sel.reason


def test_log_norm_bounds_are_exact_eigenvalue_bounds():
    """The widening of p_min / p_max inside a cell uses rigorous, tight bounds of max eig(+-sym A(w)):
    kinematic sym(A0) = diag(-c2, 0) with a skew A1 gives mu+ = 0 and mu- = c2 (up to the rounding up)."""
    terms = torus.torus_terms(parse_expression(QP1, key="w0"))
    mu_p, mu_m = torus_step._log_norm_bounds(family("kinematic", "nominal", KIN), terms)
    assert 0 <= float(mu_p.mid()) < 1e-6 and 5 <= float(mu_m.mid()) < 5 + 1e-6
    rng = np.random.default_rng(7)
    for _ in range(20):
        X = rng.integers(-20, 20, size=(3, 3))
        S = [[flint.fmpq(int(X[i, j] + X[j, i]), 2) for j in range(3)] for i in range(3)]
        top = np.linalg.eigvalsh(np.array([[float(x) for x in r] for r in S])).max()
        bound = float(ball_bounds(torus_step._eig_max_upper(S))[0])
        assert top <= bound <= top + 1e-6 * (1 + abs(top))
