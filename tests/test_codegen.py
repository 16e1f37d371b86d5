"""Tests of formation_verify.codegen: the C export compiles strictly and computes the derivation.

The generated C is compiled with ``gcc -std=c99 -Wall -Wextra -Werror -pedantic``, run
through a small driver on random inputs, and compared with mpmath evaluations of
the sympy derivation (controllers (15), (26); RK4 steps of (1)+(15), (22)+(26)).
"""
from __future__ import annotations

import ctypes
import math
import shutil
import subprocess

import mpmath
import numpy as np
import pytest
import sympy as sp

from formation_verify import codegen, scenarios
from formation_verify import simulate as fv_simulate
from formation_verify.errors import SpecError
from formation_verify.numeric import build as build_mod
from formation_verify.symbolic import pair
from formation_verify.models import DYNAMIC, unicycle
from formation_verify.symbolic.symbols import PAIR as P, t as T

RTOL = 1e-12
DOCUMENTED = ("fv_kinematic_controller", "fv_dynamic_controller", "fv_kinematic_step", "fv_dynamic_step")
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]
DPS = 30  # digits of the mpmath reference evaluations

xL, yL, thL, xF, yF, thF = sp.symbols("xL yL thL xF yF thF", real=True)

DRIVER = r"""
#include <stdio.h>
#include <string.h>
#include "fv.h"

int main(void) {
  char name[16];
  double a[32], out[8];
  int k, n, m, rc;
  while (scanf("%15s", name) == 1) {
    if (!strcmp(name, "kc")) { n = 13; m = 2; }
    else if (!strcmp(name, "dc")) { n = 21; m = 2; }
    else if (!strcmp(name, "ks")) { n = 14; m = 3; }
    else if (!strcmp(name, "ds")) { n = 22; m = 5; }
    else return 3;
    for (k = 0; k < n; ++k) if (scanf("%lf", &a[k]) != 1) return 2;
    if (!strcmp(name, "kc")) rc = fv_kinematic_controller(a, a + 3, a + 5, a + 8, a + 11, out);
    else if (!strcmp(name, "dc")) rc = fv_dynamic_controller(a, a + 3, a + 5, a + 7, a + 10, a + 12, a + 15, a + 19, out);
    else if (!strcmp(name, "ks")) rc = fv_kinematic_step(a, a + 3, a + 5, a + 8, a + 11, a + 13, out);
    else rc = fv_dynamic_step(a, a + 5, a + 7, a + 12, a + 15, a + 19, a + 21, out);
    if (rc != 0) return 4;
    for (k = 0; k < m; ++k) printf("%.17g%c", out[k], k + 1 < m ? ' ' : '\n');
  }
  return 0;
}
"""


# -- sympy references ----------------------------------------------------------------
def _errors(dynamic: bool) -> dict:
    e = pair.frame_rotation(thF) * sp.Matrix([xL - xF - P.dx, yL - yF - P.dy, thL - thF - P.dth])
    out = {P.e_x: e[0], P.e_y: e[1], P.e_th: e[2]}
    if dynamic:
        out.update({P.e_v: P.v - P.vL, P.e_w: P.w - P.wL})  # (24)
    return out


def _mp(args, exprs):
    f = sp.lambdify(args, exprs, modules="mpmath")
    return lambda values: [mpmath.mpf(v) for v in f(*values)]


def _as_mp(row):
    return [mpmath.mpf(float(x)) for x in row]


def _high_precision(f):
    """Evaluate ``f`` with DPS digits; return floats."""
    def wrapped(row):
        with mpmath.workdps(DPS):
            return [float(v) for v in f(row)]
    return wrapped


KC_ARGS = [xL, yL, thL, P.vL, P.wL, xF, yF, thF, P.dx, P.dy, P.dth, P.c1, P.c2]
DC_ARGS = [xL, yL, thL, P.vL, P.wL, P.vL_dot, P.wL_dot, xF, yF, thF, P.v, P.w, P.dx, P.dy, P.dth,
           P.c3, P.c4, P.c5, P.c6, P.m, P.j]


