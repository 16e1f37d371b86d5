"""Whitelist parser for the user's expressions (reference velocities, constant gains).

User text is never evaluated by Python (no ``eval``/``exec``/``compile``) and never
handed to :func:`sympy.sympify` or :func:`sympy.parsing.sympy_parser.parse_expr`,
both of which call ``eval``.  Instead :func:`parse_expression` parses the text with
``ast.parse(text, mode="eval")`` and walks the syntax tree with an explicit
whitelist, building the sympy expression node by node:

* numeric literals (``int`` and ``float``; floats become exact rationals taken from
  their source text, so ``0.5`` is ``1/2`` and symbolic checks stay exact);
* the variables the caller allows (by default only ``t``, see :data:`T`) and the
  constants ``pi`` and ``e``;
* unary ``+``/``-`` and binary ``+ - * / **``;  ``^`` also means power: the text has
  every ``^`` replaced by ``**`` before it is parsed (there is no XOR);
* calls, with positional arguments only, to the functions in :data:`FUNCTIONS`.

Anything else raises :class:`~formation_verify.errors.ExpressionError` with a one-line
message naming the offending key and construct.
"""
from __future__ import annotations

import ast
import math
import numbers
import re
from fractions import Fraction
from typing import Any, Callable

import sympy

from formation_verify.defaults import (MAX_MAGNITUDE, MAX_REFERENCE_CALL_NESTING, MAX_REFERENCE_DEGREE,
                                       MAX_REFERENCE_NUMBER)
from formation_verify.errors import ExpressionError, SpecError

__all__ = [
    "T",
    "FUNCTIONS",
    "CONSTANTS",
    "MAX_LENGTH",
    "MAX_DEPTH",
    "NUMERIC_FUNCTIONS",
    "parse_expression",
    "parse_constant",
    "numeric_obstacle",
    "check_reference",
    "reference_degree",
]

#: The time variable of every reference expression (a real symbol).
T = sympy.Symbol("t", real=True)

#: Longest accepted expression text, in characters.
MAX_LENGTH = 1000
#: Deepest accepted nesting of calls, powers, unary operators and parentheses.
#: (Left-associated chains such as ``a + b - c * d`` count as one level.)
MAX_DEPTH = 100
#: Largest exact rational accepted (bits of numerator or denominator); this keeps
#: hostile inputs such as ``9**9**9`` from exhausting memory.
_MAX_BITS = 4096
#: Largest exponent in a float literal (``1e400`` overflows a float anyway).
_MAX_LITERAL_EXPONENT = 400
#: Largest numeric term accepted inside ``exp`` (``exp(k*log(3))`` becomes ``3**k``).
_MAX_EXP_ARGUMENT = 10_000

#: Whitelisted functions: name -> (sympy callable, number of arguments; ``None``
#: means two or more).
FUNCTIONS: dict[str, tuple[Callable[..., sympy.Expr], int | None]] = {
    "sin": (sympy.sin, 1),
    "cos": (sympy.cos, 1),
    "tan": (sympy.tan, 1),
    "exp": (sympy.exp, 1),
    "log": (sympy.log, 1),
    "sqrt": (sympy.sqrt, 1),
    "abs": (sympy.Abs, 1),
    "tanh": (sympy.tanh, 1),
    "sinh": (sympy.sinh, 1),
    "cosh": (sympy.cosh, 1),
    "atan": (sympy.atan, 1),
    "asin": (sympy.asin, 1),
    "acos": (sympy.acos, 1),
    "sign": (sympy.sign, 1),
    "floor": (sympy.floor, 1),
    "min": (sympy.Min, None),
    "max": (sympy.Max, None),
}

#: sympy classes of the whitelisted functions that the numeric layer evaluates:
#: :mod:`formation_verify.numeric.translate` builds its CasADi table over exactly these classes
#: (tested), and :func:`numeric_obstacle` refuses anything else, so whatever the spec accepts
#: as a reference (and its time derivative, which the simulation also needs) translates.
NUMERIC_FUNCTIONS: tuple[type, ...] = (
    sympy.sin, sympy.cos, sympy.tan, sympy.exp, sympy.log, sympy.Abs, sympy.tanh, sympy.sinh, sympy.cosh,
    sympy.atan, sympy.asin, sympy.acos, sympy.sign, sympy.floor, sympy.Min, sympy.Max)
