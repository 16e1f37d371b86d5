"""Actuator limits (issue 13 item 3): the largest ball on which the commands (15)/(26) stay within the limits.

Falsification beside the bound: trajectories simulated from the certified ball (random directions on
its boundary and the axis-aligned extremes) never command more than the limits.  The commands are
typed here from the paper, independently of the derivation: (15) v_i = v_(i-1) + c2 e_ix,
w_i = w_(i-1) + c1 e_ith; (26) u1 = m (v'_(i-1) + c3 e_x - c4 e_v), u2 = j (w'_(i-1) + c5 e_th - c6 e_w).
"""
from __future__ import annotations

import copy
import json
from fractions import Fraction

import numpy as np
import pytest

from formation_verify.certification import Certificate, certify, recheck
from formation_verify.certification.falsify import simulate_errors
from formation_verify.cli import main
from formation_verify.spec import spec_from_dict

SETUPS = {
    "kinematic": ({"c1": 2, "c2": 5}, {"v_max": 20, "w_max": 6}),
    "dynamic": ({"c3": 12, "c4": 5, "c5": 10, "c6": 10}, {"u1_max": 100, "u2_max": 100}),
}


def _spec(model, robots=3, ball="1/1000", limits=None):
    gains, lim = SETUPS[model]
    return spec_from_dict({"model": model, "robots": robots, "gains": gains, "reference": {"v0": "15", "w0": "3"},
                           "limits": lim if limits is None else limits, "certify": {"ball_radius": ball}})


@pytest.fixture(scope="module", params=["kinematic", "dynamic"])
def limited(request):
    spec = _spec(request.param)
    cert = certify(spec)
    assert cert.certified, cert.reason
    return spec, cert, json.loads(json.dumps(cert.to_json()))


def paper_commands(model, gains, E, w0=3.0, v0=15.0):
    """Commands along a simulated error trajectory E[k, i, :] of a chain, typed from (15)/(26)."""
    n = E.shape[1]
    if model == "kinematic":
        v = v0 + np.cumsum(gains["c2"] * E[:, :, 0], axis=1)
        w = w0 + np.cumsum(gains["c1"] * E[:, :, 2], axis=1)
        return {"v_max": v, "w_max": w}
    ex, eth, ev, ew = E[:, :, 0], E[:, :, 2], E[:, :, 3], E[:, :, 4]
    u1 = np.cumsum(gains["c3"] * ex - gains["c4"] * ev, axis=1)   # m = 1, v0' = 0
    u2 = np.cumsum(gains["c5"] * eth - gains["c6"] * ew, axis=1)  # j = 1, w0' = 0
    assert u1.shape[1] == n
    return {"u1_max": u1, "u2_max": u2}


def test_largest_ball_reported_and_checked(limited):
    spec, cert, data = limited
    lim = data["limits"]
    rho = Fraction(lim["largest_ball"])
    assert rho >= Fraction(1, 1000) and lim["holds_on_certified_ball"] is True
    assert data["hypotheses"][-1]["name"] == "actuator limits"
    for key, per in lim["bounds"].items():
        assert all(b <= SETUPS[spec.model][1][key] for b in per.values())
    assert lim["search"]["violations"] == 0
    assert recheck(Certificate.from_json(data)).ok
    print(f"{spec.model}: largest certified ball {float(rho):.4g}; command bounds {lim['bounds']}; "
          f"search worst ratio {lim['search']['worst_ratio']}")


def test_no_simulated_trajectory_from_the_certified_ball_violates_the_limits(limited):
    spec, cert, data = limited
    model = spec.model
    gains, lim = SETUPS[model]
    rho = float(Fraction(data["limits"]["largest_ball"]))
    n, k = spec.robots, (3 if model == "kinematic" else 5)
    rng = np.random.default_rng(1)
    starts = [rng.normal(size=(n, k)) for _ in range(12)]
    for comp in range(k):  # axis-aligned extremes, both signs
        for sign in (1, -1):
            e = np.zeros((n, k))
            e[:, comp] = sign
            starts.append(e)
    worst = 0.0
    for e0 in starts:
        e0 = e0 * rho / np.linalg.norm(e0, axis=1, keepdims=True)
        _, E = simulate_errors(spec, e0, 4.0, dt=0.01)
        for key, u in paper_commands(model, gains, E).items():
            ratio = float(np.max(np.abs(u))) / lim[key]
            worst = max(worst, ratio)
            assert ratio <= 1.0, (key, ratio)
    print(f"{model}: worst simulated command / limit from the certified ball: {worst:.4f}")


def test_forged_limits_rejected(limited):
    spec, cert, data = limited

    def forged(fn):
        bad = copy.deepcopy(data)
        fn(bad["limits"])
        return recheck(Certificate.from_json(bad)).ok

    assert forged(lambda d: None)
    assert forged(lambda d: d["search"].__setitem__("violations", 3))  # informational (a simulation)
    assert not forged(lambda d: d.__setitem__("largest_ball", str(Fraction(d["largest_ball"]) * 2)))
    key = next(iter(d for d in data["limits"]["bounds"]))
    assert not forged(lambda d: d["bounds"][key].__setitem__("1", d["bounds"][key]["1"] / 2))
    first = next(iter(data["limits"]["limits"]))
    assert not forged(lambda d: d["limits"].__setitem__(first, "1/100"))  # a tighter limit than certified
    assert not forged(lambda d: d.__setitem__("holds_on_certified_ball", False))


def test_ball_larger_than_the_largest_is_not_certified():
    spec = _spec("kinematic", ball="1")
    cert = certify(spec)
    assert not cert.certified and "actuator limits" in cert.reason and "certified only on the ball" in cert.reason


def test_limit_below_the_reference_has_no_ball():
    cert = certify(_spec("kinematic", limits={"v_max": 10, "w_max": 6}))
    assert not cert.certified and "no ball" in cert.reason


@pytest.mark.parametrize("limits", ['v_max = -1', 'u1_max = 5', 'v_max = "abc"', 'v_max = true'])
def test_bad_limits_are_exit_2_before_any_work(tmp_path, capsys, limits):
    cfg = tmp_path / "c.toml"
    cfg.write_text('model = "kinematic"\nrobots = 2\n[gains]\nc1 = 2\nc2 = 5\n[limits]\n' + limits + "\n")
    assert main(["certify", str(cfg), "--json", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err
    assert "limits" in err and err.count("\n") == 1
    assert not (tmp_path / "x.json").exists()


def test_limits_hold_on_ball_agrees_with_the_largest_ball_and_rejects_broken_limits(limited):
    """The one-envelope test tune asks first: true on rho*, false past it, false for limits far below the bounds."""
    from formation_verify.certification.limits import limits_hold_on_ball

    spec, cert, data = limited
    rho_star = Fraction(data["limits"]["largest_ball"])
    lim = dict(SETUPS[spec.model][1])
    args = (spec, cert.lyapunov, cert.per_robot, cert.composition)
    assert limits_hold_on_ball(*args, str(rho_star), lim)
    assert not limits_hold_on_ball(*args, str(rho_star * 4), lim)  # the bisection's bracket is much finer than 4x
    broken = {k: Fraction(1, 10**12) for k in lim}  # far below the commands' bounds on that ball
    assert not limits_hold_on_ball(*args, str(rho_star), broken)
