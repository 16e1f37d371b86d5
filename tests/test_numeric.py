"""Tests of formation_verify.numeric: translation, per-robot Functions, the two views of the loop.

References are built here from the sympy derivation (formation_verify.symbolic)
independently of the numeric package's own composition, and evaluated with mpmath at 30
digits, so the comparison measures only the translation and the argument order.
"""
from __future__ import annotations

import dataclasses
import math

import casadi as ca
import mpmath
import numpy as np
import pytest
import sympy as sp

from formation_verify import numeric as N
from formation_verify.errors import SpecError
from formation_verify.models import KinematicUnicycle, register_model, unregister_model
from formation_verify.scenarios import Scenario
from formation_verify.simulation import simulate
from formation_verify.spec import Formation, spec_from_dict
from formation_verify.symbolic import pair
from formation_verify.models import DYNAMIC, unicycle
from formation_verify.symbolic.symbols import PAIR as P, t as T

RTOL = 1e-12
DPS = 30  # digits of the mpmath reference evaluations

xL, yL, thL, xF, yF, thF = sp.symbols("xL yL thL xF yF thF", real=True)


def _error_subs(dynamic: bool) -> dict:
    """Errors (13) rotated by (2), and for the dynamic model (24), in global quantities."""
    e = pair.frame_rotation(thF) * sp.Matrix([xL - xF - P.dx, yL - yF - P.dy, thL - thF - P.dth])
    out = {P.e_x: e[0], P.e_y: e[1], P.e_th: e[2]}
    if dynamic:
        out.update({P.e_v: P.v - P.vL, P.e_w: P.w - P.wL})
    return out


def _reference(args, exprs):
    """mpmath evaluation (30 digits) of sympy expressions; returns f(numbers) -> float array."""
    f = sp.lambdify(args, exprs, modules="mpmath")

    def evaluate(values):
        with mpmath.workdps(DPS):
            return np.array([float(v) for v in f(*[mpmath.mpf(float(x)) for x in values])])
    return evaluate


def _inputs_kinematic():
    return [xL, yL, thL, P.vL, P.wL, xF, yF, thF, P.dx, P.dy, P.dth, P.c1, P.c2]


def _inputs_dynamic():
    return [xL, yL, thL, P.vL, P.wL, P.vL_dot, P.wL_dot, xF, yF, thF, P.v, P.w, P.dx, P.dy, P.dth,
            P.c3, P.c4, P.c5, P.c6, P.m, P.j]


def kinematic_reference():
    ctl, err = pair.controller("kinematic"), _error_subs(False)
    return _reference(_inputs_kinematic(), [ctl[P.v].subs(err), ctl[P.w].subs(err)])


def dynamic_reference():
    ctl, err = pair.controller("dynamic"), _error_subs(True)
    return _reference(_inputs_dynamic(), [ctl[P.u1].subs(err), ctl[P.u2].subs(err)])


def _random_rows(n_inputs: int, positive: slice, seed: int, count: int = 50) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rows = rng.uniform(-3, 3, size=(count, n_inputs))
    rows[:, positive] = rng.uniform(0.2, 5, size=(count, positive.stop - positive.start))
    return rows


def _call_flat(f: ca.Function, row) -> np.ndarray:
    args, k = [], 0
    for i in range(f.n_in()):
        n = f.numel_in(i)
        args.append(row[k:k + n])
        k += n
    assert k == len(row)
    return np.array(f(*args)).ravel()


def max_rel_err(f: ca.Function, ref, rows) -> float:
    worst = 0.0
    for row in rows:
        got, want = _call_flat(f, row), ref(row)
        worst = max(worst, float(np.max(np.abs(got - want) / np.maximum(np.abs(want), 1e-300))))
    return worst


