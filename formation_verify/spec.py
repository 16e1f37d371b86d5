"""Validated problem specification: model, reference, gains and formation tree.

A :class:`Spec` describes one closed loop of Dasdemir & Loria (2014): ``n``
unicycles, kinematic (1) with the controller (15) or force-controlled (22) with the
controller (26), tracking a virtual reference vehicle R0 with velocities
``v_0(t), w_0(t)``, in a leader-follower spanning tree rooted at R0 whose offsets
define the formation errors (13).

Every class validates itself in ``__post_init__`` and raises
:class:`~formation_verify.errors.SpecError` whose one-line message names the
offending key.  :func:`load_spec` reads a TOML file, :func:`spec_from_dict` a parsed
table, :func:`paper_spec` returns the set-up of the paper's Section 4.
"""
from __future__ import annotations

import copy
import numbers
import sys
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping, Sequence

import numpy as np
import sympy

from formation_verify import tree
from formation_verify.defaults import (MAX_CONFIG_BYTES, MAX_INTEGER, MAX_LIST_LENGTH, MAX_MAGNITUDE, MAX_NESTING,
                                       MAX_ROBOTS)
from formation_verify.errors import SpecError
from formation_verify.expr import check_reference, parse_constant, parse_expression
from formation_verify.models import KINEMATIC, get_model

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = [
    "OPTIONAL_SECTIONS",
    "TOP_LEVEL_KEYS",
    "MAX_ROBOTS",
    "PAPER_TRIANGLE_OFFSETS",
    "PAPER_LINE_OFFSETS",
    "Formation",
    "Gains",
    "Reference",
    "Spec",
    "spec_from_dict",
    "load_spec",
    "paper_spec",
    "chain_spec",
    "number_option",
]

#: Model of a config that names none: the kinematic loop (1) + (15).
DEFAULT_MODEL = KINEMATIC.name
#: Optional top-level sections kept verbatim in :attr:`Spec.extra` for later features.
OPTIONAL_SECTIONS = ("simulation", "disturbance", "certify", "schedule", "limits")
#: Every accepted top-level key of a spec file.
TOP_LEVEL_KEYS = ("model", "robots", "reference", "gains", "formation") + OPTIONAL_SECTIONS

_DEFAULT_ROBOTS = 5
_DEFAULT_REFERENCE = {"v0": "15", "w0": "3"}

_Offset = tuple[sympy.Expr, sympy.Expr, sympy.Expr]
_ZERO = sympy.Integer(0)
_HALF = sympy.Rational(1, 2)
_SQRT3_2 = sympy.sqrt(3) / 2

#: Section 4 triangle (t < 70 s), rows (dx, dy, dth) of robots 1..5 as in (13).
PAPER_TRIANGLE_OFFSETS: tuple[_Offset, ...] = (
    (_ZERO, _ZERO, _ZERO),
    (_SQRT3_2, _HALF, _ZERO),
    (_ZERO, sympy.Integer(-1), _ZERO),
    (_SQRT3_2, -_HALF, _ZERO),
    (_ZERO, sympy.Integer(2), _ZERO),
)
#: Section 4 line (from t = 70 s), rows (dx, dy, dth) of robots 1..5 as in (13).
PAPER_LINE_OFFSETS: tuple[_Offset, ...] = tuple(
    tuple(sympy.Integer(v) for v in row)  # type: ignore[misc]
    for row in ((0, 0, 0), (0, 1, 0), (0, -2, 0), (0, 3, 0), (0, -4, 0))
)


# -- helpers -------------------------------------------------------------------------
def _got(value: Any) -> str:
    """Describe a wrong-typed user value for an error message."""
    if isinstance(value, (list, tuple)):
        return "a list"
    if isinstance(value, Mapping):
        return "a table"
    if isinstance(value, (str, bool, int, float)):
        return repr(value)
    return f"a {type(value).__name__}"


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _is_list(value: Any) -> bool:
    return isinstance(value, (list, tuple))


def _positive_int(value: Any, key: str) -> int:
    if not _is_int(value) or value < 1:
        raise SpecError(key, f"expected a positive integer, got {_got(value)}")
    if value > MAX_ROBOTS:
        raise SpecError(key, f"at most {MAX_ROBOTS} robots are supported, got {value}")
    return int(value)