def kc_reference():
    ctl, err = pair.controller("kinematic"), _errors(False)
    f = _mp(KC_ARGS, [ctl[P.v].subs(err), ctl[P.w].subs(err)])
    return _high_precision(lambda row: f(_as_mp(row)))


def dc_reference():
    ctl, err = pair.controller("dynamic"), _errors(True)
    f = _mp(DC_ARGS, [ctl[P.u1].subs(err), ctl[P.u2].subs(err)])
    return _high_precision(lambda row: f(_as_mp(row)))


def _rk4(f, z, h):
    k1 = f(z)
    k2 = f([a + h / 2 * b for a, b in zip(z, k1)])
    k3 = f([a + h / 2 * b for a, b in zip(z, k2)])
    k4 = f([a + h * b for a, b in zip(z, k3)])
    return [a + h / 6 * (b + 2 * c + 2 * d + e) for a, b, c, d, e in zip(z, k1, k2, k3, k4)]


def ks_reference():
    """RK4 of leader (1) with held (v_L, w_L) and follower (1) under (15)."""
    L, F = unicycle("L"), unicycle("F")
    ctl, err = pair.controller("kinematic"), _errors(False)
    names = {L.x: xL, L.y: yL, L.th: thL, L.v: P.vL, L.w: P.wL, F.x: xF, F.y: yF, F.th: thF,
             F.v: ctl[P.v].subs(err), F.w: ctl[P.w].subs(err)}
    rules = {**L.kinematics(), **F.kinematics()}
    rhs = [rules[sp.Derivative(c, T)].xreplace(names) for c in (L.x, L.y, L.th, F.x, F.y, F.th)]
    f = _mp([xL, yL, thL, xF, yF, thF, P.vL, P.wL, P.dx, P.dy, P.dth, P.c1, P.c2], rhs)

    def step(row):
        a = _as_mp(row)
        z, par, h = a[0:3] + a[5:8], a[3:5] + a[8:13], a[13]
        return _rk4(lambda zz: f(zz + par), z, h)[3:6]
    return _high_precision(step)


def ds_reference():
    """RK4 of leader (1) with held accelerations and follower (22) under (26)."""
    L, F = unicycle("L"), unicycle("F")
    ctl, err = pair.controller("dynamic"), _errors(True)
    rules = {**L.kinematics(), **{k: v.subs({P.u1: ctl[P.u1].subs(err), P.u2: ctl[P.u2].subs(err)})
                                   for k, v in DYNAMIC.plant_rules(F).items()}}
    rules[sp.Derivative(L.v, T)], rules[sp.Derivative(L.w, T)] = P.vL_dot, P.wL_dot
    names = {L.x: xL, L.y: yL, L.th: thL, L.v: P.vL, L.w: P.wL, F.x: xF, F.y: yF, F.th: thF, F.v: P.v, F.w: P.w}
    coords = (L.x, L.y, L.th, L.v, L.w, F.x, F.y, F.th, F.v, F.w)
    rhs = [rules[sp.Derivative(c, T)].xreplace(names) for c in coords]
    state = [xL, yL, thL, P.vL, P.wL, xF, yF, thF, P.v, P.w]
    f = _mp(state + [P.vL_dot, P.wL_dot, P.dx, P.dy, P.dth, P.c3, P.c4, P.c5, P.c6, P.m, P.j], rhs)

    def step(row):
        a = _as_mp(row)
        z, par, h = a[0:5] + a[7:12], a[5:7] + a[12:21], a[21]
        return _rk4(lambda zz: f(zz + par), z, h)[5:10]
    return _high_precision(step)


def _rows(n, positive, seed, count=50, h_last=False):
    rng = np.random.default_rng(seed)
    rows = rng.uniform(-3, 3, size=(count, n))
    rows[:, positive] = rng.uniform(0.2, 5, size=(count, positive.stop - positive.start))
    if h_last:
        rows[:, -1] = rng.uniform(0.001, 0.1, size=count)
    return rows


CASES = {
    "kc": (lambda: _rows(13, slice(11, 13), 11), kc_reference),
    "dc": (lambda: _rows(21, slice(15, 21), 12), dc_reference),
    "ks": (lambda: _rows(14, slice(11, 13), 13, h_last=True), ks_reference),
    "ds": (lambda: _rows(22, slice(15, 21), 14, h_last=True), ds_reference),
}


