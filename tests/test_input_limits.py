"""Input limits (defaults.py, "input limits") and the regression cases of issue 12.

Each case of the issue must end with exit 0, 1 or 2, a one-line error naming the key for exit 2,
no traceback, nothing written, and within a time limit (an alarm fails the test instead of hanging).
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from helpers import time_limit as _time_limit
import sympy

from formation_verify import defaults
from formation_verify.cli import main
from formation_verify.errors import ExpressionError, SpecError
from formation_verify.expr import NUMERIC_FUNCTIONS, FUNCTIONS, T, check_reference, parse_expression, reference_degree
from formation_verify.numeric.translate import TRANSLATED_CLASSES, to_casadi
from formation_verify.spec import Gains, load_spec, spec_from_dict

ROOT = Path(__file__).resolve().parents[1]
#: Wall-clock limit of one in-process CLI run in these tests [s] (the issue's contract is 90 s).
LIMIT = 60

BASE = 'robots = 5\n[reference]\nv0 = "{v0}"\nw0 = "{w0}"\n[gains]\nc1 = {c1}\nc2 = 5\n'


def config(v0="15", w0="3", c1="2", extra=""):
    return BASE.format(v0=v0, w0=w0, c1=c1) + extra


def time_limit(seconds: int = LIMIT):
    return _time_limit(seconds)


def run_cli(capsys, argv):
    with time_limit():
        rc = main(argv)
    out, err = capsys.readouterr()
    assert "Traceback" not in err and "Traceback" not in out
    return rc, out, err


# name -> (TOML text, key named in the one-line error)
CASES = {
    "robots-5000-digits": ("robots = " + "9" * 5000 + "\n[gains]\nc1 = 2\nc2 = 5\n", "4300 digits"),
    "toml-100000-deep": ("x = " + "[" * 100_000 + "]" * 100_000 + "\n", "nested too deeply"),
    "duration-1e308": (config(extra="[simulation]\nduration = 1e308\n"), "simulation.duration"),
    "gain-sqrt2": (config(c1='"sqrt(2)"'), "gains.c1"),
    "gain-exp700": (config(c1='"exp(700)"'), "gains.c1"),
    "v0-exp9000": (config(v0="exp(9000)"), "reference.v0"),
    "w0-10**1000": (config(w0="10**1000"), "reference.w0"),
    "w0-floor": (config(w0="3+floor(t)"), "reference.w0"),
    "w0-sign": (config(w0="3+sign(sin(t))"), "reference.w0"),
    "w0-heaviside-of-max": (config(w0="max(sin(t), cos(t))"), "reference.w0"),
    "w0-t**t": (config(w0="3+t**t"), "reference.w0"),
    "w0-1e-300": (config(w0="3*sin(1e-300*t)"), "reference.w0"),
    "w0-1e300": (config(w0="3*sin(1e300*t)"), "reference.w0"),
    "w0-power-1000": (config(w0="3+sin(t)**1000"), "reference.w0"),
    "w0-power-4000": (config(w0="(1+sin(t))**4000"), "reference.w0"),
    "w0-eight-nested-sin": (config(w0="3+" + "sin(" * 8 + "t" + ")" * 8), "reference.w0"),
    "seed-2**70": (config(extra=f"[simulation]\nseed = {2**70}\n"), "simulation.seed"),
    "list-too-long": (config(extra="[simulation]\ninitial_poses = [" + "[0, 0, 0], " * 10_001 + "]\n"),
                      "simulation.initial_poses"),
}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("limits")
    out = {}
    for name, (text, _) in CASES.items():
        path = folder / f"{name}.toml"
        path.write_text(text)
        out[name] = path
    big = folder / "gains-50MB.toml"
    with big.open("w") as f:  # a 50 MB gains list (the issue's hang)
        f.write("robots = 5\n[gains]\nc2 = 5\nc1 = [")
        chunk = "2, " * 100_000
        for _ in range(50_000_000 // len(chunk)):
            f.write(chunk)
        f.write("2]\n")
    out["gains-50MB"] = big
    return out


@pytest.mark.parametrize("command", ["prove", "certify", "simulate"])
@pytest.mark.parametrize("name", sorted(CASES))
def test_issue_cases_exit_2_with_key(capsys, files, tmp_path, name, command):
    extra = ["--out", str(tmp_path / "out"), "--no-plots"] if command == "simulate" else []
    rc, out, err = run_cli(capsys, [command, str(files[name]), *extra])
    assert rc == 2, (out, err)
    assert err.count("\n") == 1 and err.startswith("formation-verify: error: ")
    assert CASES[name][1] in err
    assert not (tmp_path / "out").exists()  # nothing written on failure


def test_50mb_gains_list_refused_by_size(capsys, files):
    rc, _, err = run_cli(capsys, ["certify", str(files["gains-50MB"])])
    assert rc == 2 and f"limit for a set-up file is {defaults.MAX_CONFIG_BYTES}" in err


def test_slow_oscillation_is_inconclusive_not_a_hang(capsys, tmp_path):
    """3 sin(0.001 t) is a valid reference, but past certify's work budget: exit 1 with the reason."""
    path = tmp_path / "slow.toml"
    path.write_text(config(w0="3*sin(0.001*t)"))
    rc, out, err = run_cli(capsys, ["certify", str(path), "--model", "kinematic"])
    assert rc == 1
    assert "work budget" in out and "MIN_CERTIFY_FREQUENCY" in out
    # the budget is a threshold, not a refusal of oscillations: 3 sin(t) is above it (and certified elsewhere)
    from formation_verify.certification.pipeline import _slowest_frequency
    assert float(_slowest_frequency(sympy.sympify("3*sin(t)", locals={"t": T}))) >= defaults.MIN_CERTIFY_FREQUENCY