#: sympy's printed names of whitelisted functions (``sp.sstr`` writes ``Abs(sin(t))`` into certificate
#: files), read as the whitelisted function they print; not listed in error messages.
SYMPY_NAMES: dict[str, str] = {"Abs": "abs", "Min": "min", "Max": "max"}

#: Named constants.
CONSTANTS: dict[str, sympy.Expr] = {"pi": sympy.pi, "e": sympy.E}

_BINARY_OPERATORS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}
_CHAIN_OPERATORS = (ast.Add, ast.Sub, ast.Mult, ast.Div)
_OPERATOR_SYMBOLS = {
    ast.FloorDiv: "//", ast.Mod: "%", ast.MatMult: "@", ast.LShift: "<<",
    ast.RShift: ">>", ast.BitOr: "|", ast.BitAnd: "&", ast.BitXor: "^",
    ast.Not: "not", ast.Invert: "~",
}
_NODE_NAMES = {
    "Lambda": "lambda expressions",
    "ListComp": "comprehensions", "SetComp": "comprehensions",
    "DictComp": "comprehensions", "GeneratorExp": "generator expressions",
    "Subscript": "subscripts ([...])", "Slice": "slices",
    "Compare": "comparisons", "BoolOp": "'and'/'or'",
    "IfExp": "conditional expressions (... if ... else ...)",
    "NamedExpr": "assignment expressions (:=)",
    "JoinedStr": "f-strings", "FormattedValue": "f-strings",
    "List": "lists", "Tuple": "tuples", "Dict": "dicts", "Set": "sets",
    "Starred": "starred arguments", "Await": "await expressions",
    "Yield": "yield expressions", "YieldFrom": "yield expressions",
}
_NON_FINITE = (sympy.zoo, sympy.nan, sympy.oo, -sympy.oo)


def _show(text: str, limit: int = 60) -> str:
    """``repr`` of ``text``, shortened for an error message."""
    return repr(text if len(text) <= limit else text[: limit - 3] + "...")