# -- build -----------------------------------------------------------------------------
def _gcc():
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc is not installed")
    return gcc


def _compile(gcc, src_dir, sources, exe):
    objs = []
    for src in sources:
        obj = exe.parent / (src.stem + ".o")
        subprocess.run([gcc, *CFLAGS, "-I", str(src_dir), "-c", str(src), "-o", str(obj)],
                       check=True, capture_output=True, text=True)
        objs.append(obj)
    subprocess.run([gcc, *map(str, objs), "-o", str(exe), "-lm"], check=True, capture_output=True, text=True)
    return exe


@pytest.fixture(scope="module")
def build(tmp_path_factory):
    gcc = _gcc()
    out = tmp_path_factory.mktemp("export")
    files = codegen.export_c(out / "c")
    src = out / "c"
    (out / "driver.c").write_text(DRIVER)
    bin_dir = out / "bin"
    bin_dir.mkdir()
    lib = [src / "fv_casadi.c", src / "fv.c"]
    try:
        driver = _compile(gcc, src, lib + [out / "driver.c"], bin_dir / "driver")
        main = _compile(gcc, src, lib + [src / "main.c"], bin_dir / "main")
    except subprocess.CalledProcessError as exc:  # show the compiler's complaint
        pytest.fail(f"compilation failed: {exc.cmd}\n{exc.stderr}")
    return {"files": files, "driver": driver, "main": main, "src": src}


def _example_output(exe):
    res = subprocess.run([str(exe)], capture_output=True, text=True, check=True)
    return dict(line.split(" = ") for line in res.stdout.strip().splitlines())


def _run_driver(driver, name, rows):
    text = "".join(name + " " + " ".join(repr(float(x)) for x in row) + "\n" for row in rows)
    res = subprocess.run([str(driver)], input=text, capture_output=True, text=True, check=True)
    return np.array([[float(x) for x in line.split()] for line in res.stdout.splitlines()])


def _max_rel(got, want):
    want = np.array([[float(x) for x in w] for w in want])
    return float(np.max(np.abs(got - want) / np.maximum(np.abs(want), 1e-300)))


# -- tests -----------------------------------------------------------------------------
def test_export_writes_the_documented_files(build):
    names = sorted(p.name for p in build["files"])
    assert names == ["CMakeLists.txt", "fv.c", "fv.h", "fv_casadi.c", "fv_casadi.h", "main.c"]
    header = (build["src"] / "fv.h").read_text()
    assert header.startswith("/*") and "eq. (15)" in header and "eq. (26)" in header
    assert "-lm" in header and "leaves the outputs untouched" in header
    for fn in DOCUMENTED:
        assert f"FV_API int {fn}(" in header
    for name, (code, _) in codegen.ERROR_CODES.items():
        assert f"#define FV_ERR_{name} {code} " in header and f"FV_ERR_{name} = {code}" in header
    assert "int main" not in (build["src"] / "fv_casadi.c").read_text()


@pytest.mark.parametrize("name", sorted(CASES))
def test_compiled_c_agrees_with_sympy(build, name):
    make_rows, make_ref = CASES[name]
    rows, ref = make_rows(), make_ref()
    got = _run_driver(build["driver"], name, rows)
    assert got.shape[0] == len(rows)
    assert _max_rel(got, [ref(r) for r in rows]) <= RTOL


def test_c_comparison_detects_swapped_arguments(build):
    """Feeding the C kinematic controller (v_L, w_L) swapped is caught by the same comparison."""
    rows, ref = CASES["kc"][0](), kc_reference()
    swapped = rows.copy()
    swapped[:, [3, 4]] = swapped[:, [4, 3]]
    got = _run_driver(build["driver"], "kc", swapped)
    assert _max_rel(got, [ref(r) for r in rows]) > 1e-3


