"""Tests of formation_verify.simulation: formation reached, the two views agree, disturbance, Monte Carlo."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from formation_verify import numeric as N
from formation_verify import scenarios as S
from formation_verify.errors import SpecError
from formation_verify.simulation import (NPZ_LAYOUT, disturbance_samples, formation_times, monte_carlo, save_npz,
                                       save_summary, simulate, summarize)


@pytest.fixture(scope="module")
def kin():
    """The fixed-step DOP853 run (0.05 s, error ~2e-10): the cross-checks below compare it with cvodes at 1e-7."""
    return simulate(S.paper("kinematic").with_options(method="dop853", step=0.05), estimate_error=True)


@pytest.fixture(scope="module")
def kin_default():
    """The paper scenario as users run it: adaptive DOP853 in error coordinates (rtol 1e-8)."""
    return simulate(S.paper("kinematic"), estimate_error=True)


@pytest.fixture(scope="module")
def dyn():
    return simulate(S.paper("dynamic"))


def test_shapes(kin_default, dyn):
    kin = kin_default
    T = 120 / 0.05 + 1
    assert kin.t.shape == (T,) and kin.states.shape == (T, 6, 3) and kin.errors.shape == (T, 5, 3)
    assert kin.commands.shape == kin.velocities.shape == (T, 5, 2)
    assert dyn.states.shape == (T, 6, 5)
    np.testing.assert_allclose(dyn.states[:, 0, 3:], np.tile([15.0, 3.0], (int(T), 1)))
    np.testing.assert_array_equal(dyn.velocities, dyn.states[:, 1:, 3:5])
    np.testing.assert_array_equal(kin.states[0, 1:], np.array(S.PAPER_INITIAL_POSES))  # exactly as given


def test_the_default_is_adaptive_and_its_error_estimate_is_the_error(kin_default, kin):
    """The documented default (issue 10): adaptive in error coordinates; its reported error estimate (a run at
    tolerances / 1000) is the actual difference to the fixed-step run (itself accurate to ~2e-10)."""
    integ = kin_default.integrator
    assert integ["method"] == "dop853-adaptive" and integ["coordinates"] == "errors" and integ["rtol"] == 1e-8
    assert integ["steps"] < 500  # the fixed-step run takes 2400
    actual = float(np.max(np.abs(kin_default.errors - kin.errors)))
    assert 0 < integ["error_estimate_errors"] < 1e-6 and actual <= 1.5 * integ["error_estimate_errors"]
    assert S.paper("kinematic", disturbance=True).method == "dop853"  # samples every 0.01 s: fixed step


@pytest.mark.parametrize("which", ["kin", "dyn"])
def test_paper_setup_reaches_both_formations(which, request):
    traj = request.getfixturevalue(which)
    s = summarize(traj)
    for phase in s["phases"]:
        assert phase["formation_time"] is not None and phase["formation_time"] < 10
    for r in s["robots"]:
        for ss in r["steady_state_error"]:
            assert max(ss.values()) < 1e-6
    assert np.max(np.abs(traj.errors[0])) > 0.5  # it started out of formation


def test_integration_error_is_estimated(kin):
    assert kin.integrator["method"] == "dop853" and kin.integrator["order"] == 8
    assert 0 < kin.integrator["error_estimate_errors"] < 1e-7


def _direct_errors(traj, t0, t1, offsets_phase):
    """Integrate (16) directly (cvodes, tight) from the errors of ``traj`` at t0; compare on [t0, t1]."""
    sc = traj.scenario
    n = sc.n
    f = N.error_function("kinematic")
    c1, c2 = sc.spec.gains.floats("c1"), sc.spec.gains.floats("c2")
    dth = offsets_phase[:, 2]
    E = ca.SX.sym("E", 3 * n)
    e = [E[3 * i:3 * i + 3] for i in range(n)]
    rhs, vL, wL = [], 15.0, 3.0
    for i in range(n):  # chain: v_(i-1) = v_0 + sum_{j<i} c2 e_jx, w likewise (after (16))
        rhs.append(f(e[i], ca.vertcat(vL, wL), ca.vertcat(c1[i], c2[i]), dth[i]))
        vL, wL = vL + c2[i] * e[i][0], wL + c1[i] * e[i][2]
    mask = (traj.t >= t0 - 1e-9) & (traj.t <= t1 + 1e-9)
    grid = traj.t[mask][1:] - t0
    integ = ca.integrator("e", "cvodes", {"x": E, "ode": ca.vertcat(*rhs)}, 0, grid,
                          {"reltol": 1e-12, "abstol": 1e-12})
    e0 = traj.errors[mask][0].ravel()
    got = np.array(integ(x0=e0)["xf"]).T.reshape(-1, n, 3)
    return got, traj.errors[mask][1:]


def test_errors_from_global_states_agree_with_error_dynamics(kin):
    direct, simulated = _direct_errors(kin, 0.0, 5.0, kin.scenario.phases()[0][2])
    np.testing.assert_allclose(simulated, direct, atol=1e-7, rtol=0)


def test_after_the_switch_the_errors_follow_16_with_the_new_offsets(kin):
    phases = kin.scenario.phases()
    direct, simulated = _direct_errors(kin, 70.0, 75.0, phases[1][2])
    np.testing.assert_allclose(simulated, direct, atol=1e-7, rtol=0)
    assert np.max(np.abs(simulated)) > 0.5


def test_cross_check_rejects_a_wrong_schedule(kin):
    """Deliberately broken: errors observed with the triangle offsets after the switch do not solve (16)."""
    sc = kin.scenario
    wrong = kin.with_arrays(errors=simulate(sc.with_options(switches=())).errors)
    direct, simulated = _direct_errors(wrong, 70.0, 75.0, sc.phases()[1][2])
    # the unswitched run is at rest in the triangle, so it cannot match the switched dynamics' transient
    direct_switched, _ = _direct_errors(kin, 70.0, 75.0, sc.phases()[1][2])
    assert np.max(np.abs(simulated - direct_switched)) > 0.1


def test_disturbance_is_seeded_bounded_and_only_where_asked():
    sc = S.paper("kinematic", disturbance=True)
    a, b = disturbance_samples(sc), disturbance_samples(sc)
    np.testing.assert_array_equal(a, b)
    other = disturbance_samples(sc.with_options(disturbance_seed=1))
    assert np.max(np.abs(a - other)) > 0.1
    assert np.max(np.abs(a)) <= 0.5
    assert np.count_nonzero(a[:, [0, 2, 3, 4]]) == 0 and np.count_nonzero(a[:, 1, [0, 1, 2, 4]]) == 0
    assert abs(np.mean(a[:, 1, 3])) < 0.01 and 0.14 < np.std(a[:, 1, 3]) < 0.18
    wide = sc.with_options(disturbances=(S.Disturbance(robot=2, std=2.0),))
    w = disturbance_samples(wide)[:, 1, 3]
    assert np.max(np.abs(w)) == 0.5 and np.mean(np.abs(w) == 0.5) > 0.5  # clipping is active


def test_disturbance_moves_r2_not_r1():
    sc = S.paper("kinematic", disturbance=True).with_options(duration=20.0, switches=())
    d = simulate(sc)
    clean = simulate(sc.with_options(disturbances=()))
    assert np.max(np.abs(d.disturbance)) <= 0.5 and np.count_nonzero(d.disturbance[:, 1, 3]) > 0
    np.testing.assert_allclose(d.errors[:, 0], clean.errors[:, 0], atol=1e-12)
    np.testing.assert_allclose(d.errors[..., 2], clean.errors[..., 2], atol=1e-12)
    late = d.t > 15
    assert 1e-3 < np.max(np.abs(d.errors[late, 1, :2])) < 0.1
    again = simulate(sc)
    np.testing.assert_array_equal(again.errors, d.errors)


def test_monte_carlo_equals_individual_runs():
    sc = S.paper("kinematic").with_options(duration=20.0, switches=())
    mc = monte_carlo(sc, 5, seed=4, record_step=0.5, batch=2, threads=2, progress=False)
    assert mc.errors.shape == (5, 41, 5, 3) and mc.initial_poses.shape == (5, 5, 3)
    assert not np.allclose(mc.initial_poses[0], mc.initial_poses[1])
    for k in (0, 3, 4):
        one = simulate(sc.with_options(initial_poses=tuple(map(tuple, mc.initial_poses[k])), output_step=0.5))
        np.testing.assert_allclose(mc.errors[k], one.errors, atol=1e-10, rtol=0)
        np.testing.assert_allclose(mc.velocities[k], one.velocities, atol=1e-9, rtol=0)
        np.testing.assert_allclose(mc.final_states[k], one.states[-1].ravel(), atol=1e-9, rtol=0)
    other = simulate(sc.with_options(initial_poses=tuple(map(tuple, mc.initial_poses[1])), output_step=0.5))
    assert np.max(np.abs(mc.errors[0] - other.errors)) > 1e-2  # the comparison can fail
    assert np.all(mc.formation_time < 10)


def test_monte_carlo_rejects_bad_arguments():
    with pytest.raises(SpecError):
        monte_carlo(S.paper(), 0)
    with pytest.raises(SpecError, match="record_step"):
        monte_carlo(S.paper(), 2, record_step=0.07)


def test_formation_times_definition():
    t = np.arange(11.0)
    e = np.zeros((11, 2, 3))
    e[:4, 0, 0] = 1.0  # robot 1 in formation from t = 4
    e[10, 1, 1] = 1.0  # robot 2 leaves it at the end: not reached
    ft = formation_times(t, e, 0.0, 10.0, 0.5)
    assert ft[0] == 4.0 and np.isnan(ft[1])
    assert formation_times(t, e, 0.0, 10.0, 0.5, closed=False)[1] == 0.0


@pytest.mark.parametrize("method,order", [("rk4", 4), ("dop853", 8)])
def test_runge_kutta_order(method, order):
    """Convergence order on x'' = -x; a broken tableau (one weight moved) must lose it."""
    t, x, p, d = ca.SX.sym("t"), ca.SX.sym("x", 2), ca.SX.sym("p", 1), ca.SX.sym("d", 1)
    rhs = ca.Function("osc", [t, x, p, d], [ca.vertcat(x[1], -x[0])])

    def error(h, tableau=None):
        step = N.runge_kutta_step(rhs, h, method, tableau=tableau)
        k = int(round(2.0 / h))
        z = np.array(step.fold(k)(ca.DM([0, 1, 0]), 0, 0)).ravel()
        return abs(z[1] - np.cos(2.0))

    h = 0.2 if method == "rk4" else 0.5
    ratio = error(h) / error(h / 2)
    assert 2 ** order * 0.6 < ratio < 2 ** order * 1.6
    A, b, c = N.butcher_tableau(method)
    broken = list(b)
    broken[0] += 1e-3
    broken[-1] -= 1e-3
    assert error(h / 2, (A, broken, c)) / error(h / 4, (A, broken, c)) < 2 ** order / 4


def test_compiled_function_matches_casadi():
    f = N.formation_rhs(range(3), "dynamic", v0=15, w0=3, disturbance=True).expand()
    cf = N.compile_function(f)
    rng = np.random.default_rng(0)
    args = [0.3, rng.normal(size=18), rng.uniform(0.5, 2, 27), rng.normal(size=21)]
    for got, want in zip(cf(*args), f(*args)):
        np.testing.assert_allclose(got, np.array(want), rtol=1e-13, atol=1e-13)


def test_npz_and_summary_files(kin, tmp_path):
    save_npz(kin, tmp_path / "t.npz")
    with np.load(tmp_path / "t.npz") as z:
        assert list(z.files) == list(NPZ_LAYOUT)
        assert z["states"].shape == kin.states.shape and z["errors"].shape == (kin.t.size, 5, 3)
        assert list(z["state_names"]) == ["x", "y", "th"] and str(z["model"]) == "kinematic"
        assert z["disturbance"].shape == (kin.t.size, 5, 5)
    save_summary(summarize(kin), tmp_path / "s.json", tmp_path / "s.csv")
    rows = (tmp_path / "s.csv").read_text().splitlines()
    assert len(rows) == 1 + 5 * 2 and rows[0].startswith("robot,phase,")


def test_simulate_rejects_non_scenario():
    with pytest.raises(SpecError):
        simulate("paper")