class _Builder:
    """Walks one parsed expression and builds the sympy expression (whitelist only)."""

    def __init__(self, source: str, key: str, variables: tuple[str, ...]):
        self.source = source
        self.key = key
        self.symbols = {name: sympy.Symbol(name, real=True) for name in variables}

    def fail(self, problem: str) -> ExpressionError:
        return ExpressionError(self.key, problem)

    # -- nodes ---------------------------------------------------------------------
    def build(self, node: ast.AST, depth: int = 0) -> sympy.Expr:
        if depth > MAX_DEPTH:
            raise self.fail(f"expression is nested more than {MAX_DEPTH} levels deep")
        if isinstance(node, ast.Constant):
            return self.literal(node)
        if isinstance(node, ast.Name):
            return self.name(node)
        if isinstance(node, ast.UnaryOp):
            if not isinstance(node.op, (ast.UAdd, ast.USub)):
                raise self.fail(f"operator {_OPERATOR_SYMBOLS.get(type(node.op), '?')!r} is not allowed")
            operand = self.build(node.operand, depth + 1)
            return self.checked(operand if isinstance(node.op, ast.UAdd) else -operand)
        if isinstance(node, ast.BinOp):
            return self.binary(node, depth)
        if isinstance(node, ast.Call):
            return self.call(node, depth)
        if isinstance(node, ast.Attribute):
            self.build(node.value, depth + 1)  # report a bad name inside first
            raise self.fail(f"attribute access ('.{node.attr}') is not allowed")
        what = _NODE_NAMES.get(type(node).__name__, f"{type(node).__name__} expressions")
        raise self.fail(f"{what} are not allowed")

    def literal(self, node: ast.Constant) -> sympy.Expr:
        value = node.value
        if isinstance(value, bool) or value is None or value is Ellipsis:
            raise self.fail(f"{value!r} is not allowed; only numbers")
        if isinstance(value, int):
            return self.checked(sympy.Integer(value))
        if isinstance(value, float):
            text = (ast.get_source_segment(self.source, node) or repr(value)).replace("_", "")
            exponent = re.search(r"[eE]([+-]?\d+)$", text)
            if math.isinf(value) or (exponent and abs(int(exponent.group(1))) > _MAX_LITERAL_EXPONENT):
                raise self.fail(f"numeric literal {text!r} is out of range")
            fraction = Fraction(text)
            return self.checked(sympy.Rational(fraction.numerator, fraction.denominator))
        if isinstance(value, complex):
            raise self.fail(f"complex number {value!r} is not allowed")
        if isinstance(value, (str, bytes)):
            raise self.fail(f"string literal {value!r} is not allowed")
        raise self.fail(f"literal {value!r} is not allowed")  # pragma: no cover

    def name(self, node: ast.Name) -> sympy.Expr:
        if node.id in self.symbols:
            return self.symbols[node.id]
        if node.id in CONSTANTS:
            return CONSTANTS[node.id]
        if node.id in FUNCTIONS:
            raise self.fail(f"'{node.id}' is a function; call it as {node.id}(...)")
        allowed = ", ".join([*self.symbols, *CONSTANTS])
        raise self.fail(f"'{node.id}' is not an allowed name; allowed names are {allowed}")

    def binary(self, node: ast.BinOp, depth: int) -> sympy.Expr:
        # Unroll left-associated chains (a + b - c * d ...) iteratively, so a long
        # flat sum is one nesting level rather than one level per term.
        chain = []
        while isinstance(node, ast.BinOp) and isinstance(node.op, _CHAIN_OPERATORS):
            chain.append(node)
            node = node.left
        if chain:
            result = self.build(node, depth + 1)
            for link in reversed(chain):
                result = self.apply(link.op, result, self.build(link.right, depth + 1))
            return result
        if not isinstance(node.op, ast.Pow):
            raise self.fail(f"operator {_OPERATOR_SYMBOLS.get(type(node.op), '?')!r} is not allowed")
        left = self.build(node.left, depth + 1)
        return self.apply(node.op, left, self.build(node.right, depth + 1))

    def apply(self, op: ast.operator, left: sympy.Expr, right: sympy.Expr) -> sympy.Expr:
        if isinstance(op, ast.Add):
            return self.checked(left + right)
        if isinstance(op, ast.Sub):
            return self.checked(left - right)
        if isinstance(op, ast.Mult):
            return self.checked(left * right)
        if isinstance(op, ast.Div):
            return self.checked(left / right)
        self.guard_power(left, right)
        return self.checked(left**right)

    def call(self, node: ast.Call, depth: int) -> sympy.Expr:
        if not isinstance(node.func, ast.Name):
            self.build(node.func, depth + 1)  # raises, naming what is wrong
            raise self.fail("only calls to whitelisted functions are allowed")  # pragma: no cover
        name = SYMPY_NAMES.get(node.func.id, node.func.id)
        if name not in FUNCTIONS:
            allowed = ", ".join(sorted(FUNCTIONS))
            raise self.fail(f"'{name}' is not an allowed name; allowed functions are {allowed}")
        if node.keywords:
            raise self.fail(f"keyword arguments are not allowed (in the call to {name})")
        if any(isinstance(arg, ast.Starred) for arg in node.args):
            raise self.fail(f"starred arguments are not allowed (in the call to {name})")
        function, arity = FUNCTIONS[name]
        count = len(node.args)
        if arity is None and count < 2:
            raise self.fail(f"{name}() takes at least 2 arguments, got {count}")
        if arity is not None and count != arity:
            plural = "" if arity == 1 else "s"
            raise self.fail(f"{name}() takes exactly {arity} argument{plural}, got {count}")
        args = [self.build(arg, depth + 1) for arg in node.args]
        if name == "exp":
            self.guard_exp(args[0])
        return self.checked(function(*args))

    # -- guards --------------------------------------------------------------------
    def checked(self, value: Any) -> sympy.Expr:
        """Reject non-finite and oversized intermediate results."""
        if value in _NON_FINITE or (isinstance(value, sympy.Basic) and value.has(*_NON_FINITE)):
            raise self.fail(f"{_show(self.source)} is not finite (division by zero or a singularity)")
        if isinstance(value, sympy.Rational) and max(abs(value.p).bit_length(), value.q.bit_length()) > _MAX_BITS:
            raise self.fail(f"a number in {_show(self.source)} is too large (more than {_MAX_BITS} bits)")
        return value

    def check_constants(self, result: sympy.Expr) -> None:
        """Every constant sub-expression of the result is at most ``MAX_MAGNITUDE`` in magnitude.

        Checked on the final expression (not on intermediate literals: ``"7507499999999999/5e15"``
        is 1.5), including inside larger constants (``(exp(9000) + 1)/exp(9000)`` overflows a float).
        """
        for node in sympy.preorder_traversal(result):
            if isinstance(node, sympy.Expr) and node.is_number and _magnitude(node) > MAX_MAGNITUDE:
                raise self.fail(f"a constant in {_show(self.source)} is too large ({_number_text(node)} exceeds "
                                f"{MAX_MAGNITUDE:g} in magnitude)")

    def guard_power(self, base: sympy.Expr, exponent: sympy.Expr) -> None:
        """Refuse powers whose exact value would be astronomically large."""
        if not isinstance(exponent, sympy.Rational) or abs(exponent) <= 2:
            return
        bits = max((max(abs(r.p).bit_length(), r.q.bit_length()) for r in base.atoms(sympy.Rational)
                    if abs(r) != 1), default=0)
        if bits * abs(float(exponent)) > _MAX_BITS or (bits == 0 and abs(exponent) > _MAX_BITS):
            raise self.fail(f"a power in {_show(self.source)} is too large")

    def guard_exp(self, argument: sympy.Expr) -> None:
        """``exp(k*log(b))`` evaluates to ``b**k``: refuse huge numeric terms."""
        for term in sympy.Add.make_args(argument):
            if term.is_number and abs(float(sympy.re(term.evalf(15)))) > _MAX_EXP_ARGUMENT:
                raise self.fail(f"the argument of exp in {_show(self.source)} is too large")


