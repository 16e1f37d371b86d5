"""Error-coordinate integration, compact trajectories, the memory check and the no-compiler fallback
(issues 10 and 14).  No timing assertions: accuracy, agreement and refusals only."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import sympy as sp

from formation_verify import scenarios as S
from formation_verify.cli import main
from formation_verify.errors import SpecError
from formation_verify.numeric import adaptive, build
from formation_verify.numeric import error_coordinates as EC
from formation_verify.numeric.compose import formation_rhs, parameter_names
from formation_verify.numeric.functions import errors_in_globals
from formation_verify.numeric.model_view import numeric_model
from formation_verify.numeric import reconstruct
from formation_verify.simulation import QuantityNotStored, memory_estimate, simulate
from formation_verify.simulation import run as R

ROOT = Path(__file__).resolve().parents[1]
MODELS = ("kinematic", "dynamic")


# -- the error-coordinate closed loop, from the derivation --------------------------------------
@pytest.mark.parametrize("model", MODELS)
def test_inverse_error_map_substitutes_back_to_the_errors(model):
    m = numeric_model(model)
    inv = EC.inverse_error_map(m)
    defs = errors_in_globals(m)
    for e in m.error_state:
        assert sp.simplify(defs[e].xreplace(inv) - e) == 0


def test_a_broken_inverse_is_caught_by_the_substitution():
    """Deliberately broken: the heading of the inverse off by a sign of e_th; the residual is not zero."""
    m = numeric_model("kinematic")
    inv = dict(EC.inverse_error_map(m))
    th = [s for s in inv if str(s).startswith("th")][0]
    e_th = m.error_state[2]
    inv[th] = inv[th] + 2 * e_th
    assert sp.simplify(errors_in_globals(m)[e_th].xreplace(inv) - e_th) != 0


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("leaders", [(0, 1, 1, 2, 0, 3), tuple(range(23))])
def test_error_rhs_is_the_time_derivative_of_the_errors_along_the_global_loop(model, leaders):
    """d/dt errors(x) = J(x) xdot with xdot the global closed loop (1)+(15)/(22)+(26): the error-coordinate
    right-hand side and the reconstruction agree with the global model (a tree by levels, a folded chain)."""
    m = numeric_model(model)
    n, ns, npar = len(leaders), len(m.plant_state), len(parameter_names(m))
    rng = np.random.default_rng(3)
    x = rng.normal(size=3 + ns * n)
    p = rng.uniform(0.5, 2.0, size=npar * n)
    to_e = EC.errors_from_formation(leaders, m)
    e = np.array(to_e(x, [15, 3], p)).ravel()
    back = np.array(EC.formation_from_errors(leaders, m)(x[:3], [15, 3], e, p)).ravel()
    np.testing.assert_allclose(back, x, rtol=0, atol=1e-12)
    xs = ca.MX.sym("x", x.size)
    J = ca.Function("J", [xs], [ca.jacobian(to_e(xs, ca.DM([15, 3]), p), xs)])
    xdot = np.array(formation_rhs(leaders, m, v0=15, w0=3)(0.0, x, p)[0]).ravel()
    edot = np.array(EC.formation_error_rhs(leaders, m, v0=15, w0=3)(0.0, e, p, ca.DM(0, 1))).ravel()
    np.testing.assert_allclose(edot, np.array(J(x)) @ xdot, rtol=0, atol=1e-11)
    # the wide reconstruction (several times per call, data as the integrators' records) is the same map
    W = 3
    E = np.column_stack([e, 0.5 * e, -e])
    R0 = np.column_stack([x[:3]] * W)
    V = np.column_stack([[15, 3]] * W)
    X = np.array(EC.formation_from_errors_wide(tuple(leaders), m, W)(R0, V, E, p))
    for c in range(W):
        one = np.array(EC.formation_from_errors(leaders, m)(R0[:, c], V[:, c], E[:, c], p)).ravel()
        np.testing.assert_allclose(X[:, c], one[3:], rtol=0, atol=1e-13)


@pytest.mark.parametrize("vector_math", [True, False])
@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("leaders", [(0, 1, 1, 2, 0, 3), tuple(range(23))])
def test_compiled_reconstruction_equals_the_casadi_composition(model, leaders, vector_math, monkeypatch, tmp_path):
    """The C loop around the generated link (numeric/reconstruct.py) gives the CasADi composition of the link
    (a tree by levels, a folded chain), in place into rows of a wider Fortran array, with a last block of
    fewer than ``width`` times: to rounding (the heading's cos and sin are the vectorized ones of libmvec where
    it exists, within a few ulp of libm's)."""
    if build.find_compiler() is None:
        pytest.skip("no C compiler ($CC, gcc or cc on PATH)")
    if not vector_math:  # a library that does not exist: the build falls back to the scalar cos and sin
        monkeypatch.setenv("FORMATION_VERIFY_CACHE", str(tmp_path / "cache"))
        monkeypatch.setattr(reconstruct, "SIMD_TRIG_LIBRARIES", ("-lformation_verify_no_such_library",))
    m = numeric_model(model)
    n, ne, ns = len(leaders), EC.error_state_size(m), len(m.plant_state)
    npar = len(parameter_names(m))
    W, T = 4, 11
    rng = np.random.default_rng(5)
    R0 = np.asfortranarray(rng.normal(size=(3, T)))
    V = np.asfortranarray(rng.normal(size=(2, T)))
    E = np.asfortranarray(rng.normal(size=(ne * n, T)))
    p = rng.uniform(0.5, 2.0, size=npar * n)
    wide = build.compile_function(EC.formation_from_errors_wide(tuple(leaders), m, W), flags=build.default_flags())
    cols = [np.minimum(np.arange(a, a + W), T - 1) for a in range(0, T, W)]
    expect = np.column_stack([wide(R0[:, c], V[:, c], E[:, c], p)[0] for c in cols])[:, :T]
    Z = np.full((2 + ns * n, T), np.nan, order="F")
    kernel = reconstruct.compile_reconstruction(tuple(leaders), m, W)
    if not vector_math and shutil.which("ldd"):
        assert "mvec" not in subprocess.run(["ldd", str(kernel.library)], capture_output=True, text=True).stdout
    kernel(R0, V, E, p, Z[2:])
    np.testing.assert_allclose(Z[2:], expect, rtol=0, atol=1e-13)
    assert np.all(np.isnan(Z[:2]))  # nothing written outside its rows


def test_error_coordinates_agree_with_global_coordinates_across_a_switch():
    """The paper scenario (triangle -> line at 70 s) on the adaptive path in error coordinates (restarted at
    the switch from the reconstructed global state) against the fixed-step global run (step 0.05 s)."""
    fixed = simulate(S.paper("kinematic"), progress=False)
    sc = S.paper("kinematic").with_options(method="dop853-adaptive", step=None)
    assert sc.integration_coordinates == "errors"
    traj = simulate(sc, progress=False)
    assert traj.integrator["coordinates"] == "errors"
    assert np.max(np.abs(traj.states - fixed.states)) < 1e-6
    assert np.max(np.abs(traj.errors - fixed.errors)) < 1e-6
    assert np.max(np.abs(traj.velocities - fixed.velocities)) < 1e-5
    # the same tolerances in global coordinates are less accurate (the turning poses limit them): within 1e-5
    glob = simulate(sc.with_options(coordinates="global"), progress=False)
    assert np.max(np.abs(glob.errors - traj.errors)) < 1e-5


def test_dynamic_tree_in_error_coordinates_agrees_with_global():
    spec = S.paper("dynamic").spec
    sc = S.Scenario(spec, S.PAPER_INITIAL_POSES, duration=20.0, method="dop853-adaptive", rtol=1e-10, atol=1e-12)
    a = simulate(sc, progress=False)
    b = simulate(sc.with_options(coordinates="global"), progress=False)
    assert a.integrator["coordinates"] == "errors" and b.integrator["coordinates"] == "global"
    assert np.max(np.abs(a.states - b.states)) < 1e-7


def test_reconstruction_in_threads_and_in_blocks_gives_the_same_numbers(monkeypatch):
    """The global poses of an error-coordinate run: a small run in one thread (one compiled call per phase), and
    the same run forced through the threaded path (a few chunks of whole blocks of 32 times per thread, 2
    threads) are bit-identical (the same compiled block; only the batching differs), across the paper's switch
    and with a phase that is not a whole number of blocks."""
    sc = S.paper("kinematic").with_options(duration=30.0, switches=(S.Switch(26.0, S.paper().switches[0].offsets),))
    small = simulate(sc, progress=False)
    monkeypatch.setattr(R, "RECONSTRUCT_THREADED_MIN_POSES", 0)
    threaded = simulate(sc, progress=False)
    np.testing.assert_array_equal(small.states, threaded.states)
    np.testing.assert_array_equal(small.states[0, 1:], np.array(S.PAPER_INITIAL_POSES))
    assert np.max(np.abs(small.states[-1] - small.states[0])) > 1.0  # the robots moved: the test can fail


def test_largest_step_does_not_depend_on_the_output_step():
    sc = S.chain(12, duration=30.0)
    fine = simulate(sc, progress=False)
    coarse = simulate(sc.with_options(output_step=0.5), progress=False)
    assert fine.integrator["max_step_taken"] > 20 * sc.output_step  # dense output: steps run across outputs
    # the outputs are interpolated, never stepped to: the same steps, the same states at the common times
    assert fine.integrator["steps"] == coarse.integrator["steps"]
    np.testing.assert_allclose(fine.states[::10], coarse.states, rtol=0, atol=1e-12)


def test_coordinates_are_validated():
    sc = S.chain(3, duration=5.0)
    with pytest.raises(SpecError, match="^simulation.coordinates: expected one of"):
        sc.with_options(coordinates="polar")
    with pytest.raises(SpecError, match="need method"):
        S.paper("kinematic").with_options(method="dop853", step=0.05, coordinates="errors")
    with pytest.raises(SpecError, match="disturbances"):
        S.with_paper_disturbance(sc).with_options(coordinates="errors")
    assert S.with_paper_disturbance(sc).integration_coordinates == "global"


# -- compact trajectories and the memory check --------------------------------------------------
def test_only_requested_quantities_are_stored_in_the_requested_dtype():
    sc = S.chain(8, duration=5.0)
    full = simulate(sc, progress=False)
    small = simulate(sc, progress=False, quantities=("errors", "states"), dtype="float32")
    assert small.stored == ("states", "errors")
    assert small.errors.dtype == np.float32 and small.states.dtype == np.float32
    np.testing.assert_allclose(small.states, full.states, rtol=1e-6, atol=1e-5)
    with pytest.raises(QuantityNotStored, match="does not store 'commands'"):
        small.commands
    assert memory_estimate(sc, ("errors", "states"), "float32") < memory_estimate(sc)
    with pytest.raises(SpecError, match="^quantities: unknown 'speed'"):
        simulate(sc, quantities=("speed",))
    with pytest.raises(SpecError, match="^dtype:"):
        simulate(sc, dtype="float16")


def test_a_run_over_the_memory_budget_is_refused_before_it_starts(monkeypatch):
    sc = S.chain(8, duration=5.0)
    need = memory_estimate(sc)
    calls = []
    monkeypatch.setattr(R, "run_error_coordinates", lambda *a, **k: calls.append(a))
    with pytest.raises(SpecError, match=r"^memory: the run would need about .* GiB .* budget of .* GiB"):
        simulate(sc, memory_budget=need / 2)
    monkeypatch.setattr(R, "available_memory", lambda: need // 2)
    with pytest.raises(SpecError, match="memory available now"):
        simulate(sc)
    assert not calls  # refused before any integration


def test_cli_refuses_a_too_large_simulation_with_exit_2(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "--robots", "10000", "--duration", "120", "--out", str(out), "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert "memory: the run would need about" in err and "GiB" in err and "4.00 GiB" in err
    assert len(err.strip().splitlines()) == 1 and not out.exists()
    assert main(["simulate", "--duration", "1", "--memory-budget", "1e-6", "--out", str(out)]) == 2
    assert "budget of 0.00 GiB" in capsys.readouterr().err


def test_cli_float32_and_quantities(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "--robots", "7", "--duration", "3", "--out", str(out), "--no-plots", "--float32",
                 "--quantities", "states,errors", "--no-compress"]) == 0
    with np.load(out / "trajectory.npz") as z:
        assert "commands" not in z.files and z["states"].dtype == np.float32 and z["errors"].shape[1:] == (7, 3)
    assert main(["simulate", "--robots", "7", "--duration", "3", "--out", str(out), "--force",
                 "--quantities", "states"]) == 2
    assert "must include errors" in capsys.readouterr().err


# -- no C compiler ------------------------------------------------------------------------------
_CACHES = (R.fixed_step_kernel, R._observer, R._error_kernels, R._reconstructor, R._compiled_reconstructor,
           adaptive._closed_loop_kernel)


@pytest.fixture
def no_compiler(monkeypatch, tmp_path):
    """This process without a C compiler and with an empty compiled-code cache (every in-memory cache cleared)."""
    def clear():
        for f in _CACHES:
            f.cache_clear()
        build._COMPILED.clear()
        adaptive._LOADED.clear()
    clear()
    monkeypatch.setenv("FORMATION_VERIFY_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(build, "find_compiler", lambda: None)
    monkeypatch.setattr(build, "_NOTED", [])
    yield
    clear()


def test_without_a_compiler_simulation_falls_back_with_a_note(no_compiler, capsys):
    fixed = S.paper("kinematic").with_options(duration=4.0, switches=())
    chain = S.chain(12, duration=6.0)
    a = simulate(fixed, progress=False)
    b = simulate(chain, progress=False)
    assert capsys.readouterr().err.count("no C compiler found") == 1  # one note per process
    kernels = R._error_kernels(tuple(chain.spec.formation.leaders), numeric_model("kinematic"), "15", "3",
                               "dop853-adaptive")
    assert all(isinstance(k, adaptive.ScipyKernel) for k in kernels)
    assert isinstance(R._reconstructor(tuple(chain.spec.formation.leaders), numeric_model("kinematic"), 32),
                      build.EvaluatedFunction)
    assert np.all(np.isfinite(a.states)) and np.all(np.isfinite(b.states))
    # scipy does not count rejections: the record says so instead of stating a number
    assert "rejected_steps" not in b.integrator and b.integrator["rejected_steps_counted"] is False
    assert b.integrator["steps"] > 0
    assert np.max(np.abs(b.errors[-1])) < 1e-3  # and the chain converged


def test_fallback_results_agree_with_the_compiled_ones(tmp_path, monkeypatch):
    """The CasADi-evaluated fixed-step run equals the compiled one to rounding; scipy's DOP853 on the CasADi
    right-hand side agrees with the C driver to the tolerances."""
    if build.find_compiler() is None:
        pytest.skip("no C compiler ($CC, gcc or cc on PATH): nothing compiled to compare with")
    fixed = S.paper("kinematic").with_options(duration=4.0, switches=())
    chain = S.chain(12, duration=6.0)
    compiled = simulate(fixed, progress=False), simulate(chain, progress=False)
    for f in _CACHES:
        f.cache_clear()
    build._COMPILED.clear()
    monkeypatch.setenv("FORMATION_VERIFY_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(build, "find_compiler", lambda: None)
    try:
        evaluated = simulate(fixed, progress=False), simulate(chain, progress=False)
    finally:
        for f in _CACHES:
            f.cache_clear()
        build._COMPILED.clear()
    np.testing.assert_allclose(evaluated[0].states, compiled[0].states, rtol=0, atol=1e-11)
    np.testing.assert_allclose(evaluated[1].states, compiled[1].states, rtol=0, atol=1e-6)


def _path_without_compiler(tmp_path: Path) -> dict:
    """An environment whose PATH has only this Python (no gcc, no cc) and no CC; an empty cache."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for name in ("python", "python3"):
        (bin_dir / name).symlink_to(sys.executable)
    env = {k: v for k, v in os.environ.items() if k != "CC"}
    env.update(PATH=str(bin_dir), FORMATION_VERIFY_CACHE=str(tmp_path / "cache"), PYTHONPATH=str(ROOT))
    return env


def test_simulate_and_codegen_run_without_a_compiler_on_path(tmp_path):
    env = _path_without_compiler(tmp_path)
    py = str(tmp_path / "bin" / "python")
    proc = subprocess.run([py, "-m", "formation_verify", "simulate", "--duration", "2", "--no-plots",
                           "--no-progress", "--out", str(tmp_path / "paper")], env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "note: no C compiler found" in proc.stderr and "Traceback" not in proc.stderr
    assert (tmp_path / "paper" / "trajectory.npz").is_file()
    proc = subprocess.run([py, "-m", "formation_verify", "simulate", "--robots", "12", "--duration", "2",
                           "--no-progress", "--out", str(tmp_path / "chain")], env={**env, "CC": "/nonexistent/cc"},
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.count("note: no C compiler found") == 1
    proc = subprocess.run([py, "-m", "formation_verify", "codegen", "--out", str(tmp_path / "c")], env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "c" / "fv.c").is_file() and (tmp_path / "c" / "fv.h").is_file()