#: Values already read by :func:`_constant` (bounded: a set-up repeats a few values many times).
_CONSTANTS: dict[tuple, sympy.Expr] = {}
_CONSTANTS_MAX = 4096


def _constant(value: Any, key: str) -> sympy.Expr:
    """:func:`~formation_verify.expr.parse_constant`, memoized on the value (a 10 000-robot table repeats a few).

    Only values whose parse depends on nothing but their type and text are memoized (``int``,
    ``float`` by ``repr``, short ``str``, sympy numbers); only successful parses are stored, so
    a rejected value is always reported under its own key.
    """
    kind = type(value)
    if kind is float:
        tag: tuple | None = (kind, repr(value))
    elif kind is int or (kind is str and len(value) <= 64) or isinstance(value, sympy.Number):
        tag = (kind, value)
    else:
        tag = None
    if tag is not None:
        hit = _CONSTANTS.get(tag)
        if hit is not None:
            return hit
    number = parse_constant(value, key=key)
    if tag is not None and len(_CONSTANTS) < _CONSTANTS_MAX:
        _CONSTANTS[tag] = number
    return number


def _exact_gain(value: Any, key: str) -> sympy.Expr:
    """A gain as an exact rational (``2``, ``0.5``, ``"3/2"``); ``sqrt(2)``, ``exp(1)`` are refused.

    The certificates are re-checked in exact rational arithmetic, so gains must be rationals.
    """
    number = _constant(value, key)
    if not number.is_Rational:
        raise SpecError(key, f"expected an exact rational number (an integer, a decimal or a fraction such as "
                             f"\"3/2\"), got {_got(value) if not isinstance(value, sympy.Basic) else value}")
    return number


def number_option(value: Any, key: str, *, positive: bool, state_range: bool = False) -> sympy.Rational:
    """An optional section's number (``[certify]``, ``[limits]``, their command-line overrides), read exactly.

    ``value`` must be an ``int``, ``float`` or ``str`` (not a ``bool``) that reads as a rational,
    positive (``positive``) or non-negative, at most ``MAX_MAGNITUDE``; otherwise ``SpecError(key)``.
    The messages name what failed (``expected a number``, ``expected a positive number``, ``... exceeds``);
    with ``state_range`` every message states the whole accepted range instead
    (``expected a positive number[ at most ...], got ...``, the ``[limits]`` wording).
    """
    kind = "positive" if positive else "non-negative"
    wanted = f"a {kind} number" if state_range else "a number"
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise SpecError(key, f"expected {wanted}, got {value!r}")
    try:
        q = sympy.Rational(str(value))
    except (TypeError, ValueError, ZeroDivisionError):
        raise SpecError(key, f"expected {wanted}, got {value!r}") from None
    below = q <= 0 if positive else q < 0
    if state_range:
        if below or q > MAX_MAGNITUDE:
            raise SpecError(key, f"expected a {kind} number at most {MAX_MAGNITUDE:g}, got {value!r}")
        return q
    if below:
        raise SpecError(key, f"expected a {kind} number, got {value!r}")
    if q > MAX_MAGNITUDE:
        raise SpecError(key, f"{value!r} exceeds {MAX_MAGNITUDE:g}")
    return q


def _check_limits(data: Any, source: str) -> None:
    """Documented size limits of a parsed set-up (defaults.py, "input limits"), with the dotted key.

    Nesting depth <= MAX_NESTING, lists <= MAX_LIST_LENGTH entries, integers <= MAX_INTEGER and
    floats <= MAX_MAGNITUDE in magnitude.  Iterative, so a deep input cannot exhaust the stack.
    """
    stack: list[tuple[Any, str, int]] = [(data, "", 0)]
    while stack:
        value, key, depth = stack.pop()
        where = key or source
        if depth > MAX_NESTING:
            raise SpecError(where, f"tables and lists are nested more than {MAX_NESTING} levels deep")
        if isinstance(value, Mapping):
            stack.extend((v, f"{key}.{k}" if key else str(k), depth + 1) for k, v in value.items())
        elif _is_list(value):
            if len(value) > MAX_LIST_LENGTH:
                raise SpecError(where, f"a list of {len(value)} entries exceeds the limit of {MAX_LIST_LENGTH}")
            stack.extend((v, f"{key}[{k}]", depth + 1) for k, v in enumerate(value))
        elif _is_int(value) and abs(value) > MAX_INTEGER:
            raise SpecError(where, f"integer with {len(str(abs(value)))} digits exceeds the limit {MAX_INTEGER}")
        elif isinstance(value, float) and value == value and abs(value) != float("inf") and abs(value) > MAX_MAGNITUDE:
            raise SpecError(where, f"{value!r} exceeds {MAX_MAGNITUDE:g} in magnitude")


