"""Tests of the error-controlled DOP853 (formation_verify.numeric.adaptive): accuracy against a tight
scipy reference, events hit exactly, a broken error estimator is caught (no timing assertions)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from formation_verify.numeric import adaptive as I
from formation_verify import numeric as N
from formation_verify import scenarios as S
from formation_verify.simulation import monte_carlo, simulate
from formation_verify.simulation.run import _parameters, _segments, initial_state as _initial_state
from helpers import needs_compiler


def _rhs_numpy(sc):
    """The toolkit's own closed loop (the CasADi Function, not a second copy), for scipy."""
    f = N.formation_rhs(tuple(sc.spec.formation.leaders), sc.model, v0=15, w0=3).expand()
    return lambda p: (lambda t, x: np.array(f(t, x, p)[0]).ravel())


def _reference(sc, grid):
    rhs = _rhs_numpy(sc)
    params = _parameters(sc)
    z = _initial_state(sc)[1:]
    out = np.empty((z.size, grid.size))
    for k, (start, end, _) in enumerate(sc.phases()):
        last = end >= sc.duration
        mask = (grid >= start - 1e-9) & ((grid <= end + 1e-9) if last else (grid < end - 1e-9))
        sol = solve_ivp(rhs(params[k]), (start, end), z, method="DOP853", rtol=1e-13, atol=1e-13,
                        t_eval=grid[mask], dense_output=True)
        out[:, mask] = sol.y
        z = sol.sol(end)
    return out


@pytest.fixture(scope="module")
def chain20():
    sc = S.chain(20, duration=20.0).with_options(step=0.5, output_step=0.5)
    grid = np.arange(41) * 0.5
    return sc, grid, _reference(sc, grid)


def _states(traj):
    return traj.states[:, :, :3].reshape(len(traj.t), -1).T


@pytest.mark.parametrize("rtol", [1e-6, 1e-9])
def test_adaptive_matches_tight_reference_on_a_chain_of_20(chain20, rtol):
    sc, grid, ref = chain20
    traj = simulate(sc.with_options(rtol=rtol, atol=rtol * 1e-2), estimate_error=True, progress=False)
    err = np.max(np.abs(_states(traj) - ref))
    scale = np.max(np.abs(ref))
    # global error within a modest multiple of the requested local tolerance (relative to the state size)
    assert err < 50 * rtol * scale
    assert traj.integrator["method"] == "dop853-adaptive" and traj.integrator["rtol"] == rtol
    assert traj.integrator["steps"] > 0 and traj.integrator["rhs_evaluations"] >= 12 * traj.integrator["steps"]
    # the reported estimate (difference to a tighter run) is the actual error to within a factor 3
    assert err / 3 < traj.integrator["error_estimate_states"] < 3 * err + 1e-12


def test_tighter_tolerance_is_more_accurate_and_takes_more_steps(chain20):
    sc, grid, ref = chain20
    loose = simulate(sc.with_options(rtol=1e-5, atol=1e-7), progress=False)
    tight = simulate(sc.with_options(rtol=1e-10, atol=1e-12), progress=False)
    e_loose = np.max(np.abs(_states(loose) - ref))
    e_tight = np.max(np.abs(_states(tight) - ref))
    assert e_tight < e_loose / 100
    assert tight.integrator["steps"] > loose.integrator["steps"]


@needs_compiler
def test_broken_error_estimator_is_detected(chain20):
    """Deliberately broken: the error forced to 0, so every step is accepted at the largest step."""
    sc, grid, ref = chain20
    rhs = N.formation_rhs(tuple(sc.spec.formation.leaders), "kinematic", v0=15, w0=3, disturbance=True).expand()
    good = I.compile_adaptive(rhs)
    zero = [0.0] * 13
    broken = I.compile_adaptive(rhs, error_weights=(zero, zero))
    seg_end, seg_p, seg_d, rec, P, D = _segments(sc)
    z0 = _initial_state(sc)
    errs = {}
    for name, kernel in (("good", good), ("broken", broken)):
        X, _, stats = kernel.run(0.0, z0[1:], seg_end, seg_p, seg_d, rec, P, D, rtol=1e-8, atol=1e-10,
                                 h0=sc.step, hmax=sc.step)
        errs[name] = np.max(np.abs(np.column_stack([z0[1:], X]) - ref))
        errs[name + "_steps"] = stats["accepted_steps"]
    assert errs["good"] < 1e-6
    assert errs["broken"] > 1e3 * errs["good"]  # the comparison with the reference catches it
    assert errs["broken_steps"] == len(seg_end)  # one step per segment: no control at all