# -- translator ------------------------------------------------------------------------
X, Y = sp.symbols("X Y", real=True)
SX_X, SX_Y = ca.SX.sym("X"), ca.SX.sym("Y")
CASES = [
    sp.sin(X) + sp.cos(Y) * sp.tan(X), sp.exp(X) * sp.log(Y), sp.sqrt(Y) + Y ** sp.Rational(1, 3),
    Y ** sp.Rational(-1, 2) - X ** -3 + X ** 4, sp.Abs(X) + sp.tanh(X) + sp.sinh(Y) - sp.cosh(X),
    sp.atan(X) + sp.asin(X / 4) + sp.acos(X / 5), sp.Min(X, Y, 1) + sp.Max(X, Y, -1),
    sp.sign(X) + sp.floor(X * Y), sp.pi * X + sp.E * Y + sp.Rational(1, 3), -X / 7 + sp.Float("0.1") * Y,
]


@pytest.mark.parametrize("expr", CASES, ids=str)
def test_translation_matches_sympy(expr):
    f = ca.Function("f", [SX_X, SX_Y], [N.to_casadi(expr, {X: SX_X, Y: SX_Y})])
    ref = _reference([X, Y], [expr])
    for x, y in [(0.7, 1.9), (-1.3, 0.4), (2.5, 3.25)]:
        np.testing.assert_allclose(float(f(x, y)), ref([x, y])[0], rtol=RTOL)


def test_rational_is_correctly_rounded_and_numbers_are_floats():
    assert N.to_casadi(sp.Rational(1, 3), {}) == 1 / 3
    assert N.to_casadi(sp.Rational(2, 10**30), {}) == 2e-30
    assert N.to_casadi(sp.pi, {}) == math.pi and N.to_casadi(sp.E, {}) == math.e


def test_matrix_translation_keeps_shape():
    m = N.to_casadi(sp.Matrix([[X, 2 * Y], [1, X * Y]]), {X: SX_X, Y: SX_Y})
    assert m.shape == (2, 2)


@pytest.mark.parametrize("expr", [
    sp.sec(X), sp.atan2(X, Y), sp.Function("f")(X), X ** Y, X ** sp.Float(0.5), sp.I * X,
    sp.oo + X, sp.Heaviside(X), sp.Piecewise((X, X > 0), (0, True)), sp.Symbol("Z"),
], ids=str)
def test_unsupported_input_raises(expr):
    with pytest.raises(N.TranslationError):
        N.to_casadi(expr, {X: SX_X, Y: SX_Y})


# -- per-robot Functions against the sympy derivation ----------------------------------
def test_kinematic_controller_agrees_with_sympy():
    f = N.controller_function("kinematic")
    assert f.name_in() == ["leader_pose", "leader_vel", "pose", "offset", "gains"]
    assert f.name_out() == ["vw"]
    rows = _random_rows(13, slice(11, 13), seed=1)
    assert max_rel_err(f, kinematic_reference(), rows) <= RTOL


def test_dynamic_controller_agrees_with_sympy():
    f = N.controller_function("dynamic")
    assert f.name_in() == ["leader_pose", "leader_vel", "leader_acc", "pose", "vel", "offset", "gains", "inertia"]
    rows = _random_rows(21, slice(15, 21), seed=2)
    assert max_rel_err(f, dynamic_reference(), rows) <= RTOL


def test_swapped_mapping_is_detected():
    """A translation with two inputs swapped must fail the same comparison that passes above."""
    ctl, err = pair.controller("kinematic"), _error_subs(False)
    exprs = sp.Matrix([ctl[P.v].subs(err), ctl[P.w].subs(err)])
    syms = _inputs_kinematic()
    arg = ca.SX.sym("a", len(syms))
    good = {s: arg[k] for k, s in enumerate(syms)}
    bad = dict(good)
    bad[xF], bad[yF] = good[yF], good[xF]
    rows = _random_rows(13, slice(11, 13), seed=3)
    ref = kinematic_reference()
    f_good = ca.Function("good", [arg], [N.to_casadi(exprs, good)])
    f_bad = ca.Function("bad", [arg], [N.to_casadi(exprs, bad)])
    assert max_rel_err(f_good, ref, rows) <= RTOL
    assert max_rel_err(f_bad, ref, rows) > 1e-3
    # and the published Function called with leader velocities swapped
    swapped = rows.copy()
    swapped[:, [3, 4]] = swapped[:, [4, 3]]
    worst = max(np.max(np.abs(_call_flat(N.controller_function("kinematic"), s) - ref(r)))
                for s, r in zip(swapped, rows))
    assert worst > 1e-3


