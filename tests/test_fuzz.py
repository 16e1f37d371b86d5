"""Property-based fuzzing of the input boundary (hypothesis), against the contract of issue 12.

Contract: any expression, set-up or certificate file ends with exit 0, 1 or 2 within a time limit,
without a traceback; exit 2 is one line naming the key; nothing is written on failure; whatever the
spec accepts as a reference translates to the numeric layer (value and derivative).

CI runs the ``ci`` profile (few examples, a deadline per example, well under a minute in total);
``python benchmarks/fuzz_long.py --examples 2000`` runs the same properties with many more examples
and also runs every *valid* generated set-up end to end (``FV_FUZZ_FULL=1``), which CI skips because a
valid set-up means a full prove/certify/simulate run.
"""
from __future__ import annotations

import json
import math
import os

import pytest
from helpers import json_nodes
from helpers import time_limit as _time_limit

hypothesis = pytest.importorskip("hypothesis", reason="the fuzz suite needs hypothesis (the [test] extra)")
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

from formation_verify.cli import main  # noqa: E402
from formation_verify.errors import ExpressionError, SpecError  # noqa: E402
from formation_verify.expr import FUNCTIONS, T, check_reference, parse_expression  # noqa: E402

KEY = "reference.w0"
#: Wall-clock limit of one generated CLI run [s] (the issue's contract: 90 s).
RUN_LIMIT = 90
FULL = os.environ.get("FV_FUZZ_FULL") == "1"

settings.register_profile("ci", max_examples=40, deadline=5000, derandomize=True,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
settings.register_profile("long", max_examples=int(os.environ.get("FV_FUZZ_EXAMPLES", "2000")), deadline=None,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
settings.load_profile(os.environ.get("FV_FUZZ_PROFILE", "ci"))


def time_limit(seconds: int = RUN_LIMIT):
    return _time_limit(seconds)


# -- strategies ------------------------------------------------------------------------
LEAVES = st.one_of(
    st.sampled_from(["t", "pi", "e", "0", "1", "2.5", "0.001", "1e300", "1e-300", "10**1000", "9**9**9", "x",
                     "__import__", "nan", "inf", "True", "'s'", "[1]", "t.real", "lambda: 1", "1j"]),
    st.integers(-10**20, 10**20).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
)
CALLS = sorted(FUNCTIONS) + ["eval", "Heaviside", "open"]


def _combine(children):
    unary = st.tuples(st.sampled_from(CALLS + ["-", "+"]), children).map(
        lambda p: f"{p[0]}{p[1]}" if p[0] in "+-" else f"{p[0]}({p[1]})")
    binary = st.tuples(children, st.sampled_from(["+", "-", "*", "/", "**", "^", "//", "%", ","]), children).map(
        lambda p: f"({p[0]}){p[1]}({p[2]})")
    pair = st.tuples(st.sampled_from(["max", "min"]), children, children).map(lambda p: f"{p[0]}({p[1]}, {p[2]})")
    return st.one_of(unary, binary, pair)


EXPRESSIONS = st.one_of(st.recursive(LEAVES, _combine, max_leaves=12), st.text(max_size=40))

SCALARS = st.one_of(
    st.integers(-3, 12), st.integers(-10**30, 10**30), st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(), EXPRESSIONS, st.just("sqrt(2)"), st.just("3/2"))
VALUES = st.recursive(SCALARS, lambda c: st.one_of(st.lists(c, max_size=6),
                                                    st.dictionaries(st.sampled_from(["a", "c1", "x"]), c, max_size=3)),
                      max_leaves=10)


def _paper() -> dict:
    return {"model": "kinematic", "robots": 3, "reference": {"v0": "15", "w0": "3"},
            "gains": {"c1": 2, "c2": 5},
            "formation": {"leaders": [0, 1, 2], "offsets": [[0, 0, 0], [0, 1, 0], [0, -1, 0]]},
            "simulation": {"duration": 2.0}}


PATHS = [("model",), ("robots",), ("reference", "v0"), ("reference", "w0"), ("gains", "c1"), ("gains", "c2"),
         ("gains", "c3"), ("formation", "leaders"), ("formation", "offsets"), ("formation", "offsets", 1),
         ("formation", "leaders", 2), ("simulation", "duration"), ("simulation", "step"), ("simulation", "seed"),
         ("simulation", "method"), ("certify", "ball_radius"), ("certify", "disturbance_robot"),
         ("disturbance", "signals"), ("schedule", "switches"), ("junk",)]


@st.composite
def configs(draw):
    """The paper-like set-up with 1-3 entries replaced by hostile values (or deleted)."""
    data = _paper()
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(PATHS))
        node = data
        for part in path[:-1]:
            if isinstance(node, dict):
                node = node.setdefault(part, {})
            elif isinstance(node, list) and isinstance(part, int) and part < len(node):
                node = node[part]
            else:
                break
        else:
            last = path[-1]
            if draw(st.booleans()) and isinstance(node, dict):
                node.pop(last, None)
            elif isinstance(node, dict) or (isinstance(node, list) and isinstance(last, int) and last < len(node)):
                node[last] = draw(VALUES)
    return data


def toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_value(v)}" for k, v in value.items()) + "}"