def _check_model(model: Any, key: str = "model") -> str:
    """A registered model's name (a :class:`RobotModel` gives its name); SpecError naming ``key`` otherwise."""
    return get_model(model, key).name


def _model_gains(model: str) -> tuple[tuple[str, ...], Mapping[str, int]]:
    """(required gains, optional parameters with defaults) of a registered model."""
    decl = get_model(model)
    return tuple(decl.gains), decl.parameters


def _check_keys(table: Mapping[str, Any], allowed: Sequence[str], prefix: str, what: str = "key") -> None:
    for name in table:
        if name not in allowed:
            raise SpecError(f"{prefix}{name}", f"unknown {what}; expected one of {', '.join(allowed)}")


def _robots(count: int) -> str:
    return f"{count} robot" if count == 1 else f"{count} robots"


def _normalize_formation(leaders: Any, offsets: Any, key: str) -> tuple[tuple[int, ...], tuple[_Offset, ...]]:
    """Validate raw leader indices and offset rows; return them as exact tuples."""
    if not _is_list(leaders):
        raise SpecError(f"{key}.leaders", f"expected a list of leader indices, got {_got(leaders)}")
    n = len(leaders)
    if n == 0:
        raise SpecError(f"{key}.leaders", "expected at least one robot, got an empty list")
    if n > MAX_ROBOTS:
        raise SpecError(f"{key}.leaders", f"at most {MAX_ROBOTS} robots are supported, got {n}")
    for k, leader in enumerate(leaders):
        where, robot = f"{key}.leaders[{k}]", k + 1
        if not _is_int(leader):
            raise SpecError(where, f"expected an integer leader index, got {_got(leader)}")
        if leader > n:
            raise SpecError(where, f"robot {robot} names leader {leader}, but there are only {_robots(n)}")
        if leader < 0:
            raise SpecError(where, f"robot {robot} names leader {leader}; a leader is 0 (R0) or a robot 1..{n}")
        if leader == robot:
            raise SpecError(where, f"robot {robot} names itself as its leader")
    leaders = tuple(int(v) for v in leaders)
    _check_tree(leaders, key)
    if not _is_list(offsets):
        raise SpecError(f"{key}.offsets", f"expected a list of [dx, dy, dth] rows, got {_got(offsets)}")
    if len(offsets) != n:
        raise SpecError(f"{key}.offsets", f"expected {n} rows, one per robot as in {key}.leaders, got {len(offsets)}")
    rows = []
    for k, row in enumerate(offsets):
        if not _is_list(row) or len(row) != 3:
            size = f"{len(row)} values" if _is_list(row) else _got(row)
            raise SpecError(f"{key}.offsets[{k}]", f"expected [dx, dy, dth], got {size}")
        rows.append(tuple(_constant(v, f"{key}.offsets[{k}][{j}]") for j, v in enumerate(row)))
    return leaders, tuple(rows)  # type: ignore[return-value]


def _check_tree(leaders: tuple[int, ...], key: str) -> None:
    """Every robot must reach R0 by following leaders (no cycle): one tree rooted at R0."""
    state = [0] * (len(leaders) + 1)  # 0 unseen, 1 on the current walk, 2 reaches R0
    state[0] = 2
    for start in range(1, len(leaders) + 1):
        walk, robot = [], start
        while state[robot] == 0:
            state[robot] = 1
            walk.append(robot)
            robot = leaders[robot - 1]
        if state[robot] == 1:
            cycle = sorted(walk[walk.index(robot):])
            raise SpecError(f"{key}.leaders",
                            f"robots {', '.join(map(str, cycle))} form a cycle and never reach R0")
        for visited in walk:
            state[visited] = 2