def test_example_main_prints_the_controller_output(build):
    values = _example_output(build["main"])
    ex = codegen.EXAMPLE_INPUTS
    row = [*ex["leader_pose"], *ex["leader_vel"], *ex["pose"], *ex["offset"], *ex["gains"]]
    v, w = (float(x) for x in kc_reference()(row))
    assert math.isclose(float(values["v"]), v, rel_tol=RTOL)
    assert math.isclose(float(values["w"]), w, rel_tol=RTOL)
    # the example is R1 at its Section 4 pose behind R0 at the origin: v = 15 + 5 sin(pi/7), w = 3 - 2 pi/7
    assert math.isclose(v, 15 + 5 * math.sin(math.pi / 7), rel_tol=1e-14)
    assert math.isclose(w, 3 - 2 * math.pi / 7, rel_tol=1e-14)


def test_refuses_non_empty_directory(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    (target / "keep.txt").write_text("user data")
    with pytest.raises(SpecError) as info:
        codegen.export_c(target)
    assert info.value.key == "--out"
    assert sorted(p.name for p in target.iterdir()) == ["keep.txt"]
    codegen.export_c(target, force=True)
    assert (target / "fv.h").exists() and (target / "keep.txt").exists()


def test_empty_directory_and_file_target(tmp_path):
    (tmp_path / "empty").mkdir()
    assert codegen.export_c(tmp_path / "empty", prefix="robot")[2].name == "robot.h"
    assert "int robot_kinematic_controller(" in (tmp_path / "empty" / "robot.h").read_text()
    (tmp_path / "file").write_text("x")
    with pytest.raises(SpecError) as info:
        codegen.export_c(tmp_path / "file", force=True)
    assert info.value.key == "--out"


@pytest.mark.parametrize("prefix", ["", "9fv", "fv-x", "fv x"])
def test_rejects_bad_prefix(tmp_path, prefix):
    with pytest.raises(SpecError) as info:
        codegen.export_c(tmp_path / "o", prefix=prefix)
    assert info.value.key == "--prefix"


# -- the CMake package -----------------------------------------------------------------
def _exported(lib):
    """Names of the dynamic symbols ``lib`` defines (``nm -D --defined-only``), data and code."""
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("nm (binutils) is not installed")
    res = subprocess.run([nm, "-D", "--defined-only", str(lib)], capture_output=True, text=True, check=True)
    return {line.split()[-1] for line in res.stdout.splitlines() if len(line.split()) == 3}


@pytest.fixture(scope="module")
def cmake_build(build):
    """The export built by its own CMakeLists.txt (warnings are errors), in a fresh build folder."""
    cmake = shutil.which("cmake")
    if cmake is None:
        pytest.skip("cmake is not installed")
    if build_mod.find_compiler() is None:  # cmake takes the same one ($CC, else cc on PATH)
        pytest.skip("no C compiler ($CC, gcc or cc on PATH) is installed")
    tree = build["src"].parent / "cmake-build"
    try:
        subprocess.run([cmake, "-S", str(build["src"]), "-B", str(tree), "-DCMAKE_C_FLAGS=-Werror"],
                       check=True, capture_output=True, text=True)
        subprocess.run([cmake, "--build", str(tree)], check=True, capture_output=True, text=True)
    except subprocess.CalledProcessError as exc:
        pytest.fail(f"cmake failed: {exc.cmd}\n{exc.stdout}\n{exc.stderr}")
    return {"example": tree / "fv_example", "lib": tree / "libfv.so"}


def _example_scenario(method, step):
    ex, tr = codegen.EXAMPLE_INPUTS, codegen.EXAMPLE_TRAJECTORY
    duration = tr["steps"] * tr["h"]
    sc = scenarios.chain(1, model="kinematic", duration=duration)
    # the example's set-up is the chain of one robot: reference (15, 3), gains (2, 5), zero offset
    assert sc.spec.reference.as_dict() == {"v0": "15", "w0": "3"}
    assert np.array_equal(sc.spec.formation.offsets_float, [ex["offset"]])
    assert tuple(sc.r0_pose) == ex["leader_pose"] and ex["leader_vel"] == (15.0, 3.0) and ex["gains"] == (2.0, 5.0)
    return sc.with_options(initial_poses=(ex["pose"],), method=method, step=step, output_step=step)


def test_cmake_example_matches_the_python_simulation(cmake_build):
    values = _example_output(cmake_build["example"])
    got = np.array([float(values[k]) for k in ("e_x", "e_y", "e_th")])
    tr = codegen.EXAMPLE_TRAJECTORY
    assert float(values["t"]) == pytest.approx(tr["steps"] * tr["h"], rel=1e-15)
    assert np.max(np.abs(got)) > 1e-3  # still transient: the comparison below is not between zeros
    # the same RK4 steps in Python: agreement to rounding
    same = fv_simulate(_example_scenario("rk4", tr["h"]))
    assert same.t[-1] == pytest.approx(float(values["t"]), rel=1e-15)
    assert np.max(np.abs(same.errors[-1, 0] - got)) <= 1e-12
    # an independent adaptive DOP853 run: agreement to the RK4 step's accuracy
    other = fv_simulate(_example_scenario("dop853-adaptive", 0.05))
    assert np.max(np.abs(other.errors[-1, 0] - got)) <= 1e-7
    # the comparison is sensitive: the Python run 0.01 s shorter is far off
    shorter = fv_simulate(_example_scenario("rk4", tr["h"]).with_options(duration=tr["steps"] * tr["h"] - 0.01))
    assert np.max(np.abs(shorter.errors[-1, 0] - got)) > 1e-4
    # the example still prints the one controller call first
    assert {"v", "w"} <= set(values)


def test_shared_library_exports_only_the_documented_functions(cmake_build, build, tmp_path):
    assert _exported(cmake_build["lib"]) == set(DOCUMENTED)
    # the check can fail: the same sources linked without hidden visibility export CasADi's internals
    plain = tmp_path / "libplain.so"
    src = build["src"]
    subprocess.run([_gcc(), "-std=c99", "-shared", "-fPIC", "-I", str(src), str(src / "fv.c"),
                    str(src / "fv_casadi.c"), "-o", str(plain), "-lm"], check=True, capture_output=True, text=True)
    leaked = _exported(plain) - set(DOCUMENTED)
    assert "fv_cs_kinematic_controller" in leaked and len(leaked) > 40


def _arr(values):
    return (ctypes.c_double * len(values))(*values)


def _call(lib, name, *arrays):
    f = getattr(lib, name)
    f.restype = ctypes.c_int
    return f(*arrays)


def test_documented_functions_reject_bad_inputs(cmake_build):
    lib = ctypes.CDLL(str(cmake_build["lib"]))
    ex = codegen.EXAMPLE_INPUTS
    base = {k: list(v) for k, v in ex.items()}
    nonfinite, nonpositive = (codegen.ERROR_CODES[k][0] for k in ("NONFINITE", "NONPOSITIVE"))
    assert nonfinite != 0 and nonpositive != 0 and nonfinite != nonpositive

    def kc(**changes):
        a = {**base, **changes}
        out = _arr([-7.0, -7.0])
        rc = _call(lib, "fv_kinematic_controller", *(_arr(a[k]) for k in
                                                     ("leader_pose", "leader_vel", "pose", "offset", "gains")), out)
        return rc, list(out)

    rc, out = kc()
    assert rc == 0 and out != [-7.0, -7.0]
    for changes, code in [({"pose": [math.nan, -1.0, 0.4]}, nonfinite),
                          ({"leader_vel": [15.0, math.inf]}, nonfinite),
                          ({"gains": [2.0, -5.0]}, nonpositive),
                          ({"gains": [0.0, 5.0]}, nonpositive),
                          ({"gains": [2.0, math.nan]}, nonfinite),
                          ({"pose": [math.nan, 0.0, 0.0], "gains": [-2.0, -5.0]}, nonfinite)]:
        assert kc(**changes) == (code, [-7.0, -7.0]), changes  # outputs left untouched

    def ds(state=(0.0, -1.0, 0.4, 1.0, 0.5), gains=(12.0, 5.0, 10.0, 10.0), inertia=(1.0, 1.0), h=(0.01,)):
        out = _arr([-7.0] * 5)
        rc = _call(lib, "fv_dynamic_step", _arr([0.0, 0.0, 0.0, 15.0, 3.0]), _arr([0.0, 0.0]), _arr(state),
                   _arr([0.0, 0.0, 0.0]), _arr(gains), _arr(inertia), _arr(h), out)
        return rc, list(out)

    assert ds()[0] == 0
    assert ds(inertia=(1.0, 0.0)) == (nonpositive, [-7.0] * 5)
    assert ds(inertia=(-1.0, 1.0)) == (nonpositive, [-7.0] * 5)
    assert ds(gains=(12.0, 5.0, -10.0, 10.0)) == (nonpositive, [-7.0] * 5)
    assert ds(h=(math.nan,)) == (nonfinite, [-7.0] * 5)
    assert ds(state=(0.0, math.nan, 0.4, 1.0, 0.5)) == (nonfinite, [-7.0] * 5)


# -- the certified sample time in the header (issue 9 item 6) -------------------------------------------------
SAMPLED_CONFIG = ('model = "kinematic"\nrobots = 1\n[reference]\nv0 = "15"\nw0 = "3"\n[gains]\nc1 = 2\nc2 = 5\n'
                  "[certify]\nsample_time = {H}\n")

PRINT_CONSTANTS = r"""
#include <stdio.h>
#include "fv.h"
int main(void) {
  printf("%.17g %.17g %.17g\n", FV_SAMPLE_TIME, FV_SAMPLED_RATE, FV_MAX_SAMPLE_TIME);
  return 0;
}
"""


def test_codegen_writes_the_certified_sample_time_and_rate(tmp_path, capsys):
    from dataclasses import replace
    from fractions import Fraction

    from formation_verify.certification import certify, options_from_spec
    from formation_verify.cli import main
    from formation_verify.spec import load_spec

    cfg = tmp_path / "k.toml"
    cfg.write_text(SAMPLED_CONFIG.format(H="0.1"))
    capsys.readouterr()
    assert main(["codegen", str(cfg), "--out", str(tmp_path / "c")]) == 0
    assert "certified: sample time 0.1 s" in capsys.readouterr().out
    header = (tmp_path / "c" / "fv.h").read_text()
    assert "#define FV_SAMPLE_TIME 0.1" in header and "zero-order hold" in header
    spec = load_spec(cfg)
    cert = certify(spec, options_from_spec(spec))
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc is not installed")
    src = tmp_path / "c" / "print.c"
    src.write_text(PRINT_CONSTANTS)
    subprocess.run([gcc, *CFLAGS, str(src), "-o", str(tmp_path / "print")], check=True)
    H, rate, Hmax = (float(x) for x in subprocess.run([str(tmp_path / "print")], capture_output=True, text=True,
                                                       check=True).stdout.split())
    assert H == 0.1
    # the header never states more than the certificate: rate and limit rounded down, and close to it
    assert rate <= cert.sampled.rate and rate > cert.sampled.rate - 1e-8
    assert Fraction(Hmax) <= Fraction(cert.sampled.max_sample_time) and Hmax > cert.sampled.max_sample_time_float - 1e-8
    # no sample time in the CONFIG: no constants
    assert main(["codegen", "--out", str(tmp_path / "plain")]) == 0
    assert "FV_SAMPLE_TIME" not in (tmp_path / "plain" / "fv.h").read_text()


def test_codegen_refuses_a_sample_time_that_is_not_certified(tmp_path, capsys):
    from formation_verify.cli import main

    cfg = tmp_path / "k.toml"
    cfg.write_text(SAMPLED_CONFIG.format(H="0.4"))  # above the linearized loop's limit of about 0.36 s
    capsys.readouterr()
    assert main(["codegen", str(cfg), "--out", str(tmp_path / "c")]) == 1
    out = capsys.readouterr().out
    assert "NOT CERTIFIED" in out and "0.4 s is not certified" in out and "max_sample_time" in out
    assert not (tmp_path / "c").exists()
    cfg.write_text(SAMPLED_CONFIG.format(H="-1"))
    assert main(["codegen", str(cfg), "--out", str(tmp_path / "c")]) == 2
    assert "certify.sample_time" in capsys.readouterr().err
