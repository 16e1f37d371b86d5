"""Certificate data model: frozen records of tuples; JSON only at the file boundary.

A :class:`LyapunovCertificate` holds one subsystem's exact rational Lyapunov data (route,
rate, nodes P_k, enclosures); a :class:`Certificate` is the whole closed loop: hypotheses
with verdicts and stable ids, PE constants (11), bounds (19), per-robot rates and envelopes
(:class:`RobotEnvelope`, Theorem 6.1 made explicit), the robustness bound, and the Lyapunov
certificates it was composed from.  Everything numeric that the checker relies on is stored
as exact rational text (``"p/q"``).

Every record is a frozen dataclass; sequences are tuples and key-value data are
:class:`FrozenMap` (an immutable, tuple-backed mapping).  :meth:`Certificate.to_json` /
:meth:`Certificate.from_json` convert at the file boundary, in the format
:data:`FORMAT` (keys and values as before the records were frozen).
"""
from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field, fields, replace
from fractions import Fraction
from pathlib import Path
from typing import Any, Iterator, Mapping

from formation_verify.errors import SpecError

__all__ = ["FORMAT", "FrozenMap", "freeze", "thaw", "LyapunovCertificate", "Hypothesis", "HYPOTHESIS_IDS",
           "RobotEnvelope", "Certificate", "save_certificate", "load_certificate"]

#: Format tag written into every certificate file.
FORMAT = "formation-verify-certificate/1"


class FrozenMap(Mapping):
    """An immutable mapping backed by a tuple of ``(key, value)`` pairs (insertion order kept)."""

    __slots__ = ("_items", "_index")

    def __init__(self, items: Any = ()) -> None:
        pairs = tuple((items.items() if isinstance(items, Mapping) else items))
        object.__setattr__(self, "_items", tuple((k, v) for k, v in pairs))
        object.__setattr__(self, "_index", {k: v for k, v in self._items})

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("FrozenMap is immutable")

    def __getitem__(self, key: Any) -> Any:
        return self._index[key]

    def __iter__(self) -> Iterator:
        return (k for k, _ in self._items)

    def __len__(self) -> int:
        return len(self._items)

    def __hash__(self) -> int:
        return hash(self._items)

    def __eq__(self, other: Any) -> bool:
        return isinstance(other, Mapping) and dict(self.items()) == dict(other.items())

    def __repr__(self) -> str:
        return f"FrozenMap({dict(self._items)!r})"


def freeze(obj: Any) -> Any:
    """Mappings -> :class:`FrozenMap`, lists/tuples -> tuples, recursively (records are kept)."""
    if isinstance(obj, Mapping) and not isinstance(obj, FrozenMap):
        return FrozenMap((k, freeze(v)) for k, v in obj.items())
    if isinstance(obj, FrozenMap):
        return FrozenMap((k, freeze(v)) for k, v in obj.items())
    if isinstance(obj, (list, tuple)):
        return tuple(freeze(v) for v in obj)
    return obj