def test_switches_and_disturbance_samples_are_hit_exactly():
    sc = S.paper("kinematic", disturbance=True).with_options(duration=1.0, switches=(), output_step=0.05,
                                                             step=0.05, disturbance_sample_time=0.01,
                                                             method="dop853-adaptive")
    seg_end, seg_p, seg_d, rec, P, D = _segments(sc)
    np.testing.assert_allclose(seg_end, np.arange(1, 101) * 0.01, atol=1e-12)
    assert list(seg_d[:6]) == [0, 1, 2, 3, 4, 5] and rec.sum() == 20
    paper = S.paper("kinematic").with_options(method="dop853-adaptive", step=0.5, output_step=0.5)
    seg_end, seg_p, _, rec, _, _ = _segments(paper)
    k = int(np.argmin(np.abs(seg_end - 70.0)))
    assert seg_end[k] == 70.0 and seg_p[k] == 0 and seg_p[k + 1] == 1
    # the adaptive run agrees with the fixed-step run (both accurate) across the switch and the noise
    dist = S.paper("kinematic", disturbance=True).with_options(duration=10.0, switches=())
    a = simulate(dist.with_options(method="dop853-adaptive"), progress=False)
    f = simulate(dist, progress=False)
    np.testing.assert_allclose(a.errors, f.errors, atol=1e-8, rtol=0)
    sw = simulate(paper, progress=False)
    fx = simulate(S.paper("kinematic").with_options(step=0.1, output_step=0.5), progress=False)
    np.testing.assert_allclose(sw.errors, fx.errors, atol=1e-6, rtol=0)  # rtol 1e-8 vs h = 0.1 s


def test_dynamic_chain_adaptive_agrees_with_fixed_step():
    sc = S.chain(12, model="dynamic", duration=10.0)
    a = simulate(sc, progress=False)
    f = simulate(sc.with_options(method="dop853", step=0.01), progress=False)
    assert a.integrator["method"] == "dop853-adaptive"
    np.testing.assert_allclose(a.states, f.states, atol=1e-6, rtol=0)


def test_long_chain_uses_the_blocked_fold_and_stays_accurate():
    sc = S.chain(45, duration=5.0).with_options(step=0.5, output_step=0.5)  # > 30 robots: MX step, blocked fold
    grid = np.arange(11) * 0.5
    ref = _reference(sc, grid)
    traj = simulate(sc, progress=False)
    assert np.max(np.abs(_states(traj) - ref)) < 1e-6


def test_adaptive_rejects_bad_tolerances():
    from formation_verify.errors import SpecError
    with pytest.raises(SpecError, match="rtol"):
        S.chain(3).with_options(rtol=-1.0)
    with pytest.raises(SpecError, match="atol"):
        S.chain(3).with_options(atol=math.nan)


# -- dense output -------------------------------------------------------------------------------
def _kernel_run(kernel, sc, **kw):
    seg_end, seg_p, seg_d, rec, P, D = _segments(sc)
    z0 = _initial_state(sc)
    X, h, stats = kernel.run(0.0, z0[1:], seg_end, seg_p, seg_d, rec, P, D, rtol=kw.pop("rtol", 1e-9),
                             atol=kw.pop("atol", 1e-11), h0=sc.step, hmax=sc.step, **kw)
    return np.column_stack([z0[1:], X]), h, stats


def _chain_rhs(sc):
    return N.formation_rhs(tuple(sc.spec.formation.leaders), "kinematic", v0=15, w0=3, disturbance=True).expand()


@needs_compiler
@pytest.mark.parametrize("rtol", [1e-6, 1e-9])
def test_dense_output_matches_tight_reference_at_output_times(chain20, rtol):
    sc, grid, ref = chain20
    traj = simulate(sc.with_options(rtol=rtol, atol=rtol * 1e-2), progress=False)
    # the output times are interpolated, not stepped to: fewer steps than output times once
    # the transient is over, and most outputs come from the interpolant
    assert traj.integrator["interpolated_outputs"] > len(grid) // 2
    err = np.max(np.abs(_states(traj) - ref))
    assert err < 50 * rtol * np.max(np.abs(ref))
    # stepping to every output time instead (dense=False) is not more accurate by much
    kernel = I.compile_adaptive(_chain_rhs(sc))
    X, _, stats = _kernel_run(kernel, sc, rtol=rtol, atol=rtol * 1e-2, dense=False)
    assert stats["interpolated_outputs"] == 0 and stats["accepted_steps"] >= len(grid) - 1
    assert err < 20 * np.max(np.abs(X - ref)) + 10 * rtol