# -- formation -----------------------------------------------------------------------
class _MemoHash:
    """Mixin of the large frozen set-up records (:class:`Formation`, :class:`Gains`): the hash, a walk over every
    exact number (5000 sympy numbers for a 1000-robot chain, 2.5 ms, paid by each cache lookup keyed on a
    Spec), is computed once per object.  Immutable objects, so the memo stays right; it is not pickled (the
    hash of a str differs between processes, so a hash made here must not reach a Dask worker)."""

    def _memo_hash(self, compute: Any) -> int:
        h = self.__dict__.get("_hash_memo")
        if h is None:
            h = compute()
            object.__setattr__(self, "_hash_memo", h)
        return h

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state.pop("_hash_memo", None)
        return state


@dataclass(frozen=True)
class Formation(_MemoHash):
    """Leader-follower spanning tree rooted at the reference R0, with offsets.

    Robot ``i`` (1-based) follows ``leaders[i-1]`` (0 is the virtual reference R0)
    and its formation errors are those of eq. (13) with the offset
    ``offsets[i-1] = (dx, dy, dth)`` from its leader ``l``::

        p_ix = x_l - x_i - dx,   p_iy = y_l - y_i - dy,   p_ith = th_l - th_i - dth

    The paper's chain is ``leaders = (0, 1, ..., n-1)``; a leader may also have
    several followers.

    Parameters
    ----------
    leaders : tuple of int
        Leader of each robot, in ``0..n``; no self-leader, no cycle.
    offsets : tuple of (dx, dy, dth)
        Exact offsets (numbers or constant expression strings are converted with
        :func:`~formation_verify.expr.parse_constant`).
    """

    leaders: tuple[int, ...]
    offsets: tuple[_Offset, ...]
    _children: tuple[tuple[int, ...], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        leaders, offsets = _normalize_formation(self.leaders, self.offsets, "formation")
        object.__setattr__(self, "leaders", leaders)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "_children", tree.children(leaders))

    def __hash__(self) -> int:  # the generated hash's fields (leaders, offsets), memoized (_MemoHash)
        return self._memo_hash(lambda: hash((self.leaders, self.offsets)))

    @property
    def n(self) -> int:
        """Number of robots."""
        return len(self.leaders)

    def _index(self, i: int, *, root: bool = False) -> int:
        low = 0 if root else 1
        if not _is_int(i) or not low <= i <= self.n:
            raise ValueError(f"robot index must be an integer in {low}..{self.n}, got {i!r}")
        return int(i)

    def leader(self, i: int) -> int:
        """Leader of robot ``i`` (1-based); 0 is the reference R0."""
        return self.leaders[self._index(i) - 1]

    def followers(self, i: int) -> tuple[int, ...]:
        """Robots whose leader is ``i`` (``i = 0`` gives the children of R0), ascending."""
        return self._children[self._index(i, root=True)]

    def path_to_root(self, i: int) -> tuple[int, ...]:
        """Robots from R0's child down to ``i`` (chain: ``(1, 2, ..., i)``; ``i = 0``: ``()``)."""
        return tree.path_to_root(self.leaders, self._index(i, root=True))

    def depth(self, i: int) -> int:
        """Number of edges from R0 to robot ``i`` (R0 itself has depth 0)."""
        return len(self.path_to_root(i))

    @property
    def order(self) -> tuple[int, ...]:
        """All robots in a topological (breadth-first) order: leaders before followers."""
        return tree.breadth_first(self.leaders)

    @property
    def levels(self) -> tuple[tuple[int, ...], ...]:
        """Robots grouped by depth in the tree (depth 1 first), ascending within a level."""
        return tree.levels(self.leaders)

    def offset(self, i: int) -> _Offset:
        """Exact offset ``(dx, dy, dth)`` of robot ``i`` from its leader, eq. (13)."""
        return self.offsets[self._index(i) - 1]

    @property
    def offsets_float(self) -> np.ndarray:
        """Offsets as a new float array of shape ``(n, 3)``."""
        return np.array([[float(v) for v in row] for row in self.offsets], dtype=float)

    @property
    def has_heading_offsets(self) -> bool:
        """Whether any robot has a non-zero heading offset ``dth``."""
        return any(row[2] != 0 for row in self.offsets)

    @classmethod
    def chain(cls, n: int, offsets: Sequence[Sequence[Any]] | None = None) -> Formation:
        """The paper's chain R0 -> R1 -> ... -> Rn (zero offsets unless given)."""
        n = _positive_int(n, "robots")
        if offsets is None:
            offsets = [(_ZERO, _ZERO, _ZERO)] * n
        return cls(tuple(range(n)), offsets)  # type: ignore[arg-type]

    @classmethod
    def from_lists(cls, leaders: Any, offsets: Any, key: str = "formation") -> Formation:
        """Build from raw user lists, naming ``key`` (e.g. ``formation.leaders[3]``) in errors."""
        leaders, offsets = _normalize_formation(leaders, offsets, key)
        return cls(leaders, offsets)


