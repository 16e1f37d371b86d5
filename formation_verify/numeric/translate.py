"""Translation of sympy expressions into CasADi graphs: :func:`to_casadi` and :func:`sx_function`.

The translator walks the expression tree and accepts a whitelist of functions
(:data:`SUPPORTED_FUNCTIONS`); anything else raises :class:`TranslationError`, so a
numeric Function can never silently differ from the derivation it is built from.
"""
from __future__ import annotations

import math
import operator
from fractions import Fraction
from functools import reduce
from typing import Any, Callable, Mapping, Sequence, Union

import casadi as ca
import sympy as sp

from formation_verify.errors import FormationVerifyError

__all__ = ["TranslationError", "SUPPORTED_FUNCTIONS", "TRANSLATED_CLASSES", "to_casadi", "sx_function"]

Casadi = Union[ca.SX, ca.MX]


class TranslationError(FormationVerifyError, ValueError):
    """A sympy expression that :func:`to_casadi` cannot translate faithfully."""


#: sympy function class -> CasADi function, all of one argument.
_UNARY: dict[type, Callable[[Any], Any]] = {
    sp.sin: ca.sin, sp.cos: ca.cos, sp.tan: ca.tan, sp.exp: ca.exp, sp.log: ca.log,
    sp.Abs: ca.fabs, sp.tanh: ca.tanh, sp.sinh: ca.sinh, sp.cosh: ca.cosh, sp.atan: ca.atan,
    sp.asin: ca.asin, sp.acos: ca.acos, sp.sign: ca.sign, sp.floor: ca.floor,
}
#: n-ary sympy functions folded with a binary CasADi function.
_FOLD: dict[type, Callable[[Any, Any], Any]] = {sp.Min: ca.fmin, sp.Max: ca.fmax}
#: The sympy function classes :func:`to_casadi` translates; :data:`formation_verify.expr.NUMERIC_FUNCTIONS`
#: (what the spec accepts in a reference, checked by ``expr.numeric_obstacle`` at parse time) must be
#: exactly these (tests/test_input_limits.py), so a validated reference never fails to translate.
TRANSLATED_CLASSES: frozenset[type] = frozenset(_UNARY) | frozenset(_FOLD)
#: Names of everything :func:`to_casadi` accepts besides symbols and numbers.
SUPPORTED_FUNCTIONS: tuple[str, ...] = tuple(
    sorted(f.__name__ for f in (*_UNARY, *_FOLD))) + ("Add", "Mul", "Pow", "sqrt", "pi", "E")


# -- translation ---------------------------------------------------------------------
def _number(expr: sp.Expr) -> float:
    if isinstance(expr, sp.Integer):
        return float(int(expr))
    if isinstance(expr, sp.Rational):
        return float(Fraction(int(expr.p), int(expr.q)))  # correctly rounded
    if isinstance(expr, sp.Float):
        return float(expr)
    raise TranslationError(f"unsupported number {expr!r} (only real finite numbers translate)")


def _power(base: Any, exponent: sp.Expr) -> Any:
    if isinstance(exponent, sp.Integer):
        n = int(exponent)
        if n >= 0:
            return base ** n
        return 1 / (base ** -n)
    if isinstance(exponent, sp.Rational):
        if exponent == sp.Rational(1, 2):
            return ca.sqrt(base)
        if exponent == sp.Rational(-1, 2):
            return 1 / ca.sqrt(base)
        return ca.power(base, _number(exponent))  # real only for base >= 0
    raise TranslationError(
        f"unsupported exponent {exponent} (only integer and rational exponents translate)")


def _translate(expr: sp.Basic, mapping: Mapping[sp.Basic, Any], memo: dict) -> Any:
    if expr in memo:
        return memo[expr]
    if expr in mapping:
        out = mapping[expr]
    elif expr.is_Symbol:
        raise TranslationError(f"symbol {expr} has no entry in the mapping")
    elif expr is sp.pi:
        out = math.pi
    elif expr is sp.E:
        out = math.e
    elif expr.is_Number:
        out = _number(expr)
    elif isinstance(expr, sp.Add):
        out = reduce(operator.add, (_translate(a, mapping, memo) for a in expr.args))
    elif isinstance(expr, sp.Mul):
        out = reduce(operator.mul, (_translate(a, mapping, memo) for a in expr.args))
    elif isinstance(expr, sp.Pow):
        out = _power(_translate(expr.base, mapping, memo), expr.exp)
    elif type(expr) in _UNARY and len(expr.args) == 1:
        out = _UNARY[type(expr)](_translate(expr.args[0], mapping, memo))
    elif type(expr) in _FOLD:
        out = reduce(_FOLD[type(expr)], (_translate(a, mapping, memo) for a in expr.args))
    else:
        raise TranslationError(
            f"cannot translate {type(expr).__name__} ({expr}); supported: "
            f"{', '.join(SUPPORTED_FUNCTIONS)}, numbers and mapped symbols")
    memo[expr] = out
    return out


def to_casadi(expr: Any, mapping: Mapping[sp.Basic, Casadi]) -> Any:
    """Translate a sympy expression (or Matrix) into a CasADi expression.

    Parameters
    ----------
    expr : sympy.Expr or sympy.MatrixBase
        Built from mapped symbols, numbers, ``pi``, ``E``, ``Add``, ``Mul``, ``Pow``
        with an integer or rational exponent, and the functions in
        :data:`SUPPORTED_FUNCTIONS`.  Rationals become the correctly rounded double.
    mapping : dict
        sympy symbol (or any sub-expression, e.g. an applied function ``x(t)``) ->
        CasADi SX/MX.  Matched before anything else.

    Returns
    -------
    casadi.SX or casadi.MX or float
        A float when ``expr`` is a number; a Matrix gives a CasADi matrix of its shape
        (needs at least one symbolic entry).

    Raises
    ------
    TranslationError
        For an unmapped symbol, a symbolic or float exponent, a complex or infinite
        number, or any function outside :data:`SUPPORTED_FUNCTIONS`.
    """
    memo: dict = {}
    if isinstance(expr, sp.MatrixBase):
        rows = [[_translate(sp.sympify(expr[r, c]), mapping, memo) for c in range(expr.cols)]
                for r in range(expr.rows)]
        return ca.vertcat(*[ca.horzcat(*row) for row in rows])
    return _translate(sp.sympify(expr), mapping, memo)


def sx_function(name: str, inputs: Sequence[tuple[str, Sequence[sp.Symbol]]],
                outputs: Sequence[tuple[str, Sequence[sp.Expr]]]) -> ca.Function:
    """An SX Function translated from sympy, with named vector inputs (one sympy symbol per entry).

    Raises
    ------
    TranslationError
        When an output depends on a symbol that is no input.
    """
    mapping: dict[sp.Basic, ca.SX] = {}
    args = []
    for in_name, syms in inputs:
        arg = ca.SX.sym(in_name, len(syms))
        mapping.update({s: arg[k] for k, s in enumerate(syms)})
        args.append(arg)
    outs = []
    for out_name, exprs in outputs:
        exprs = [sp.sympify(e) for e in exprs]
        stray = set().union(*(e.free_symbols for e in exprs)) - set(mapping)
        if stray:
            raise TranslationError(f"{name}.{out_name} depends on {sorted(map(str, stray))}, "
                                   "which are not inputs")
        outs.append(ca.SX(to_casadi(sp.Matrix(exprs), mapping)) if exprs else ca.SX(0, 1))
    return ca.Function(name, args, outs, [n for n, _ in inputs], [n for n, _ in outputs])