@needs_compiler
def test_broken_interpolant_is_detected(chain20):
    """Deliberately broken: one coefficient of DOP853's interpolant (D[0, 0]) off by 1 %."""
    sc, grid, ref = chain20
    rhs = _chain_rhs(sc)
    AX, CX, DD = N.dop853_dense_coefficients()
    bad = [list(row) for row in DD]
    bad[0][0] *= 1.01
    good = I.compile_adaptive(rhs)
    broken = I.compile_adaptive(rhs, dense_coefficients=(AX, CX, bad))
    Xg, _, sg = _kernel_run(good, sc)
    Xb, _, sb = _kernel_run(broken, sc)
    assert sg["interpolated_outputs"] > 0 and sg["accepted_steps"] == sb["accepted_steps"]
    eg, eb = np.max(np.abs(Xg - ref)), np.max(np.abs(Xb - ref))
    assert eg < 1e-7
    assert eb > 100 * eg  # the comparison with the reference at the output times catches it
    # the interpolant never feeds back into the integration: the state at the end (an event) is unchanged
    np.testing.assert_array_equal(Xg[:, -1], Xb[:, -1])


@needs_compiler
def test_events_end_a_step_exactly():
    """A run across a switch equals, bit for bit, two runs split at the switch: a step ends at the
    event and the integrator restarts there (only plain output times are interpolated)."""
    sc = S.chain(12, duration=10.0).with_options(step=0.5, output_step=0.5)
    off = np.asarray(sc.spec.formation.offsets_float, float) * 1.5
    sc = sc.with_options(switches=(S.Switch(time=4.0, offsets=tuple(map(tuple, off))),))
    kernel = I.closed_loop_kernel(tuple(sc.spec.formation.leaders), sc.model, "15", "3", sc.method)
    seg_end, seg_p, seg_d, rec, P, D = _segments(sc)
    z0 = _initial_state(sc)
    kw = dict(rtol=1e-8, atol=1e-10, hmax=sc.step)
    X, _, stats = kernel.run(0.0, z0[1:], seg_end, seg_p, seg_d, rec, P, D, h0=sc.step, **kw)
    k = int(np.flatnonzero(seg_end == 4.0)[0])
    assert seg_p[k] == 0 and seg_p[k + 1] == 1
    X1, h1, _ = kernel.run(0.0, z0[1:], seg_end[:k + 1], seg_p[:k + 1], seg_d[:k + 1], rec[:k + 1], P, D,
                           h0=sc.step, **kw)
    X2, _, _ = kernel.run(4.0, X1[:, -1], seg_end[k + 1:], seg_p[k + 1:], seg_d[k + 1:], rec[k + 1:], P, D,
                          h0=h1, **kw)
    np.testing.assert_array_equal(X, np.column_stack([X1, X2]))
    assert stats["interpolated_outputs"] > 0
    # and the result is right across the switch (a step across it would be far off)
    grid = np.arange(21) * 0.5
    ref = _reference(sc, grid)
    assert np.max(np.abs(np.column_stack([z0[1:], X]) - ref)) < 1e-6


def test_disturbance_samples_are_events_not_interpolated():
    sc = S.paper("kinematic", disturbance=True).with_options(duration=1.0, switches=(), output_step=0.05,
                                                             step=0.05, disturbance_sample_time=0.01,
                                                             method="dop853-adaptive")
    traj = simulate(sc, progress=False)
    # every output time is also a disturbance sample time, hence an event: stepped to, never interpolated
    assert traj.integrator["interpolated_outputs"] == 0
    assert traj.integrator["steps"] >= 100


# -- Monte Carlo with the adaptive integrator ----------------------------------------------------
def test_monte_carlo_of_an_adaptive_scenario_runs_the_adaptive_integrator():
    sc = S.chain(6, duration=6.0).with_options(step=0.5, output_step=0.5, rtol=1e-9, atol=1e-11)
    assert sc.method == "dop853-adaptive"
    mc = monte_carlo(sc, 3, seed=1, threads=2, progress=False)
    assert mc.errors.shape == (3, 13, 6, 3)
    for k in range(3):
        one = simulate(sc.with_options(initial_poses=tuple(map(tuple, mc.initial_poses[k]))), progress=False)
        np.testing.assert_allclose(mc.errors[k], one.errors, rtol=0, atol=1e-13)
        np.testing.assert_allclose(mc.final_states[k], one.states[-1, :, :3].ravel(), rtol=0, atol=1e-13)
    # accurate (not a fixed step of the largest step 0.5 s, which would be far off on the transient)
    grid = np.arange(13) * 0.5
    ref = _reference(sc.with_options(initial_poses=tuple(map(tuple, mc.initial_poses[0]))), grid)
    one = simulate(sc.with_options(initial_poses=tuple(map(tuple, mc.initial_poses[0]))), progress=False)
    assert np.max(np.abs(_states(one) - ref)) < 1e-7
    fixed = monte_carlo(sc.with_options(method="dop853"), 1, seed=1, progress=False)  # h = 0.5 s, no control
    assert np.max(np.abs(fixed.errors[0] - mc.errors[0])) > 1e3 * np.max(np.abs(mc.errors[0] - one.errors))