def test_plants_agree_with_models():
    R = unicycle("R")
    names = {R.x: xF, R.y: yF, R.th: thF, R.v: P.v, R.w: P.w}
    rules = DYNAMIC.plant_rules(R)  # (22)
    coords = [R.x, R.y, R.th, R.v, R.w]
    rhs = [rules[sp.Derivative(c, T)].xreplace(names) for c in coords]
    kin = _reference([xF, yF, thF, P.v, P.w], rhs[:3])
    dyn = _reference([xF, yF, thF, P.v, P.w, P.u1, P.u2, P.m, P.j], rhs)
    assert max_rel_err(N.plant_function("kinematic"), kin, _random_rows(5, slice(3, 3), 4)) <= RTOL
    assert max_rel_err(N.plant_function("dynamic"), dyn, _random_rows(9, slice(7, 9), 5)) <= RTOL


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_error_dynamics_agree_with_derivation(model):
    ed = pair.closed_loop(model)
    gains = [P.c1, P.c2] if model == "kinematic" else [P.c3, P.c4, P.c5, P.c6]
    args = list(ed.state) + [P.vL, P.wL] + gains + [P.dth]
    ref = _reference(args, [ed.rhs[s] for s in ed.state])
    f = N.error_function("kinematic") if model == "kinematic" else N.error_function("dynamic")
    k = len(ed.state) + 2
    rows = _random_rows(len(args), slice(k, k + len(gains)), seed=6)
    assert max_rel_err(f, ref, rows) <= RTOL


def test_pair_error_agrees_with_definition():
    e = pair.frame_rotation(thF) * sp.Matrix([xL - xF - P.dx, yL - yF - P.dy, thL - thF - P.dth])
    ref = _reference([xL, yL, thL, xF, yF, thF, P.dx, P.dy, P.dth], list(e))
    assert max_rel_err(N.pair_error_function(), ref, _random_rows(9, slice(0, 0), 7)) <= RTOL


# -- global view against error view ----------------------------------------------------
INITIAL = [(0, -1, math.pi / 7), (-0.5, 2, math.pi / 5), (-1, -0.5, math.pi / 4), (-1, 1, math.pi / 8),
           (1, 0.5, math.pi / 6)]
TRIANGLE = [(0, 0), (math.sqrt(3) / 2, 0.5), (0, -1), (math.sqrt(3) / 2, -0.5), (0, 2)]
C3 = (12, 17, 17, 17, 17)
TGRID = np.linspace(0.25, 5, 20)
OPTS = {"reltol": 1e-12, "abstol": 1e-12}


def _path(leaders, i):
    out = []
    while i != 0:
        out.append(i)
        i = leaders[i - 1]
    return out