def thaw(obj: Any) -> Any:
    """The JSON view: mappings -> dicts, tuples -> lists, records -> their ``to_json()``, recursively."""
    if hasattr(obj, "to_json"):
        return obj.to_json()
    if isinstance(obj, Mapping):
        return {k: thaw(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [thaw(v) for v in obj]
    return obj


class _Keyed:
    """Read access by JSON key (``r["robot"]``) for records whose JSON keys are their field names."""

    def __getitem__(self, key: str) -> Any:
        if key not in self.__dataclass_fields__:
            raise KeyError(key)
        return getattr(self, key)

    def keys(self) -> tuple[str, ...]:
        return tuple(f.name for f in fields(self))

    def to_json(self) -> dict:
        return {f.name: thaw(getattr(self, f.name)) for f in fields(self)}


def _from_keys(cls: type, data: Any, what: str, required: tuple[str, ...]) -> Any:
    if not isinstance(data, Mapping):
        raise SpecError("certificate", f"{what}: expected a table, got {type(data).__name__}")
    unknown = set(data) - set(cls.__dataclass_fields__)
    if unknown:
        raise SpecError("certificate", f"unknown {what} keys {sorted(unknown)}")
    missing = [n for n in required if n not in data]
    if missing:
        raise SpecError("certificate", f"{what} misses {missing}")
    return cls(**{k: data[k] for k in data})


@dataclass(frozen=True)
class LyapunovCertificate(_Keyed):
    """Exact data of ``V = x^T P(t) x`` with ``V' <= -2 rate V`` for one subsystem.

    Attributes
    ----------
    model, subsystem, equation, route : str
        e.g. ``"kinematic"``, ``"nominal"``, ``"(20)"``, ``"constant"`` (a name of the route
        registry :data:`formation_verify.certification.routes.REGISTRY`).
    gains : FrozenMap of str to str
        The exact gains the matrices were generated with.
    A0, A1 : tuple of tuple of str
        ``A(w) = A0 + w A1`` (re-derived and compared by the checker).
    rate, pmin, pmax : str
        Rational decay rate and bounds ``pmin I <= P_k <= pmax I``.
    nodes : tuple of matrices of str
        ``(P,)`` or the periodic nodes ``P_0 .. P_{N-1}`` (``P_N = P_0``); empty for route (d).
    w0 : str
        The reference ``w_0(t)`` (sympy text).
    interval : (str, str)
        ``(w, w)`` (constant), ``(a, b)`` (polytopic) or ``("0", "0")`` (no w dependence).
    period : str or None
        The period T of the periodic route (sympy text, e.g. ``"2*pi"``).
    segments : tuple of (str, str)
        Enclosures of ``w_0`` on the N periodic segments.
    pe_bound : FrozenMap or None
        Route ``"pe-bound"`` (d) only: the constants ``mu, T, bw, bd, delta, a, fraction`` of
        :func:`formation_verify.certification.routes.pe_bound.decay_bound` (rational text; ``T``
        sympy text), the transition bound ``lambda, k`` and ``conservative: true``.  ``nodes``
        is empty: the Lyapunov matrix is the converse one of that proof, known only through
        its bounds.
    """

    model: str
    subsystem: str
    equation: str
    route: str
    gains: Mapping[str, str]
    A0: tuple
    A1: tuple
    rate: str
    pmin: str
    pmax: str
    nodes: tuple
    w0: str
    interval: tuple = ("0", "0")
    period: str | None = None
    segments: tuple = ()
    pe_bound: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        for name in ("gains", "A0", "A1", "nodes", "interval", "segments"):
            object.__setattr__(self, name, freeze(getattr(self, name)))
        if self.pe_bound is not None:
            object.__setattr__(self, "pe_bound", freeze(self.pe_bound))

    @property
    def rate_float(self) -> float:
        return float(Fraction(self.rate))

    @property
    def overshoot(self) -> float:
        """``k = sqrt(pmax / pmin)``: ``|x(t)| <= k e^{-rate (t - t0)} |x(t0)|``."""
        return math.sqrt(float(Fraction(self.pmax) / Fraction(self.pmin)))

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> "LyapunovCertificate":
        try:
            return _from_keys(cls, data, "Lyapunov certificate",
                              ("model", "subsystem", "equation", "route", "gains", "A0", "A1", "rate",
                               "pmin", "pmax", "nodes", "w0"))
        except TypeError as err:
            raise SpecError("certificate", f"malformed Lyapunov certificate: {err}") from None


#: Stable hypothesis ids (what logic uses) -> the display name pattern written to files.
HYPOTHESIS_IDS: dict[str, str] = {
    "gains-positive": r"gains positive",
    "heading-offsets-zero": r"A2: g\(t, x\)\|x2=0 = 0",
    "bounds-19-v0": r"sup\|v0\| < oo",
    "bounds-19-w0": r"sup\|w0\| < oo",
    "bounds-19-w0_dot": r"sup\|w0_dot\| < oo",
    "pe-11": r"w0 persistently exciting",
    "interconnection": r"interconnection bound",
    "nominal-lyapunov": r"nominal subsystem( nominal-\d+)? exponentially stable",
    "heading-lyapunov": r"heading subsystem( heading-\d+)? exponentially stable",
    "cascade-envelope": r"cascade envelope",
    "target-rate": r"rate >= target",
}


def _hypothesis_id(name: str) -> str:
    """The id of a hypothesis read from a file (files carry only the display name)."""
    for hid, pattern in HYPOTHESIS_IDS.items():
        if re.fullmatch(pattern, name):
            return hid
    return "unknown"


@dataclass(frozen=True)
class Hypothesis:
    """One checked hypothesis: stable ``id`` (used by logic), display name, equation numbers, verdict, evidence."""

    id: str
    name: str
    equations: str
    verdict: str
    evidence: str

    def __post_init__(self) -> None:
        if self.id not in HYPOTHESIS_IDS and self.id != "unknown":
            raise ValueError(f"unknown hypothesis id {self.id!r}")

    def to_json(self) -> dict:
        return {"name": self.name, "equations": self.equations, "verdict": self.verdict, "evidence": self.evidence}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> "Hypothesis":
        if not isinstance(data, Mapping) or set(data) != {"name", "equations", "verdict", "evidence"}:
            raise SpecError("certificate", "a hypothesis has the keys name, equations, verdict, evidence")
        return cls(_hypothesis_id(str(data["name"])), data["name"], data["equations"], data["verdict"],
                   data["evidence"])


@dataclass(frozen=True)
class RobotEnvelope(_Keyed):
    """Robot i's rates and envelope ``|e_i(t)| <= K e^{-rate (t - t0)} |e_i(t0)|`` on the ball.

    ``nominal``/``heading`` are the ids of the Lyapunov certificates used; ``x1_sup`` the
    bound ``M_i`` of ``sup_t |x1_i|``; ``ultimate_bound`` the robustness bound of ``|x1_i|``.
    """

    robot: int
    nominal: str
    heading: str
    nominal_rate: float
    heading_rate: float
    closed_loop_rate: float
    overshoot: float | None
    log10_overshoot: float
    x1_sup: float | None
    ultimate_bound: float | None = None

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> "RobotEnvelope":
        return _from_keys(cls, data, "per-robot envelope",
                          tuple(f.name for f in fields(cls) if f.name != "ultimate_bound"))


@dataclass(frozen=True)
class Certificate:
    """The closed-loop certificate written by ``formation-verify certify --json``."""

    certified: bool
    model: str
    robots: int
    reference: Mapping[str, str]
    reason: str | None
    hypotheses: tuple[Hypothesis, ...]
    pe: Mapping[str, Any]
    bounds: Mapping[str, str | None]
    nominal_rate: float | None = None
    heading_rate: float | None = None
    closed_loop_rate: float | None = None
    overshoot: float | None = None
    log10_overshoot: float | None = None
    ball_radius: str = "1"
    route: str | None = None
    per_robot: tuple[RobotEnvelope, ...] = ()
    lyapunov: Mapping[str, LyapunovCertificate] = field(default_factory=FrozenMap)
    robustness: Mapping[str, Any] = field(default_factory=FrozenMap)
    margins: Mapping[str, Any] = field(default_factory=FrozenMap)
    composition: Mapping[str, Any] = field(default_factory=FrozenMap)
    gains: Mapping[str, tuple[str, ...]] = field(default_factory=FrozenMap)
    conservative: bool = False
    necessity: Mapping[str, Any] | None = None
    format: str = FORMAT

    def __post_init__(self) -> None:
        for name in ("reference", "hypotheses", "pe", "bounds", "per_robot", "lyapunov", "robustness",
                     "margins", "composition", "gains"):
            object.__setattr__(self, name, freeze(getattr(self, name)))
        if self.necessity is not None:
            object.__setattr__(self, "necessity", freeze(self.necessity))

    def hypothesis(self, hid: str) -> Hypothesis | None:
        """The first hypothesis with id ``hid`` (None if it was not reached)."""
        return next((h for h in self.hypotheses if h.id == hid), None)

    def with_(self, **changes: Any) -> "Certificate":
        """A copy with some fields replaced (the record itself is frozen)."""
        return replace(self, **changes)

    def to_json(self) -> dict:
        return _finite({f.name: thaw(getattr(self, f.name)) for f in fields(self)})

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> "Certificate":
        if not isinstance(data, Mapping) or data.get("format") != FORMAT:
            raise SpecError("certificate", f"not a {FORMAT} file")
        names = set(cls.__dataclass_fields__)
        unknown = set(data) - names
        if unknown:
            raise SpecError("certificate", f"unknown keys {sorted(unknown)}")
        kwargs = dict(data)
        try:
            kwargs["lyapunov"] = {k: LyapunovCertificate.from_json(v) for k, v in data.get("lyapunov", {}).items()}
            kwargs["hypotheses"] = tuple(Hypothesis.from_json(h) for h in data.get("hypotheses", ()))
            kwargs["per_robot"] = tuple(RobotEnvelope.from_json(r) for r in data.get("per_robot", ()))
            return cls(**kwargs)
        except (TypeError, AttributeError) as err:
            raise SpecError("certificate", f"malformed: {err}") from None


def _finite(obj: Any) -> Any:
    """JSON has no inf/nan: map them to None."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def save_certificate(cert: Certificate, path: str | Path) -> Path:
    """Write ``cert`` as JSON."""
    path = Path(path)
    path.write_text(json.dumps(cert.to_json(), indent=1) + "\n")
    return path


def load_certificate(path: str | Path) -> Certificate:
    """Read a certificate file; malformed input raises :class:`SpecError`."""
    p = Path(path)
    if not p.is_file():
        raise SpecError(str(path), "no such certificate file")
    try:
        data = json.loads(p.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise SpecError(str(path), f"invalid JSON: {err}") from None
    return Certificate.from_json(data)