# -- gains ---------------------------------------------------------------------------
@dataclass(frozen=True, repr=False)
class Gains(_MemoHash):
    """Per-robot controller gains (exact sympy numbers).

    Kinematic model: ``c1``, ``c2`` of (15).  Dynamic model: ``c3``..``c6`` of (26)
    and the mass ``m`` and inertia ``j`` of (22d-e).  Non-positive gains are kept:
    the checkers report them as failed hypotheses (see :meth:`positive`).

    Parameters
    ----------
    values : mapping of str to tuple
        One value per robot for each gain name.
    n : int
        Number of robots.
    """

    values: Mapping[str, tuple[sympy.Expr, ...]]
    n: int

    def __post_init__(self) -> None:
        n = _positive_int(self.n, "robots")
        if not isinstance(self.values, Mapping):
            raise SpecError("gains", f"expected a mapping of gain names, got {_got(self.values)}")
        table = {}
        for name, row in self.values.items():
            key = f"gains.{name}"
            if not isinstance(name, str) or not name.isidentifier():
                raise SpecError("gains", f"invalid gain name {name!r}")
            if not _is_list(row) or len(row) != n:
                raise SpecError(key, f"expected {n} values (one per robot), got "
                                     f"{len(row) if _is_list(row) else _got(row)}")
            table[name] = tuple(_exact_gain(v, f"{key}[{k}]") for k, v in enumerate(row))
        object.__setattr__(self, "n", n)
        object.__setattr__(self, "values", MappingProxyType(table))

    def __hash__(self) -> int:
        return self._memo_hash(lambda: hash((tuple(self.values.items()), self.n)))

    def __repr__(self) -> str:
        return f"Gains({dict(self.values)!r}, n={self.n})"

    @classmethod
    def from_user(cls, raw: Any, n: int, model: str, key: str = "gains") -> Gains:
        """Validate a raw ``[gains]`` table: each value a scalar (every robot) or a list of ``n``.

        Values are exact rationals: integers, decimals, or constant expression strings that
        are rational (``"3/2"``); ``"sqrt(2)"`` is refused (certificates are re-checked in
        exact rational arithmetic).  Unknown names, wrong list lengths, NaN, infinity and
        booleans raise :class:`SpecError`.
        """
        model = _check_model(model)
        n = _positive_int(n, "robots")
        required, optional = _model_gains(model)
        allowed = required + tuple(optional)
        if not isinstance(raw, Mapping):
            raise SpecError(key, f"expected a table of gains, got {_got(raw)}")
        _check_keys(raw, allowed, f"{key}.", "gain")
        for name in required:
            if name not in raw:
                raise SpecError(f"{key}.{name}", f"missing; the {model} model needs {', '.join(required)}")
        table = {}
        for name in allowed:
            value = raw.get(name, optional.get(name))
            where = f"{key}.{name}"
            if _is_list(value):
                if len(value) != n:
                    raise SpecError(where, f"expected {n} values (one per robot), got {len(value)}")
                table[name] = tuple(_exact_gain(v, f"{where}[{k}]") for k, v in enumerate(value))
            else:
                table[name] = (_exact_gain(value, where),) * n
        return cls(table, n)

    @property
    def names(self) -> tuple[str, ...]:
        """Gain names, in definition order."""
        return tuple(self.values)

    def __getitem__(self, name: str) -> tuple[sympy.Expr, ...]:
        try:
            return self.values[name]
        except KeyError:
            raise KeyError(f"no gain {name!r}; have {', '.join(self.names)}") from None

    def __contains__(self, name: object) -> bool:
        return name in self.values

    def of(self, name: str, i: int) -> sympy.Expr:
        """Gain ``name`` of robot ``i`` (1-based)."""
        if not _is_int(i) or not 1 <= i <= self.n:
            raise ValueError(f"robot index must be an integer in 1..{self.n}, got {i!r}")
        return self[name][i - 1]

    def floats(self, name: str) -> np.ndarray:
        """Gain ``name`` of every robot as a float array of shape ``(n,)``."""
        return np.array([float(v) for v in self[name]], dtype=float)

    def positive(self, name: str) -> bool:
        """Whether gain ``name`` is strictly positive for every robot."""
        return all(v.is_positive if v.is_positive is not None else float(v) > 0 for v in self[name])