def _error_view(leaders, model, v0, w0, params, e0, drop=()):
    """Direct integration of (16)/(27); leader velocities from the sums printed after (16)/(27)."""
    n = len(leaders)
    ns = 3 if model == "kinematic" else 5
    f = N.error_function("kinematic") if model == "kinematic" else N.error_function("dynamic")
    t, E = ca.SX.sym("t"), ca.SX.sym("E", n * ns)
    e = [None] + [E[(i - 1) * ns: i * ns] for i in range(1, n + 1)]
    v0e, w0e = N.to_casadi(v0, {T: t}), N.to_casadi(w0, {T: t})
    rhs = []
    for i in range(1, n + 1):
        up = [j for j in _path(leaders, leaders[i - 1]) if j not in drop]  # R0 .. leader of i
        if model == "kinematic":  # v_i = v_0 + sum c2j e_jx, w_i = w_0 + sum c1j e_jth
            vL = v0e + sum(params[j - 1][4] * e[j][0] for j in up)
            wL = w0e + sum(params[j - 1][3] * e[j][2] for j in up)
            rhs.append(f(e[i], ca.vertcat(vL, wL), ca.vertcat(*params[i - 1][3:5]), params[i - 1][2]))
        else:  # v_i = v_0 + sum e_jv, w_i = w_0 + sum e_jw
            vL = v0e + sum(e[j][3] for j in up)
            wL = w0e + sum(e[j][4] for j in up)
            rhs.append(f(e[i], ca.vertcat(vL, wL), ca.vertcat(*params[i - 1][3:7]), params[i - 1][2]))
    integ = ca.integrator("errors", "cvodes", {"t": t, "x": E, "ode": ca.vertcat(*rhs)}, 0, TGRID, OPTS)
    return np.array(integ(x0=e0)["xf"])


def _global_view(leaders, model, v0, w0, params, x0):
    F = N.formation_rhs(leaders, model, v0=v0, w0=w0)
    t, x = ca.MX.sym("t"), ca.MX.sym("x", F.numel_in(1))
    p = np.concatenate([np.asarray(r, float) for r in params])
    ode = F(t, x, p)[0]
    integ = ca.integrator("global", "cvodes", {"t": t, "x": x, "ode": ode}, 0, TGRID, {**OPTS, "expand": True})
    return np.array(integ(x0=x0)["xf"])


def _errors_from_globals(leaders, model, X, params, times, v0, w0):
    """Errors (13)/(2) (and (24)) of every robot, computed from global states X[:, k] at times[k]."""
    ns, pe = (3 if model == "kinematic" else 5), N.pair_error_function()
    ref = sp.lambdify(T, [v0, w0])
    out = []
    for t, col in zip(times, X.T):
        state = [col[0:3]] + [col[3 + i * ns: 3 + (i + 1) * ns] for i in range(len(leaders))]
        row = []
        for i, l in enumerate(leaders, start=1):
            row += list(np.array(pe(state[l][0:3], state[i][0:3], params[i - 1][0:3])).ravel())
            if model == "dynamic":
                lead_vel = ref(t) if l == 0 else state[l][3:5]
                row += [state[i][3] - lead_vel[0], state[i][4] - lead_vel[1]]
        out.append(row)
    return np.array(out, dtype=float).T


def _setup(leaders, model, dth, v0, w0):
    params, x0 = [], [0.0, 0.0, 0.0]
    for i in range(len(leaders)):
        off = (*TRIANGLE[i], dth if i else 0.0)
        gains = (2.0, 5.0) if model == "kinematic" else (C3[i], 5.0, 10.0, 10.0, 1.0, 1.0)
        params.append((*off, *gains))
        x0 += list(INITIAL[i]) + ([] if model == "kinematic" else [0.0, 0.0])
    x0 = np.array(x0)
    e0 = _errors_from_globals(leaders, model, x0[:, None], params, [0.0], v0, w0)[:, 0]
    return params, x0, e0


CASES_XCHECK = [
    ("kinematic", (0, 1, 2, 3, 4), 0.0, sp.Integer(15)),
    ("kinematic", (0, 1, 1, 2, 3), 0.3, 15 + 2 * sp.sin(T)),
    ("dynamic", (0, 1, 2, 3, 4), 0.0, sp.Integer(15)),
    ("dynamic", (0, 1, 1, 3, 2), 0.3, 15 + 2 * sp.sin(T)),
]


