"""python-control interop (formation_verify.interop.control): the derived systems, held against the
certificate and the falsification simulation; skipped when the optional `control` extra is absent."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

control = pytest.importorskip("control", minversion="0.10",
                              reason="python-control is an optional extra: pip install 'formation-verify[control]'")

from formation_verify.certification.falsify import simulate_errors  # noqa: E402
from formation_verify.certification.family import family  # noqa: E402
from formation_verify.certification.pipeline import certify  # noqa: E402
from formation_verify.errors import SpecError  # noqa: E402
from formation_verify.interop.control import error_system, nominal_state_space  # noqa: E402
from formation_verify.spec import Reference, Spec, paper_spec  # noqa: E402

MODELS = ("kinematic", "dynamic")


@pytest.mark.parametrize("model", MODELS)
def test_state_space_is_the_derived_family(model):
    spec = paper_spec(model)
    lin = nominal_state_space(spec, robot=2)
    fam = family(model, "nominal", {g: spec.gains.of(g, 2) for g in spec.gains.values})
    np.testing.assert_allclose(lin.A, fam.numeric(3.0), rtol=0, atol=0)
    np.testing.assert_array_equal(lin.C, np.eye(fam.size))
    expected = {"kinematic": ["e_x", "e_y"], "dynamic": ["e_x", "e_v", "e_y"]}[model]
    assert lin.state_labels == expected and lin.output_labels == expected and lin.ninputs == 1
    # B: a velocity disturbance on the follower at e_th = 0 pushes e_x by -1 (e = R(th_F)(p_L - p_F - d))
    assert lin.B[0, 0] == -1.0 and not lin.B[1:].any()
    poles = np.sort_complex(control.poles(lin))
    np.testing.assert_allclose(poles, np.sort_complex(np.linalg.eigvals(fam.numeric(3.0))), atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("model", MODELS)
def test_poles_match_the_certified_nominal_rate(model):
    spec = paper_spec(model)
    cert = certify(spec, necessity=False)
    assert cert.certified, cert.reason
    for i in range(1, spec.robots + 1):
        rate = -max(control.poles(nominal_state_space(spec, robot=i)).real)
        env = cert.per_robot[i - 1]
        assert env.robot == i
        # the certificate backs off from the true rate, never above it, and by at most 1%
        assert env.nominal_rate <= rate <= env.nominal_rate * 1.01, (i, env.nominal_rate, rate)
    assert cert.nominal_rate <= -max(control.poles(nominal_state_space(spec, robot=1)).real) <= cert.nominal_rate * 1.01


def _tv_spec(model: str) -> Spec:
    base = paper_spec(model)
    return Spec(model, base.robots, Reference("15 + sin(t)", "3 + cos(2*t)/2"), base.gains, base.formation)


@pytest.mark.parametrize("model", MODELS)
def test_nonlinear_system_matches_simulate_errors(model):
    spec = _tv_spec(model)
    ns = 3 if model == "kinematic" else 5
    rng = np.random.default_rng(7)
    e0 = 0.3 * rng.standard_normal((spec.robots, ns))
    times, errs = simulate_errors(spec, e0, 4.0, dt=0.02)
    for robot in (1, 3):
        sys = error_system(spec, robot=robot)
        assert sys.nstates == robot * ns and sys.noutputs == ns
        x0 = e0[:robot].ravel()  # the chain R0 -> R1 -> ... -> R_robot
        resp = control.input_output_response(sys, times, np.zeros_like(times), X0=x0,
                                             solve_ivp_kwargs={"rtol": 1e-10, "atol": 1e-12})
        assert np.isfinite(resp.outputs).all()
        gap = np.abs(resp.outputs.T - errs[:, robot - 1, :]).max()
        assert gap < 1e-6, (robot, gap)
        assert np.abs(errs[:, robot - 1, :]).max() > 0.1  # a real transient was compared, not zeros


def test_disturbance_input_matches_simulate_errors():
    spec = paper_spec("kinematic")
    e0 = np.zeros((spec.robots, 3))
    times, errs = simulate_errors(spec, e0, 2.0, dt=0.02, disturbance=lambda t: np.array([0.5, 0, 0, 0, 0]))
    resp = control.input_output_response(error_system(spec, robot=1), times, np.full_like(times, 0.5), X0=np.zeros(3),
                                         solve_ivp_kwargs={"rtol": 1e-10, "atol": 1e-12})
    assert np.abs(errs[:, 0, :]).max() > 0.05
    assert np.abs(resp.outputs.T - errs[:, 0, :]).max() < 1e-6


def test_bad_input_is_a_keyed_spec_error():
    tv = _tv_spec("kinematic")
    with pytest.raises(SpecError, match=r"^reference\.w0: ") as err:
        nominal_state_space(tv)
    assert err.value.key == "reference.w0" and "\n" not in str(err.value)
    # an explicit constant w0 linearizes the time-varying spec at that value
    np.testing.assert_allclose(nominal_state_space(tv, w0="7/2").A[0, 1], 3.5)
    for bad in (0, 6, -1, 1.5, True, "1"):
        with pytest.raises(SpecError, match=r"^robot: expected an integer in 1\.\.5"):
            nominal_state_space(tv, robot=bad, w0=3)
        with pytest.raises(SpecError, match=r"^robot: "):
            error_system(tv, robot=bad)
    with pytest.raises(SpecError, match=r"^w0: "):
        nominal_state_space(tv, w0="nan")
    with pytest.raises(SpecError, match=r"^model: "):
        nominal_state_space("no-such-model")
    with pytest.raises(SpecError, match=r"^spec: "):
        error_system("kinematic")


def test_readme_example_runs():
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    start = readme.index("## python-control interop")
    body = readme[start:readme.index("\n## ", start + 3)]
    (code,) = re.findall(r"```python\n(.*?)```", body, flags=re.S)
    ns: dict = {}
    exec(compile(code, "README.md (python-control interop)", "exec"), ns)
    np.testing.assert_allclose(sorted(control.poles(ns["lin"]).real), [-2.5, -2.5])
    assert abs(ns["resp"].outputs[:, -1]).max() < 1e-3 * abs(ns["resp"].outputs[:, 0]).max()