# -- reference -----------------------------------------------------------------------
def _reference_text(value: Any, key: str) -> str:
    if isinstance(value, str):
        return value
    if _is_int(value):
        return str(int(value))
    if isinstance(value, float) and not isinstance(value, bool):
        parse_constant(value, key=key)  # rejects NaN and infinity
        return repr(value)  # parse_expression reads "0.1" exactly as 1/10
    raise SpecError(key, f"expected an expression string or a number, got {_got(value)}")


@dataclass(frozen=True)
class Reference:
    """Velocities ``v_0(t)``, ``w_0(t)`` of the virtual reference vehicle R0, eq. (1).

    Parameters
    ----------
    v0, w0 : str
        Whitelisted expressions in ``t`` (numbers are accepted and kept as text).
        Parsed by :func:`~formation_verify.expr.parse_expression` into
        :attr:`v0_expr` and :attr:`w0_expr` (sympy, in :data:`~formation_verify.expr.T`).
    """

    v0: str
    w0: str
    v0_expr: sympy.Expr = field(init=False, repr=False, compare=False)
    w0_expr: sympy.Expr = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("v0", "w0"):
            key = f"reference.{name}"
            text = _reference_text(getattr(self, name), key)
            object.__setattr__(self, name, text)
            object.__setattr__(self, f"{name}_expr", check_reference(parse_expression(text, key=key), key=key))

    def as_dict(self) -> dict[str, str]:
        """Source text of both velocities, ``{"v0": ..., "w0": ...}``."""
        return {"v0": self.v0, "w0": self.w0}