def _magnitude(value: sympy.Expr) -> float:
    """``|value|`` of a constant sympy expression as a float (``inf`` when it overflows a float)."""
    if isinstance(value, sympy.Rational):
        return abs(value.p) / value.q if abs(value.p) < 2**1000 else math.inf
    try:
        number = value.evalf(15)
        return float(abs(number)) if number.is_real is not False else float(abs(complex(number)))
    except (TypeError, ValueError, OverflowError):
        return math.inf


def _number_text(value: sympy.Expr) -> str:
    """A short rendering of a constant for an error message (``1e+300``, ``exp(9000)``)."""
    size = _magnitude(value)
    if isinstance(value, sympy.Rational) and math.isfinite(size):
        return f"{float(value):.3g}"
    return _show(str(value), 30)


def parse_expression(text: str, *, key: str, variables: tuple[str, ...] = ("t",)) -> sympy.Expr:
    """Parse a user expression with a strict whitelist (no ``eval``).

    Parameters
    ----------
    text : str
        The expression, e.g. ``"3*sin(t)"``.  ``^`` is read as power: every ``^``
        is replaced by ``**`` before parsing.
    key : str
        Dotted name of the entry being parsed (e.g. ``"reference.w0"``); every error
        message starts with it.
    variables : tuple of str
        Names allowed as variables; each becomes ``sympy.Symbol(name, real=True)``
        (``"t"`` becomes :data:`T`).

    Returns
    -------
    sympy.Expr
        The exact expression: float literals become rationals (``"0.5*t"`` is ``t/2``).

    Raises
    ------
    ExpressionError
        Empty, too long (> :data:`MAX_LENGTH` characters), too deeply nested
        (> :data:`MAX_DEPTH`), a syntax error, anything outside the whitelist, a
        non-finite result (``"1/0"``) or an evidently non-real one (``"sqrt(-1)"``).
    """
    for name in variables:
        if not name.isidentifier() or name in CONSTANTS or name in FUNCTIONS:
            raise ValueError(f"invalid variable name {name!r}")
    if not isinstance(text, str):
        raise ExpressionError(key, f"expected an expression string, got {type(text).__name__}")
    if not text.strip():
        raise ExpressionError(key, "empty expression")
    if len(text) > MAX_LENGTH:
        raise ExpressionError(key, f"expression is longer than {MAX_LENGTH} characters")
    source = text.replace("^", "**").strip()
    try:
        tree = ast.parse(source, mode="eval")
    except SyntaxError as err:
        where = f" (column {err.offset})" if err.offset else ""
        raise ExpressionError(key, f"invalid syntax in {_show(text)}: {err.msg}{where}") from None
    except (ValueError, RecursionError, MemoryError) as err:
        raise ExpressionError(key, f"cannot parse {_show(text)}: {err}") from None
    builder = _Builder(source, key, tuple(variables))
    try:
        result = builder.build(tree.body)
        builder.check_constants(result)
    except ExpressionError:
        raise
    except (TypeError, ValueError, ArithmeticError, RecursionError) as err:
        raise ExpressionError(key, f"cannot evaluate {_show(text)}: {err}") from None
    if not isinstance(result, sympy.Expr):  # pragma: no cover - whitelist yields Expr
        raise ExpressionError(key, f"{_show(text)} is not a numeric expression")
    if result.is_real is False:
        raise ExpressionError(key, f"{_show(text)} is not real (it is {result})")
    return result