def test_fast_oscillation_is_inconclusive_not_a_crash(capsys, tmp_path):
    """3 sin(1e6 t): route (d) failed on an infinite enclosure (ValueError traceback); now the work budget."""
    path = tmp_path / "fast.toml"
    path.write_text(config(w0="3*sin(1e6*t)"))
    rc, out, _ = run_cli(capsys, ["certify", str(path), "--model", "kinematic"])
    assert rc == 1 and "work budget" in out and "faster than 1000 rad/s" in out


def test_check_refuses_a_huge_certificate_by_size(capsys, tmp_path):
    from formation_verify.defaults import MAX_CERTIFICATE_BYTES

    cert = tmp_path / "huge.json"
    with cert.open("wb") as f:  # sparse: the size is what is checked, before anything is read
        f.truncate(MAX_CERTIFICATE_BYTES + 1)
    rc, _, err = run_cli(capsys, ["check", str(cert)])
    assert rc == 2 and "limit for a certificate file" in err and err.count("\n") == 1


def test_check_below_the_size_limit_still_parses(capsys, tmp_path):
    """The size check must not replace the loader's own checks: a small broken file is still rejected (2)."""
    cert = tmp_path / "broken.json"
    cert.write_text("{not json")
    rc, _, err = run_cli(capsys, ["check", str(cert)])
    assert rc == 2 and "limit for a certificate file" not in err


@pytest.mark.parametrize("argv", [
    ["prove", "NAME.toml"], ["certify", "NAME.toml"], ["simulate", "NAME.toml", "--no-plots", "--out", "OUT"]])
def test_no_traceback_end_to_end(tmp_path, argv):
    """A few cases in a fresh process: stderr is one line, no traceback, exit 2."""
    path = tmp_path / "deep.toml"
    path.write_text(CASES["toml-100000-deep"][0] if argv[0] == "prove" else config(w0="3+floor(t)")
                    if argv[0] == "simulate" else config(c1='"sqrt(2)"'))
    argv = [a.replace("NAME.toml", str(path)).replace("OUT", str(tmp_path / "out")) for a in argv]
    proc = subprocess.run([sys.executable, "-m", "formation_verify", *argv], capture_output=True, text=True,
                          timeout=90, cwd=ROOT)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1
    assert not (tmp_path / "out").exists()


# -- the limits themselves -------------------------------------------------------------
def test_numeric_functions_are_exactly_what_translate_handles():
    assert set(NUMERIC_FUNCTIONS) == set(TRANSLATED_CLASSES)
    # every whitelisted function of the parser is one of them (sqrt is a power)
    for name, (function, _) in FUNCTIONS.items():
        assert name == "sqrt" or function in NUMERIC_FUNCTIONS, name


@pytest.mark.parametrize("text", ["3", "15 + 0.5*sin(2*t)", "3*sin(t)", "3+sin(t)**4", "abs(sin(t)) + 1",
                                  "sin(sin(sin(sin(t))))", "exp(-t) + 2", "sqrt(t + 1)", "1e-6*t + 1e6"])
def test_accepted_references_translate_with_their_derivative(text):
    import casadi as ca
    expr = check_reference(parse_expression(text, key="reference.w0"), key="reference.w0")
    tt = ca.SX.sym("t")
    for e in (expr, sympy.diff(expr, T)):
        f = ca.Function("f", [tt], [ca.SX(to_casadi(e, {T: tt}))])
        float(f(0.7))


@pytest.mark.parametrize("text, fragment", [
    ("sin(t)**5", "degree 5"), ("t**3*sin(t)**2", "degree 5"), ("3+" + "sin(" * 5 + "t" + ")" * 5, "nested 5"),
    ("sin(1e7*t)", "out of range"), ("sin(1e-7*t)", "out of range"), ("floor(t)", "Derivative"),
    ("min(t, 1)", "Heaviside"), ("2**t", "the power"), ("t**sqrt(2)", "the power"),
])
def test_reference_limits_reject(text, fragment):
    with pytest.raises(ExpressionError, match="^reference.w0: ") as info:
        check_reference(parse_expression(text, key="reference.w0"), key="reference.w0")
    assert fragment in str(info.value)


def test_reference_degree():
    e = parse_expression("3 + t**2*sin(t) + cos(2*t)**4", key="k")
    assert reference_degree(e) == 4
    assert reference_degree(parse_expression("7", key="k")) == 0