# -- spec ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Spec:
    """A complete, validated problem: closed loop, reference, gains and formation.

    Parameters
    ----------
    model : str
        A registered model's name (:func:`formation_verify.models.model_names`): the paper's
        (1) with controller (15), or (22) with controller (26), or a user's model.
    robots : int
        Number of robots; must equal ``formation.n`` and ``gains.n``.
    reference : Reference
    gains : Gains
        Must hold the model's gains (``RobotModel.gains``); its parameters (e.g. the dynamic
        model's ``m``, ``j``) are filled in with their defaults when absent.
    formation : Formation
    source : str
        Where the spec came from (a file path, ``"<dict>"``, ``"paper"`` ...).
    extra : mapping
        Optional sections named in :data:`OPTIONAL_SECTIONS`, kept as plain dicts
        (deep-copied) and not validated here.
    """

    model: str
    robots: int
    reference: Reference
    gains: Gains
    formation: Formation
    source: str = "<python>"
    extra: Mapping[str, Any] = field(default_factory=dict, hash=False)

    def __post_init__(self) -> None:
        model = _check_model(self.model)
        robots = _positive_int(self.robots, "robots")
        for name, kind in (("reference", Reference), ("gains", Gains), ("formation", Formation)):
            if not isinstance(getattr(self, name), kind):
                raise SpecError(name, f"expected a {kind.__name__}, got {_got(getattr(self, name))}")
        if self.formation.n != robots:
            raise SpecError("robots", f"robots = {robots} but formation.leaders lists {_robots(self.formation.n)}")
        if self.gains.n != robots:
            raise SpecError("gains", f"gains are given for {_robots(self.gains.n)} but robots = {robots}")
        required, optional = _model_gains(model)
        _check_keys(self.gains.values, required + tuple(optional), "gains.", f"gain of the {model} model")
        for name in required:
            if name not in self.gains:
                raise SpecError(f"gains.{name}", f"missing; the {model} model needs {', '.join(required)}")
        if any(name not in self.gains for name in optional):
            values = dict(self.gains.values)
            for name, default in optional.items():
                values.setdefault(name, (sympy.Integer(default),) * robots)
            object.__setattr__(self, "gains", Gains(values, robots))
        if not isinstance(self.extra, Mapping):
            raise SpecError("extra", f"expected a mapping of optional sections, got {_got(self.extra)}")
        extra = {}
        for name, section in self.extra.items():
            if name not in OPTIONAL_SECTIONS:
                raise SpecError(str(name), f"unknown top-level key; expected one of {', '.join(TOP_LEVEL_KEYS)}")
            if not isinstance(section, Mapping):
                raise SpecError(name, f"expected a table, got {_got(section)}")
            extra[name] = copy.deepcopy(dict(section))
        object.__setattr__(self, "robots", robots)
        object.__setattr__(self, "extra", extra)


def _formation_from_dict(raw: Any, robots: int | None) -> Formation:
    if raw is None:
        return Formation.chain(robots or _DEFAULT_ROBOTS)
    if not isinstance(raw, Mapping):
        raise SpecError("formation", f"expected a table with leaders and offsets, got {_got(raw)}")
    _check_keys(raw, ("leaders", "offsets"), "formation.")
    leaders, offsets = raw.get("leaders"), raw.get("offsets")
    for name, rows in (("leaders", leaders), ("offsets", offsets)):
        if robots is not None and _is_list(rows) and len(rows) != robots:
            raise SpecError("robots", f"robots = {robots} but formation.{name} lists {_robots(len(rows))}")
    n = next((len(rows) for rows in (leaders, offsets) if _is_list(rows)), robots or _DEFAULT_ROBOTS)
    if leaders is None:
        leaders = list(range(n))
    if offsets is None:
        offsets = [[0, 0, 0]] * n
    return Formation.from_lists(leaders, offsets, key="formation")


def _reference_from_dict(raw: Any) -> Reference:
    if raw is None:
        return Reference(**_DEFAULT_REFERENCE)
    if not isinstance(raw, Mapping):
        raise SpecError("reference", f"expected a table with v0 and w0, got {_got(raw)}")
    _check_keys(raw, ("v0", "w0"), "reference.")
    return Reference(raw.get("v0", _DEFAULT_REFERENCE["v0"]), raw.get("w0", _DEFAULT_REFERENCE["w0"]))


def spec_from_dict(data: Mapping[str, Any], *, source: str = "<dict>") -> Spec:
    """Validate a parsed spec table (the TOML schema of the README) into a :class:`Spec`.

    Every key is checked; unknown keys are rejected with their dotted name.
    Defaults: ``model = "kinematic"``, ``robots = 5`` (or the formation's size),
    ``reference = {v0 = "15", w0 = "3"}``, formation = the chain with zero offsets.
    ``[gains]`` is required.

    Raises
    ------
    SpecError
        With a one-line message naming the offending key.
    """
    if not isinstance(data, Mapping):
        raise SpecError(source, f"expected a table of settings, got {_got(data)}")
    _check_limits(data, source)
    _check_keys(data, TOP_LEVEL_KEYS, "", "top-level key")
    model = _check_model(data.get("model", DEFAULT_MODEL))
    robots = _positive_int(data["robots"], "robots") if "robots" in data else None
    formation = _formation_from_dict(data.get("formation"), robots)
    reference = _reference_from_dict(data.get("reference"))
    if "gains" not in data:
        raise SpecError("gains", f"missing; the {model} model needs {', '.join(_model_gains(model)[0])}")
    gains = Gains.from_user(data["gains"], formation.n, model)
    extra = {name: data[name] for name in OPTIONAL_SECTIONS if name in data}
    return Spec(model, formation.n, reference, gains, formation, source=source, extra=extra)