def to_toml(data: dict) -> str:
    return "".join(f"{json.dumps(str(k))} = {toml_value(v)}\n" for k, v in data.items())


def one_line_error(err: str) -> bool:
    return err.startswith("formation-verify: error: ") and err.count("\n") == 1


# -- expressions -----------------------------------------------------------------------
@given(EXPRESSIONS)
def test_expressions_parse_or_fail_with_the_key_and_accepted_ones_translate(text):
    import casadi as ca
    import sympy

    from formation_verify.numeric.translate import to_casadi
    try:
        expr = check_reference(parse_expression(text, key=KEY), key=KEY)
    except ExpressionError as err:
        assert str(err).startswith(KEY + ": ") and "\n" not in str(err)
        return
    tt = ca.SX.sym("t")
    for e in (expr, sympy.diff(expr, T)):
        value = to_casadi(e, {T: tt})
        f = ca.Function("f", [tt], [ca.SX(value)])
        float(f(0.37))  # evaluates (possibly to nan/inf for t outside a domain), never raises


# -- set-ups ---------------------------------------------------------------------------
def _validate(data: dict, command: str | None = None) -> SpecError | None:
    """What ``command`` validates before it works (None: every command's checks)."""
    from formation_verify.certification import options_from_spec
    from formation_verify.scenarios import scenario_from_spec
    from formation_verify.spec import spec_from_dict
    try:
        spec = spec_from_dict(data)
        if command in (None, "simulate"):
            scenario_from_spec(spec)
        if command in (None, "certify"):
            options_from_spec(spec)
    except SpecError as err:
        return err
    return None


@given(configs())
def test_configs_validate_or_fail_with_one_keyed_line(data):
    err = _validate(data)
    if err is not None:
        assert "\n" not in str(err) and str(err)


@given(configs(), st.sampled_from(["prove", "certify", "simulate"]))
def test_config_files_through_the_cli(tmp_path_factory, capsys, data, command):
    folder = tmp_path_factory.mktemp("fuzz")
    path = folder / "config.toml"
    path.write_text(to_toml(data))
    from formation_verify.spec import load_spec
    try:
        load_spec(path)
        valid = _validate(data, command) is None
    except SpecError:
        valid = False
    if valid and not FULL:
        return  # a valid set-up is a full run: only the long fuzz run (benchmarks/fuzz_long.py) does it
    out = folder / "out"
    extra = {"simulate": ["--out", str(out), "--no-plots", "--no-progress"], "certify": ["--json", str(out)],
             "prove": []}[command]
    with time_limit():
        rc = main([command, str(path), *extra])
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    assert rc in (0, 1, 2)
    if not valid:
        assert rc == 2 and one_line_error(captured.err), captured.err
        assert not out.exists()


# -- certificate files -----------------------------------------------------------------
@pytest.fixture(scope="module")
def certificate_json():
    from formation_verify.certification import certify
    from formation_verify.spec import paper_spec
    return certify(paper_spec("kinematic")).to_json()


@st.composite
def certificate_texts(draw, base):
    data = json.loads(json.dumps(base))
    kind = draw(st.sampled_from(["replace", "replace", "delete", "truncate", "deep", "garbage"]))
    if kind == "garbage":
        return draw(st.text(max_size=200))
    if kind == "deep":
        n = draw(st.integers(10, 100_000))
        return "[" * n + "]" * n
    paths = [p for p, _ in json_nodes(data) if p]
    path = draw(st.sampled_from(paths))
    node = data
    for part in path[:-1]:
        node = node[part]
    if kind == "delete":
        del node[path[-1]]
    elif kind == "replace":
        node[path[-1]] = draw(VALUES)
    text = json.dumps(data, allow_nan=True)
    if kind == "truncate":
        text = text[: draw(st.integers(0, len(text)))]
    return text


@given(st.data())
def test_certificate_files_through_check(tmp_path_factory, capsys, certificate_json, data):
    text = data.draw(certificate_texts(certificate_json))
    path = tmp_path_factory.mktemp("cert") / "cert.json"
    path.write_text(text)
    with time_limit():
        rc = main(["check", str(path)])
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    assert rc in (0, 1, 2)
    if rc == 2:
        assert one_line_error(captured.err), captured.err


def test_check_wrong_typed_rate_found_by_the_long_fuzz(tmp_path, capsys, certificate_json):
    data = json.loads(json.dumps(certificate_json))
    data["nominal_rate"] = []
    path = tmp_path / "cert.json"
    path.write_text(json.dumps(data))
    rc = main(["check", str(path)])
    # found by benchmarks/fuzz_long.py (a wrong-typed rate once raised TypeError in recheck)
    assert rc in (1, 2) and "Traceback" not in capsys.readouterr().err