def parse_constant(value: Any, *, key: str) -> sympy.Expr:
    """Exact real constant from a number or a constant expression string.

    Parameters
    ----------
    value : int, float, str or sympy number
        ``int`` (not ``bool``), finite ``float`` (converted exactly from its
        ``repr``, so ``0.866`` is ``433/500``), a variable-free expression string
        such as ``"sqrt(3)/2"``, or a real sympy number.
    key : str
        Dotted name used in error messages.

    Raises
    ------
    SpecError
        NaN, infinity, booleans, other types, or a non-real / non-finite value.
    """
    if isinstance(value, bool) or type(value).__name__ == "bool_":
        raise SpecError(key, f"expected a number, got a boolean ({value!r})")
    if isinstance(value, numbers.Integral):
        if abs(value) > MAX_MAGNITUDE:
            raise SpecError(key, f"{_show(str(value), 30)} exceeds {MAX_MAGNITUDE:g} in magnitude")
        return sympy.Integer(int(value))
    if isinstance(value, numbers.Real) and not isinstance(value, sympy.Basic):
        number = float(value)
        if not math.isfinite(number):
            raise SpecError(key, f"expected a finite number, got {number!r}")
        if abs(number) > MAX_MAGNITUDE:
            raise SpecError(key, f"{number!r} exceeds {MAX_MAGNITUDE:g} in magnitude")
        return sympy.Rational(repr(number))
    if isinstance(value, str):
        result = parse_expression(value, key=key, variables=())
    elif isinstance(value, sympy.Expr) and value.is_number:
        result = value
    else:
        raise SpecError(key, f"expected a number or a constant expression string, got {_describe(value)}")
    try:
        number = complex(result.evalf(30))
    except (TypeError, ValueError) as err:  # pragma: no cover - defensive
        raise SpecError(key, f"{result} is not a number: {err}") from None
    if not (math.isfinite(number.real) and math.isfinite(number.imag)):
        raise SpecError(key, f"expected a finite number, got {_show(str(result))} (too large for a float)")
    if abs(number) > MAX_MAGNITUDE:
        raise SpecError(key, f"{_show(str(result))} exceeds {MAX_MAGNITUDE:g} in magnitude")
    if result.is_real is False or number.imag != 0:
        raise SpecError(key, f"expected a real number, got {_show(str(result))}")
    return result


def _describe(value: Any) -> str:
    """Short description of a wrong-typed value for an error message."""
    if isinstance(value, (list, tuple)):
        return "a list"
    if isinstance(value, dict):
        return "a table"
    return f"{value!r} ({type(value).__name__})"


# -- what every layer supports ---------------------------------------------------------------
def numeric_obstacle(expr: sympy.Basic) -> str | None:
    """The first part of ``expr`` that the numeric layer cannot evaluate, described; None if all can.

    Accepted: symbols, finite real numbers, ``pi``, ``E``, ``+``, ``*``, powers with a rational
    exponent and the functions :data:`NUMERIC_FUNCTIONS`; e.g. ``Derivative(floor(t), t)``,
    ``DiracDelta`` (the derivative of ``sign``), ``Heaviside`` (of ``min``/``max``) and ``t**t``
    are obstacles.  The same rules as :func:`formation_verify.numeric.translate.to_casadi`.
    """
    stack = [sympy.sympify(expr)]
    while stack:
        e = stack.pop()
        if e.is_Symbol or e is sympy.pi or e is sympy.E:
            continue
        if e.is_Number:
            if not (e.is_Rational or e.is_Float) or not e.is_finite:
                return f"the number {e}"
            continue
        if isinstance(e, (sympy.Add, sympy.Mul)):
            stack.extend(e.args)
        elif isinstance(e, sympy.Pow):
            if not e.exp.is_Rational:
                return f"the power {_show(str(e), 40)} (only constant rational exponents; write exp(...) instead)"
            stack.append(e.base)
        elif type(e) in NUMERIC_FUNCTIONS:
            stack.extend(e.args)
        else:
            return f"{type(e).__name__} (in {_show(str(e), 40)})"
    return None