def load_spec(path: str | Path) -> Spec:
    """Read and validate a TOML spec file.

    Raises
    ------
    SpecError
        Missing file, directory, unreadable file, invalid TOML (one line such as
        ``"config.toml: invalid TOML: Expected '=' after a key ... (line 3, column 5)"``)
        or an invalid spec.
    """
    name = str(path)
    try:
        file = Path(path)
        if not file.exists():
            raise SpecError(name, "no such file")
        if file.is_dir():
            raise SpecError(name, "is a directory, not a TOML file")
        size = file.stat().st_size
        if size > MAX_CONFIG_BYTES:
            raise SpecError(name, f"the file has {size} bytes; the limit for a set-up file is {MAX_CONFIG_BYTES}")
        with file.open("rb") as handle:
            raw = handle.read(MAX_CONFIG_BYTES + 1)
        if len(raw) > MAX_CONFIG_BYTES:  # grew while being read, or not a regular file
            raise SpecError(name, f"more than {MAX_CONFIG_BYTES} bytes; the limit for a set-up file")
    except OSError as err:
        raise SpecError(name, f"cannot read the file: {err.strerror or err}") from None
    except TypeError:
        raise SpecError("config", f"expected a file path, got {_got(path)}") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as err:
        raise SpecError(name, f"invalid TOML: not UTF-8 text (byte {err.start})") from None
    except tomllib.TOMLDecodeError as err:
        raise SpecError(name, f"invalid TOML: {str(err).replace('(at line', '(line')}") from None
    except RecursionError:
        raise SpecError(name, f"invalid TOML: nested too deeply (the limit is {MAX_NESTING} levels)") from None
    except ValueError as err:  # e.g. an integer of more than 4300 digits (int conversion limit)
        raise SpecError(name, f"invalid TOML: {str(err).split(';')[0]}") from None
    return spec_from_dict(data, source=name)


def _paper_gains(model: str, n: int, key: str = "model") -> dict[str, Any]:
    gains = get_model(model).paper_gains(n)
    if gains is None:
        raise SpecError(key, f"the paper gives no gains for the {model} model; give [gains]")
    return gains


def paper_spec(model: str = DEFAULT_MODEL) -> Spec:
    """The simulation set-up of the paper's Section 4 (triangle phase).

    Five robots in the chain R0 -> R1 -> ... -> R5 with the exact triangle offsets
    :data:`PAPER_TRIANGLE_OFFSETS` (13), ``v_0 = 15``, ``w_0 = 3``; kinematic gains
    ``C1 = diag{2}``, ``C2 = diag{5}``; dynamic gains ``C3 = diag{12, 17, 17, 17, 17}``,
    ``C4 = diag{5}``, ``C5 = C6 = diag{10}`` and ``m_i = j_i = 1`` (not given in the paper).
    The line formation used from t = 70 s is :data:`PAPER_LINE_OFFSETS`.
    """
    model = _check_model(model)
    return Spec(model, 5, Reference("15", "3"), Gains.from_user(_paper_gains(model, 5), 5, model),
                Formation(tuple(range(5)), PAPER_TRIANGLE_OFFSETS), source="paper")


def chain_spec(n: int, model: str = DEFAULT_MODEL, gains: Gains | Mapping[str, Any] | None = None) -> Spec:
    """Chain of ``n`` robots with zero offsets and the paper's reference ``(15, 3)``.

    ``gains`` defaults to the paper's (dynamic: ``c3 = 12`` for robot 1 and 17 for
    the others); a raw mapping is validated with :meth:`Gains.from_user`.
    """
    model = _check_model(model)
    n = _positive_int(n, "robots")
    if gains is None:
        gains = _paper_gains(model, n)
    if not isinstance(gains, Gains):
        gains = Gains.from_user(gains, n, model)
    return Spec(model, n, Reference("15", "3"), gains, Formation.chain(n), source="chain")