@pytest.mark.parametrize("model,leaders,dth,v0", CASES_XCHECK)
def test_global_and_error_views_agree(model, leaders, dth, v0):
    """Paper set-up (Section 4): the errors of the global simulation solve (16) / (27)."""
    w0 = sp.Integer(3)
    params, x0, e0 = _setup(leaders, model, dth, v0, w0)
    X = _global_view(leaders, model, v0, w0, params, x0)
    E_global = _errors_from_globals(leaders, model, X, params, TGRID, v0, w0)
    E_direct = _error_view(leaders, model, v0, w0, params, e0)
    np.testing.assert_allclose(E_global, E_direct, atol=1e-6, rtol=0)
    assert np.max(np.abs(E_direct)) > 0.1  # the check compares non-trivial transients


def test_cross_check_detects_a_wrong_sum():
    """The comparison above fails if the leader velocities skip a term of the sums after (16)."""
    leaders, model, v0, w0 = (0, 1, 2, 3, 4), "kinematic", sp.Integer(15), sp.Integer(3)
    params, x0, e0 = _setup(leaders, model, 0.0, v0, w0)
    X = _global_view(leaders, model, v0, w0, params, x0)
    E_global = _errors_from_globals(leaders, model, X, params, TGRID, v0, w0)
    E_wrong = _error_view(leaders, model, v0, w0, params, e0, drop=(1,))  # sums without robot 1's terms
    assert np.max(np.abs(E_global - E_wrong)) > 1e-3


def test_formation_rhs_validates_input():
    with pytest.raises(SpecError):
        N.formation_rhs([0, 3, 2], "kinematic", v0=15, w0=3)  # cycle 2 <-> 3
    with pytest.raises(SpecError):
        N.formation_rhs([0, 1], "hybrid", v0=15, w0=3)
    with pytest.raises(SpecError):
        N.formation_rhs([0, 1], "kinematic", v0=sp.Symbol("s") * T, w0=3)


def test_formation_rhs_accepts_callable_reference():
    F = N.formation_rhs([0, 1], "dynamic", v0=lambda t: 15 + ca.sin(t), w0=3)
    G = N.formation_rhs([0, 1], "dynamic", v0=15 + sp.sin(T), w0=sp.Integer(3))
    x = np.arange(13) / 7.0
    p = np.tile([0.1, 0.2, 0.0, 12, 5, 10, 10, 1.5, 0.7], 2)
    np.testing.assert_allclose(np.array(F(0.4, x, p)[0]), np.array(G(0.4, x, p)[0]), rtol=1e-14)


# -- a third model, declared from inside the test suite ----------------------------------
def _toy_controller():
    """A different, still valid kinematic controller: w_i = w_(i-1) + c1 sin(e_th), v_i = v_(i-1) + c2 e_x."""
    return {P.w: P.wL + P.c1 * sp.sin(P.e_th), P.v: P.vL + P.c2 * P.e_x}


@dataclasses.dataclass(frozen=True, repr=False, eq=False)
class _SineHeading(KinematicUnicycle):
    """The kinematic unicycle (1) under :func:`_toy_controller` (test only)."""

    def controller(self):
        return _toy_controller()


TOY = _SineHeading(name="toy_sine", title="kinematic unicycle, saturated heading law (test only)",
                   gains=("c1", "c2"), inputs=(P.v, P.w), x1=(P.e_x, P.e_y), x2=(P.e_th,),
                   equations={"plant": "(1)", "controller": "(toy)", "closed_loop": "(toy-cl)", "recursion": "(toy)"})


@pytest.fixture
def toy_model():
    """A model no library file knows, registered for one test."""
    register_model(TOY)
    yield TOY
    unregister_model(TOY.name)