def reference_degree(expr: sympy.Expr, t: sympy.Symbol = T) -> int:
    """Polynomial degree of ``expr`` in t and its oscillations: Add max, Mul sum, power times exponent.

    A function of a t-dependent argument counts at least 1 (``sin(t)**4`` has degree 4,
    ``t**2 sin(t)`` degree 3); constants count 0.
    """
    if not expr.has(t):
        return 0
    if expr.is_Symbol:
        return 1
    if isinstance(expr, sympy.Add):
        return max(reference_degree(a, t) for a in expr.args)
    if isinstance(expr, sympy.Mul):
        return sum(reference_degree(a, t) for a in expr.args)
    if isinstance(expr, sympy.Pow) and expr.exp.is_Rational and not expr.exp.has(t):
        return math.ceil(abs(expr.exp)) * reference_degree(expr.base, t)
    return max([1] + [reference_degree(a, t) for a in expr.args])


def _call_nesting(expr: sympy.Expr, t: sympy.Symbol) -> int:
    if not expr.has(t) or not expr.args:
        return 0
    inner = max(_call_nesting(a, t) for a in expr.args)
    return inner + (1 if isinstance(expr, sympy.Function) else 0)


def check_reference(expr: sympy.Expr, *, key: str, t: sympy.Symbol = T) -> sympy.Expr:
    """Refuse a reference velocity that some layer cannot handle (documented limits, README).

    * every nonzero number in it has magnitude in ``[1/MAX_REFERENCE_NUMBER, MAX_REFERENCE_NUMBER]``
      (``sin(1e300 t)``, ``sin(1e-300 t)`` are refused);
    * degree (:func:`reference_degree`) at most ``MAX_REFERENCE_DEGREE``; calls of t-dependent
      arguments nested at most ``MAX_REFERENCE_CALL_NESTING`` deep;
    * the expression and its time derivative translate to the numeric layer
      (:func:`numeric_obstacle`): ``floor``/``sign``/``min``/``max`` of t, ``t**t`` are refused.

    Returns ``expr``; raises :class:`ExpressionError` naming ``key``.
    """
    low, high = 1 / MAX_REFERENCE_NUMBER, MAX_REFERENCE_NUMBER
    for number in expr.atoms(sympy.Number):
        if number != 0 and not low <= _magnitude(number) <= high:
            raise ExpressionError(key, f"the number {_number_text(number)} is out of range: nonzero numbers in a "
                                       f"reference have magnitude between {low:g} and {high:g}")
    degree = reference_degree(expr, t)
    if degree > MAX_REFERENCE_DEGREE:
        raise ExpressionError(key, f"degree {degree} in t and its oscillations exceeds the limit "
                                   f"{MAX_REFERENCE_DEGREE} (e.g. sin(t)**{MAX_REFERENCE_DEGREE} is the largest power)")
    nesting = _call_nesting(expr, t)
    if nesting > MAX_REFERENCE_CALL_NESTING:
        raise ExpressionError(key, f"function calls of t are nested {nesting} deep; the limit is "
                                   f"{MAX_REFERENCE_CALL_NESTING}")
    obstacle = numeric_obstacle(expr)
    if obstacle is not None:
        raise ExpressionError(key, f"it contains {obstacle}, which the numeric layer cannot evaluate")
    obstacle = numeric_obstacle(sympy.diff(expr, t))
    if obstacle is not None:
        raise ExpressionError(key, f"its time derivative contains {obstacle}, which the numeric layer cannot "
                                   "evaluate (floor, sign, min and max of t-dependent arguments are not supported "
                                   "in references)")
    return expr