def test_gains_must_be_exact_rationals():
    assert Gains.from_user({"c1": "3/2", "c2": 0.25}, 2, "kinematic")["c2"] == (sympy.Rational(1, 4),) * 2
    for bad in ("sqrt(2)", "exp(1)", "pi"):
        with pytest.raises(SpecError, match="^gains.c1: expected an exact rational"):
            Gains.from_user({"c1": bad, "c2": 1}, 2, "kinematic")
    with pytest.raises(SpecError, match=r"^gains.c2\[1\]: expected an exact rational"):
        Gains.from_user({"c1": 1, "c2": [1, "sqrt(3)"]}, 2, "kinematic")


def test_magnitude_limit_on_constants():
    with pytest.raises(SpecError, match="^gains.c1: .*exceeds"):
        Gains.from_user({"c1": 10**13, "c2": 1}, 1, "kinematic")
    Gains.from_user({"c1": 10**12, "c2": 1}, 1, "kinematic")  # at the limit: accepted


def test_nesting_and_list_limits_on_dicts():
    deep: object = 1
    for _ in range(defaults.MAX_NESTING + 1):
        deep = [deep]
    with pytest.raises(SpecError, match="nested more than"):
        spec_from_dict({"gains": {"c1": 1, "c2": 1}, "simulation": {"x": deep}})
    with pytest.raises(SpecError, match=r"^gains.c1: a list of 10001 entries exceeds"):
        spec_from_dict({"gains": {"c1": [1] * 10_001, "c2": 1}})
    with pytest.raises(SpecError, match=r"^simulation.duration: .*exceeds"):
        spec_from_dict({"gains": {"c1": 1, "c2": 1}, "simulation": {"duration": 1e200}})


def test_config_size_limit(tmp_path):
    path = tmp_path / "big.toml"
    path.write_text(config() + "#" * defaults.MAX_CONFIG_BYTES)
    with pytest.raises(SpecError, match="the limit for a set-up file"):
        load_spec(path)
    path.write_text(config() + "#" * 1000)  # a comment well below the limit is fine
    assert load_spec(path).robots == 5


def test_duration_limit_from_the_command_line(capsys, tmp_path):
    rc, _, err = run_cli(capsys, ["simulate", "--duration", "1e308", "--out", str(tmp_path / "o"), "--no-plots"])
    assert rc == 2 and "duration" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


# -- work budgets of certify and the PE analysis -----------------------------------------
def test_long_common_period_is_inconclusive_not_a_hang(capsys, tmp_path):
    """sin(0.123457 t) + sin(0.654321 t): both frequencies above the budget, but the common period is
    2e6 pi s (measured without the budget: certify did not end in 90 s)."""
    path = tmp_path / "long-period.toml"
    path.write_text(config(w0="sin(0.123457*t)+sin(0.654321*t)"))
    rc, out, _ = run_cli(capsys, ["certify", str(path), "--model", "kinematic"])
    assert rc == 1 and "work budget" in out and "period 2000000*pi" in out


@pytest.mark.parametrize("text", ["3*sin(t)", "sin(t)**2*cos(t)**2 + 1", "3 + sin(2*t)*cos(t)", "cos(3*t + 1)**2",
                                  "2 + sin(t)**3"])
def test_period_integral_of_trigonometric_polynomials_is_exact(text):
    """The constant-Fourier-term shortcut agrees with sympy's own integral (checked numerically)."""
    from formation_verify.certification.reference import period_integral, period_of
    w0 = parse_expression(text, key="k")
    period = period_of(w0, T)
    exact, lower = period_integral(w0, T, period)
    assert exact is not None and exact == lower
    assert float(exact) == pytest.approx(float(sympy.Integral(w0**2, (T, 0, period)).evalf(20)), rel=1e-12)


def test_period_integral_without_symbolic_integration_is_a_validated_lower_bound():
    """exp(sin t) cos(3 t) made sympy's integrate run without end; now a quadrature lower bound."""
    import mpmath

    from formation_verify.certification.reference import pe_constants, window_bound_holds
    w0 = parse_expression("exp(sin(t))*cos(3*t)", key="k")
    with time_limit(30):
        r = pe_constants(w0, T)
    assert r.check.holds and r.method == "periodic-quadrature" and not r.exact
    true = mpmath.quad(lambda x: (mpmath.exp(mpmath.sin(x)) * mpmath.cos(3 * x)) ** 2, [0, 2 * mpmath.pi])
    assert 0 < float(r.mu) <= float(true)
    assert window_bound_holds(w0, T, r.T, r.mu)
    assert not window_bound_holds(w0, T, r.T, sympy.Rational(str(float(true) * 1.001)))  # a false claim fails


@pytest.mark.parametrize("axis", ["c1=1:1e308:3", "c1=1:inf:3", "c1=nan:3:3", "c1=1:3:" + "9" * 30])
def test_sweep_axis_limits(capsys, axis):
    rc, _, err = run_cli(capsys, ["sweep", "--x", axis])
    assert rc == 2 and err.startswith("formation-verify: error: --x: expected 0 < LO < HI") and err.count("\n") == 1
