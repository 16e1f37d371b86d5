"""Tests of the whitelist expression parser (formation_verify.expr)."""
from __future__ import annotations

import builtins
import os

import pytest
import sympy
from sympy.parsing import sympy_parser

from formation_verify.errors import ExpressionError, SpecError
from formation_verify.expr import MAX_DEPTH, MAX_LENGTH, T, parse_constant, parse_expression

KEY = "reference.w0"


def parse(text: str, **kwargs) -> sympy.Expr:
    return parse_expression(text, key=KEY, **kwargs)


def rejected(text: str, **kwargs) -> str:
    """Parse ``text`` expecting an ExpressionError; return its (checked) one-line message."""
    with pytest.raises(ExpressionError) as info:
        parse(text, **kwargs)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{KEY}: ")
    assert info.value.key == KEY
    return message


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("3*sin(t)", 3 * sympy.sin(T)),
        ("2^3", sympy.Integer(8)),
        ("t^2", T**2),
        ("2**3**2", sympy.Integer(512)),  # right-associative like Python
        ("0.5*t", T / 2),
        ("1e-3", sympy.Rational(1, 1000)),
        ("0.1 + 0.2", sympy.Rational(3, 10)),  # exact, not 0.30000000000000004
        ("1_000.5", sympy.Rational(2001, 2)),
        ("15", sympy.Integer(15)),
        ("-t + +2", 2 - T),
        ("(t + 1) / 2", (T + 1) / 2),
        ("7/2", sympy.Rational(7, 2)),
        ("pi", sympy.pi),
        ("e", sympy.E),
        ("sqrt(3)/2", sympy.sqrt(3) / 2),
        ("abs(-t)", sympy.Abs(T)),
        ("sign(t)", sympy.sign(T)),
        ("floor(t)", sympy.floor(T)),
        ("min(t, 1)", sympy.Min(T, 1)),
        ("max(t, 1, 2)", sympy.Max(T, 2)),
        ("exp(log(t))", sympy.exp(sympy.log(T))),
        ("tanh(t) + sinh(t) - cosh(t)", sympy.tanh(T) + sympy.sinh(T) - sympy.cosh(T)),
        ("atan(t) + asin(1/2) + acos(0) + tan(t)", sympy.atan(T) + sympy.pi / 6 + sympy.pi / 2 + sympy.tan(T)),
        ("3 + 0.5*sin(2*pi*t/10)", 3 + sympy.sin(sympy.pi * T / 5) / 2),
    ],
)
def test_parses_exactly(text, expected):
    result = parse(text)
    assert result == expected
    assert sympy.simplify(result - expected) == 0


def test_time_symbol_is_real_and_shared():
    assert T == sympy.Symbol("t", real=True)
    assert T.is_real
    assert parse("t") is T or parse("t") == T


def test_custom_variables():
    x = sympy.Symbol("x", real=True)
    assert parse("x*t", variables=("t", "x")) == x * T
    assert parse("2*pi", variables=()) == 2 * sympy.pi
    assert "'t' is not an allowed name" in rejected("t", variables=())


def test_long_flat_sum_is_not_too_deep():
    assert parse("+".join(["t"] * 300)) == 300 * T


def test_import_payload_is_rejected_and_never_runs(tmp_path, monkeypatch):
    marker = tmp_path / "marker"
    calls = []

    def forbidden(*args, **kwargs):
        calls.append(args)
        raise AssertionError("user text must never be executed")

    # (compile stays: ast.parse uses it with PyCF_ONLY_AST, which runs nothing)
    for name in ("eval", "exec"):
        monkeypatch.setattr(builtins, name, forbidden)
    monkeypatch.setattr(os, "system", forbidden)
    monkeypatch.setattr(sympy_parser, "parse_expr", forbidden)
    payloads = [
        f"__import__('os').system('touch {marker}')",
        f"__import__('os').system('echo hi > {marker}')",
        "__import__('os').system('echo hi')",
    ]
    for payload in payloads:
        message = rejected(payload)
        assert "'__import__' is not an allowed name" in message
    # parsing legitimate input does not need eval either
    assert parse("3*sin(t)") == 3 * sympy.sin(T)
    monkeypatch.undo()
    assert not marker.exists()
    assert calls == []


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("t.__class__", "attribute access ('.__class__') is not allowed"),
        ("t.__class__.__mro__", "attribute access"),
        ("sin.__globals__", "'sin' is a function"),
        ("lambda: 1", "lambda expressions are not allowed"),
        ("sin(x=1)", "keyword arguments are not allowed"),
        ("sin(*[t])", "starred arguments are not allowed"),
        ("foo(t)", "'foo' is not an allowed name"),
        ("x", "'x' is not an allowed name"),
        ("os", "'os' is not an allowed name"),
        ("nan", "'nan' is not an allowed name"),
        ("inf", "'inf' is not an allowed name"),
        ("sin", "'sin' is a function"),
        ("t[0]", "subscripts"),
        ("[t for t in (1, 2)]", "comprehensions are not allowed"),
        ("(t for t in (1, 2))", "generator expressions are not allowed"),
        ("'abc'", "string literal"),
        ("b'abc'", "string literal"),
        ("1j", "complex number"),
        ("True", "True is not allowed"),
        ("None", "None is not allowed"),
        ("t < 1", "comparisons are not allowed"),
        ("t and 1", "'and'/'or' are not allowed"),
        ("1 if t else 2", "conditional expressions"),
        ("(y := 2)", "assignment expressions"),
        ("f'{t}'", "f-strings"),
        ("1, 2", "tuples are not allowed"),
        ("7 // 2", "operator '//' is not allowed"),
        ("7 % 2", "operator '%' is not allowed"),
        ("not t", "operator 'not' is not allowed"),
        ("~1", "operator '~' is not allowed"),
        ("sin(t, t)", "sin() takes exactly 1 argument, got 2"),
        ("sin()", "sin() takes exactly 1 argument, got 0"),
        ("min(t)", "min() takes at least 2 arguments, got 1"),
        ("(lambda: 1)()", "lambda expressions are not allowed"),
    ],
)
def test_whitelist_rejections(text, fragment):
    assert fragment in rejected(text)