def test_a_declared_toy_model_runs_through_the_numeric_layer_and_simulate(toy_model):
    """Controller, closed loop, composition and simulate of a model declared only here: the
    global simulation's errors solve the toy's derived closed loop, and differ from (16)'s."""
    f = N.controller_function("toy_sine")
    ctl, err = _toy_controller(), _error_subs(False)
    ref = _reference(_inputs_kinematic(), [ctl[P.v].subs(err), ctl[P.w].subs(err)])
    assert max_rel_err(f, ref, _random_rows(13, slice(11, 13), seed=11)) <= RTOL
    leaders, v0, w0 = (0, 1, 1), sp.Integer(15), sp.Integer(3)
    params, x0, _ = _setup(leaders, "kinematic", 0.2, v0, w0)
    X = _global_view(leaders, "toy_sine", v0, w0, params, x0)
    E_global = _errors_from_globals(leaders, "kinematic", X, params, TGRID, v0, w0)
    # error view: the toy's derived closed loop, leader velocities by the toy's controller (its recursion)
    fe = N.error_function("toy_sine")
    t, E = ca.SX.sym("t"), ca.SX.sym("E", 3 * len(leaders))
    e = [None] + [E[3 * k: 3 * k + 3] for k in range(len(leaders))]
    vel = {0: (N.to_casadi(v0, {T: t}), N.to_casadi(w0, {T: t}))}
    rhs = {}
    for i in Formation(leaders, ((0, 0, 0),) * len(leaders)).order:
        vL, wL = vel[leaders[i - 1]]
        c1, c2 = params[i - 1][3:5]
        rhs[i] = fe(e[i], ca.vertcat(vL, wL), ca.vertcat(c1, c2), params[i - 1][2])
        m = {P.e_x: e[i][0], P.e_y: e[i][1], P.e_th: e[i][2], P.vL: vL, P.wL: wL, P.c1: c1, P.c2: c2}
        vel[i] = (N.to_casadi(ctl[P.v], m), N.to_casadi(ctl[P.w], m))
    ode = ca.vertcat(*[rhs[i] for i in sorted(rhs)])
    e0 = _errors_from_globals(leaders, "kinematic", x0[:, None], params, [0.0], v0, w0)[:, 0]
    integ = ca.integrator("toy", "cvodes", {"t": t, "x": E, "ode": ode}, 0, TGRID, OPTS)
    E_direct = np.array(integ(x0=e0)["xf"])
    np.testing.assert_allclose(E_global, E_direct, atol=1e-6, rtol=0)
    X16 = _global_view(leaders, "kinematic", v0, w0, params, x0)
    assert np.max(np.abs(_errors_from_globals(leaders, "kinematic", X16, params, TGRID, v0, w0) - E_global)) > 1e-3
    # and simulate(): the same run through a Scenario of the toy model
    spec = spec_from_dict({"model": "toy_sine", "robots": 3, "gains": {"c1": 2, "c2": 5},
                           "reference": {"v0": "15", "w0": "3"},
                           "formation": {"leaders": list(leaders), "offsets": [list(p[:3]) for p in params]}})
    sc = Scenario(spec, [tuple(x0[3 + 3 * k: 6 + 3 * k]) for k in range(3)], duration=5.0, step=0.01,
                  output_step=0.25, name="toy")
    traj = simulate(sc, progress=False)
    np.testing.assert_allclose(traj.errors[1:].reshape(len(TGRID), -1).T, E_direct, atol=1e-6, rtol=0)


def test_unknown_model_is_rejected_by_name():
    with pytest.raises(SpecError) as err:
        N.controller_function("car")
    assert err.value.key == "model"


def test_formation_levels_group_robots_by_depth():
    """Formation.levels (the traversal formation_rhs composes along): depths, and leaders first."""
    leaders = (0, 0, 2, 1, 3, 3)
    f = Formation(leaders, ((0, 0, 0),) * len(leaders))
    assert [set(level) for level in f.levels] == [{1, 2}, {3, 4}, {5, 6}]
    for k, level in enumerate(f.levels, start=1):
        assert all(f.depth(i) == k for i in level) and list(level) == sorted(level)
    assert sorted(i for level in f.levels for i in level) == list(range(1, 7))