@pytest.mark.parametrize("text", ["1/0", "0/0", "log(0)", "0**-1", "t/0", "sin(1/0)"])
def test_non_finite_rejected(text):
    assert "is not finite" in rejected(text)


@pytest.mark.parametrize("text", ["sqrt(-1)", "log(-1)", "asin(2)", "(-8)**(1/3)"])
def test_non_real_rejected(text):
    assert "is not real" in rejected(text)


@pytest.mark.parametrize("text", ["", "   ", "\n"])
def test_empty_rejected(text):
    assert "empty expression" in rejected(text)


@pytest.mark.parametrize("text", ["1 +", "sin(t", "3 sin(t)", "t**", "2^^3", "\x00"])
def test_syntax_errors_rejected(text):
    message = rejected(text)
    assert "invalid syntax" in message or "cannot parse" in message


def test_too_long_rejected():
    text = "+".join(["1"] * (MAX_LENGTH // 2 + 1))
    assert len(text) > MAX_LENGTH
    assert f"longer than {MAX_LENGTH} characters" in rejected(text)


def test_too_deep_rejected():
    assert "nested more than" in rejected("-" * (MAX_DEPTH + 5) + "t")
    assert "nested more than" in rejected("sin(" * (MAX_DEPTH + 1) + "t" + ")" * (MAX_DEPTH + 1))
    assert parse("sin(" * 10 + "t" + ")" * 10) is not None


@pytest.mark.parametrize(
    "text",
    ["9**9**9**9", "(2*t)**(10**1000)", "sqrt(2)**(10**1000)", "exp(10**1000*log(3))",
     "exp(10**1000*log(3) + t)", "10**1000*10**1000*10**1000", "1e400", "1e-999999999"],
)
def test_resource_exhaustion_rejected(text):
    assert "too large" in rejected(text) or "out of range" in rejected(text)


def test_non_string_rejected():
    with pytest.raises(ExpressionError, match="reference.w0: expected an expression string"):
        parse_expression(3, key=KEY)  # type: ignore[arg-type]


def test_invalid_variable_name_is_a_programming_error():
    with pytest.raises(ValueError):
        parse("t", variables=("pi",))


# -- parse_constant ------------------------------------------------------------------
@pytest.mark.parametrize(
    ("value", "expected"),
    [
        (2, sympy.Integer(2)),
        (0.866, sympy.Rational(433, 500)),
        (0.5, sympy.Rational(1, 2)),
        (-3.25, sympy.Rational(-13, 4)),
        ("sqrt(3)/2", sympy.sqrt(3) / 2),
        ("0.1", sympy.Rational(1, 10)),
        ("2^3", sympy.Integer(8)),
        (sympy.Rational(1, 3), sympy.Rational(1, 3)),
    ],
)
def test_parse_constant(value, expected):
    assert parse_constant(value, key="gains.c1") == expected


@pytest.mark.parametrize(
    ("value", "fragment"),
    [
        (float("nan"), "finite"),
        (float("inf"), "finite"),
        (-float("inf"), "finite"),
        (True, "boolean"),
        (False, "boolean"),
        ([1, 2], "a list"),
        ({"a": 1}, "a table"),
        (None, "expected a number"),
        ("t", "'t' is not an allowed name"),
        ("nan", "'nan' is not an allowed name"),
        ("1/0", "not finite"),
        ("sqrt(-2)", "not real"),
        ("10**1000", "too large"),
    ],
)
def test_parse_constant_rejects(value, fragment):
    with pytest.raises(SpecError) as info:
        parse_constant(value, key="gains.c1")
    message = str(info.value)
    assert message.startswith("gains.c1: ")
    assert fragment in message
    assert "\n" not in message
