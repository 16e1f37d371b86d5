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

import html
import json
import math
import re
from dataclasses import dataclass, field, fields, replace
from functools import lru_cache
from fractions import Fraction
from pathlib import Path
from typing import Any, Iterator, Mapping

from formation_verify.defaults import TRANSIENT_K_MAX
from formation_verify.errors import SpecError
from formation_verify.files import write_text_atomic

__all__ = ["FORMAT", "SET_FORMAT", "NO_USEFUL_TRANSIENT", "MalformedCertificate", "Field", "SCHEMA", "field_of",
           "useful_transient", "verdict_statements", "save_certificates", "load_certificates",
           "certificates_from_json", "FrozenMap", "freeze", "thaw", "LyapunovCertificate", "Hypothesis",
           "HYPOTHESIS_IDS", "RobotEnvelope", "SampledCertificate", "SampledLoop", "Certificate", "save_certificate", "load_certificate"]

#: Format tag written into every certificate file (/2: no nulls, "no useful transient bound", verdict).
FORMAT = "formation-verify-certificate/2"
#: Format tag of a file holding several certificates (``certify --json`` with more than one model).
SET_FORMAT = "formation-verify-certificate-set/1"
#: What a certificate states instead of a transient constant K above :data:`~formation_verify.defaults.TRANSIENT_K_MAX`.
NO_USEFUL_TRANSIENT = "no useful transient bound"


class MalformedCertificate(SpecError):
    """A certificate file that reads as JSON of the right format but whose content is not a certificate.

    ``check`` reports it as REJECTED (exit 1, one line): a duplicated, missing, relabelled or
    mistyped entry is a rejected certificate, not unreadable input.
    """

    def __init__(self, message: str) -> None:
        super().__init__("certificate", message)


class FrozenMap(Mapping):
    """An immutable mapping backed by a tuple of ``(key, value)`` pairs (insertion order kept)."""

    __slots__ = ("_items", "_index")

    def __init__(self, items: Any = ()) -> None:
        pairs = tuple((items.items() if isinstance(items, Mapping) else items))
        object.__setattr__(self, "_items", tuple((k, v) for k, v in pairs))
        object.__setattr__(self, "_index", {k: v for k, v in self._items})

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("FrozenMap is immutable")

    def __reduce__(self) -> tuple:
        """Pickle as its pairs (a parallel sweep ships certificates between processes)."""
        return (FrozenMap, (self._items,))

    def __getitem__(self, key: Any) -> Any:
        return self._index[key]

    def __reduce__(self) -> tuple:
        """Pickle by its items (records travel to parallel workers and back)."""
        return (FrozenMap, (self._items,))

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
        raise MalformedCertificate(f"{what}: expected a table, got {type(data).__name__}")
    unknown = set(data) - set(cls.__dataclass_fields__)
    if unknown:
        raise MalformedCertificate(f"unknown {what} keys {sorted(unknown)}")
    missing = [n for n in required if n not in data]
    if missing:
        raise MalformedCertificate(f"{what} misses {missing}")
    return cls(**{k: data[k] for k in data})


def _typed(value: Any, types: tuple, what: str) -> Any:
    """``value`` if it is one of ``types`` (bool is never a number here), else :class:`MalformedCertificate`."""
    if isinstance(value, bool) and bool not in types or not isinstance(value, types):
        raise MalformedCertificate(f"{what}: expected {' or '.join(t.__name__ for t in types)}, "
                                   f"got {type(value).__name__} {value!r:.40}")
    return value


def _drop_none(obj: Any) -> Any:
    """The JSON of a certificate has no null: keys whose value is None (or a non-finite float) are left out."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        out = {k: _drop_none(v) for k, v in obj.items()}
        return {k: v for k, v in out.items() if v is not None}
    if isinstance(obj, (list, tuple)):
        return [_drop_none(v) for v in obj]
    return obj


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
        except (TypeError, ValueError) as err:
            raise MalformedCertificate(f"malformed Lyapunov certificate: {err}") from None

    def to_json(self) -> dict:
        return _drop_none(super().to_json())


@dataclass(frozen=True)
class SampledCertificate(_Keyed):
    """Exact data of the sampled-data decay of one linearized subsystem ``x' = Ac x + Bs x_k`` (zero-order hold).

    On ``[t_k, t_k + H)`` the state is ``x(t_k + s) = Psi(s) x_k``, ``Psi(s) = E11(s) + E12(s)`` with
    ``E = exp([[Ac, Bs], [0, 0]] s)``.  The certificate states ``Psi(H)^T P Psi(H) <= e^{-2 rate H} P``
    and ``Psi(s)^T P Psi(s) <= gamma2 e^{-2 rate s} P`` for every ``s`` in ``[0, H]`` (checked on
    ``pieces`` sub-intervals), hence ``|x(t)| <= sqrt(gamma2 pmax / pmin) e^{-rate (t - t0)} |x(t0)|``
    for a sample time ``t0`` (:mod:`formation_verify.certification.sampled`).

    Attributes
    ----------
    model, subsystem, equation : str
        The model, ``"nominal"`` / ``"heading"`` and the continuous subsystem's label.
    gains : FrozenMap of str to str
        The exact gains used by ``Ac``, ``Bs``.
    w0 : str
        The constant reference angular velocity (rational text).
    sample_time : str
        ``H`` (rational text).
    Ac, Bs : tuple of tuple of str
        The derived matrices (re-derived and compared by the checker).
    rate, pmin, pmax, gamma2 : str
        Rational decay rate, eigenvalue bounds of ``P`` and the intersample factor.
    P : tuple of tuple of str
        The exact Lyapunov matrix.
    pieces : int
        Sub-intervals of ``[0, H]`` of the intersample check.
    """

    model: str
    subsystem: str
    equation: str
    gains: Mapping[str, str]
    w0: str
    sample_time: str
    Ac: tuple
    Bs: tuple
    rate: str
    pmin: str
    pmax: str
    gamma2: str
    P: tuple
    pieces: int

    def __post_init__(self) -> None:
        for name in ("gains", "Ac", "Bs", "P"):
            object.__setattr__(self, name, freeze(getattr(self, name)))

    @property
    def rate_float(self) -> float:
        return float(Fraction(self.rate))

    @property
    def overshoot(self) -> float:
        """``sqrt(gamma2 pmax / pmin)``: ``|x(t)| <= k e^{-rate (t - t0)} |x(t0)|`` from a sample time t0."""
        return math.sqrt(float(Fraction(self.gamma2) * Fraction(self.pmax) / Fraction(self.pmin)))

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> "SampledCertificate":
        try:
            out = _from_keys(cls, data, "sampled certificate", tuple(f.name for f in fields(cls)))
        except (TypeError, ValueError) as err:
            raise MalformedCertificate(f"malformed sampled certificate: {err}") from None
        _typed(out.pieces, (int,), "sampled certificate pieces")
        return out


@dataclass(frozen=True)
class SampledLoop(_Keyed):
    """The sampled-data section of a certificate (``certify --sample-time H``; constant reference only).

    ``certificates`` (at ``sample_time``) and ``limit`` (at ``max_sample_time``) hold one
    :class:`SampledCertificate` per Lyapunov certificate id of the file (``nominal-1``, ...).
    ``rate`` is ``min over robots of min(l1, l2, f max(l1, l2))`` (the envelope's rule,
    :func:`~formation_verify.certification.envelope.envelope_rate`) of the certified sampled rates
    at H; ``limit_rate`` the same at ``max_sample_time``; ``note`` states the scope.
    """

    sample_time: str
    rate: float
    nominal_rate: float
    heading_rate: float
    max_sample_time: str
    limit_rate: float
    certificates: Mapping[str, SampledCertificate]
    limit: Mapping[str, SampledCertificate]
    note: str = ""

    def __post_init__(self) -> None:
        for name in ("certificates", "limit"):
            object.__setattr__(self, name, freeze(getattr(self, name)))

    @property
    def max_sample_time_float(self) -> float:
        return float(Fraction(self.max_sample_time))

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> "SampledLoop":
        if not isinstance(data, Mapping):
            raise MalformedCertificate(f"sampled: expected a table, got {type(data).__name__}")
        data = dict(data)
        for k in ("sample_time", "max_sample_time", "note"):
            if k in data:
                _typed(data[k], (str,), f"sampled.{k}")
        for k in ("rate", "nominal_rate", "heading_rate", "limit_rate"):
            if k in data:
                _typed(data[k], (int, float), f"sampled.{k}")
        for k in ("certificates", "limit"):
            if k in data:
                _typed(data[k], (dict,), f"sampled.{k}")
                data[k] = {cid: SampledCertificate.from_json(v) for cid, v in data[k].items()}
        return _from_keys(cls, data, "sampled", tuple(f.name for f in fields(cls) if f.name != "note"))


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
    "gain-tolerance": r"gain tolerance",
    "actuator-limits": r"actuator limits",
    "sampled-decay": r"sampled-data loop exponentially stable",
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
        return {"name": self.name, "equations": self.equations, "verdict": str(getattr(self.verdict, "value", self.verdict)),
                "evidence": self.evidence}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> "Hypothesis":
        if not isinstance(data, Mapping) or set(data) != {"name", "equations", "verdict", "evidence"}:
            raise MalformedCertificate("a hypothesis has the keys name, equations, verdict, evidence")
        for k in data:
            _typed(data[k], (str,), f"hypothesis {k}")
        return cls(_hypothesis_id(str(data["name"])), data["name"], data["equations"], data["verdict"],
                   data["evidence"])


@dataclass(frozen=True)
class RobotEnvelope(_Keyed):
    """Robot i's rates and envelope ``|e_i(t)| <= K e^{-rate (t - t0)} |e_i(t0)|`` on the ball.

    ``nominal``/``heading`` are the ids of the Lyapunov certificates used; ``x1_sup`` the
    bound ``M_i`` of ``sup_t |x1_i|``; ``ultimate_bound`` the robustness bound of ``|x1_i|``.
    ``overshoot`` (K), ``log10_overshoot`` and ``x1_sup`` are None when K is not a useful
    transient bound (:func:`useful_transient`); the file then states :data:`NO_USEFUL_TRANSIENT`.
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

    def to_json(self) -> dict:
        out = super().to_json()
        if self.overshoot is None:
            out["overshoot"] = NO_USEFUL_TRANSIENT
        return _drop_none(out)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> "RobotEnvelope":
        if not isinstance(data, Mapping):
            raise MalformedCertificate(f"per-robot envelope: expected a table, got {type(data).__name__}")
        data = dict(data)
        what = f"per_robot entry {data.get('robot')!r:.20}"
        _typed(data.get("robot"), (int,), f"{what}: robot")
        for k in ("nominal", "heading"):
            _typed(data.get(k), (str,), f"{what}: {k}")
        for k in ("nominal_rate", "heading_rate", "closed_loop_rate", "log10_overshoot", "x1_sup", "ultimate_bound"):
            if k in data:
                _typed(data[k], (int, float), f"{what}: {k}")
        if data.get("overshoot") == NO_USEFUL_TRANSIENT:
            if "log10_overshoot" in data or "x1_sup" in data:
                raise MalformedCertificate(f"{what}: states {NO_USEFUL_TRANSIENT!r} and a transient constant")
            data.update(overshoot=None, log10_overshoot=None, x1_sup=None)
        elif "overshoot" in data:
            _typed(data["overshoot"], (int, float), f"{what}: overshoot")
        return _from_keys(cls, data, "per-robot envelope",
                          tuple(f.name for f in fields(cls) if f.name != "ultimate_bound"))


@dataclass(frozen=True, repr=False)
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
    tolerance: Mapping[str, Any] | None = None
    limits: Mapping[str, Any] | None = None
    separation: Mapping[str, Any] | None = None
    schedule: tuple = ()
    sampled: SampledLoop | None = None
    tightness: Mapping[str, Any] | None = None
    search: Mapping[str, Any] | None = None
    format: str = FORMAT

    def __post_init__(self) -> None:
        for name in ("reference", "hypotheses", "pe", "bounds", "per_robot", "lyapunov", "robustness",
                     "margins", "composition", "gains", "schedule"):
            object.__setattr__(self, name, freeze(getattr(self, name)))
        for name in ("necessity", "tightness", "search", "separation", "tolerance", "limits"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, freeze(getattr(self, name)))

    def __repr__(self) -> str:
        head = f"Certificate({self.model}, {self.robots} robot(s), w0 = {self.reference.get('w0')}"
        if not self.certified:
            return f"{head}: NOT CERTIFIED: {self.reason})"
        v = self.verdict()
        return f"{head}: CERTIFIED, rate {self.closed_loop_rate:.6g}, transient: {v['transient']})"

    def _repr_html_(self) -> str:
        """A compact table for notebooks: outcome, rates, transient bound and the hypotheses' verdicts."""
        esc = lambda x: html.escape(str(x))  # noqa: E731  every text of a certificate file is user data
        rows = [("model", self.model), ("robots", self.robots), ("v0", self.reference.get("v0")),
                ("w0", self.reference.get("w0"))]
        if self.certified:
            v = self.verdict()
            rows += [("outcome", "CERTIFIED"), ("stability", v["stability"]), ("transient", v["transient"]),
                     ("routes", self.route)]
        else:
            rows += [("outcome", "NOT CERTIFIED"), ("reason", self.reason)]
        rows += [(f"{h.verdict}", f"{h.name} {h.equations}") for h in self.hypotheses]
        body = "".join(f"<tr><th style='text-align:left'>{esc(k)}</th><td>{esc(val)}</td></tr>" for k, val in rows)
        return f"<table>{body}</table>"

    def hypothesis(self, hid: str) -> Hypothesis | None:
        """The first hypothesis with id ``hid`` (None if it was not reached)."""
        return next((h for h in self.hypotheses if h.id == hid), None)

    def with_(self, **changes: Any) -> "Certificate":
        """A copy with some fields replaced (the record itself is frozen)."""
        return replace(self, **changes)

    def verdict(self) -> dict[str, str]:
        """The two statements of a certified file: the rate, and the transient bound (or its absence)."""
        return verdict_statements(self.closed_loop_rate, self.overshoot, self.ball_radius) if self.certified else {}

    def to_json(self) -> dict:
        out = {f.name: thaw(getattr(self, f.name)) for f in fields(self)}
        if self.certified:
            out["verdict"] = self.verdict()
            if self.overshoot is None:
                out["overshoot"] = NO_USEFUL_TRANSIENT
        return _drop_none(out)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> "Certificate":
        if not isinstance(data, Mapping) or data.get("format") != FORMAT:
            raise SpecError("certificate", f"not a {FORMAT} file")
        names = set(cls.__dataclass_fields__) | {"verdict"}
        unknown = set(data) - names
        if unknown:
            raise MalformedCertificate(f"unknown keys {sorted(unknown)}")
        kwargs = {k: v for k, v in data.items() if k != "verdict"}
        kwargs.setdefault("reason", None)  # a certified file has none (no null in a file)
        try:
            _typed(data.get("certified"), (bool,), "certified")
            for k in ("lyapunov", "pe", "bounds", "reference", "robustness", "margins", "composition", "gains",
                      "separation", "tightness", "tolerance", "limits"):
                if k in data:
                    _typed(data[k], (dict,), k)
            for k in ("hypotheses", "per_robot", "schedule"):
                if k in data:
                    _typed(data[k], (list,), k)
            for k in ("nominal_rate", "heading_rate", "closed_loop_rate", "log10_overshoot"):
                if k in data:
                    _typed(data[k], (int, float), k)
            if data.get("overshoot") == NO_USEFUL_TRANSIENT:
                if "log10_overshoot" in data:
                    raise MalformedCertificate(f"states {NO_USEFUL_TRANSIENT!r} and a transient constant")
                kwargs["overshoot"] = None
            elif "overshoot" in data:
                _typed(data["overshoot"], (int, float), "overshoot")
            kwargs["lyapunov"] = {k: LyapunovCertificate.from_json(v) for k, v in data.get("lyapunov", {}).items()}
            kwargs["hypotheses"] = tuple(Hypothesis.from_json(h) for h in data.get("hypotheses", ()))
            kwargs["per_robot"] = tuple(RobotEnvelope.from_json(r) for r in data.get("per_robot", ()))
            if "sampled" in data:
                kwargs["sampled"] = SampledLoop.from_json(data["sampled"])
            cert = cls(**kwargs)
        except (TypeError, AttributeError, ValueError) as err:
            if isinstance(err, SpecError):
                raise
            raise MalformedCertificate(f"malformed: {err}") from None
        if "verdict" in data or cert.certified:
            try:
                stated = cert.verdict()
            except (TypeError, ValueError) as err:
                raise MalformedCertificate(f"malformed rates: {err}") from None
            if data.get("verdict") != stated:
                raise MalformedCertificate(f"verdict {data.get('verdict')!r:.80} does not match the stated values "
                                           f"({stated})")
        return cert


def useful_transient(overshoot: float, log10_overshoot: float, x1_sup: float) -> bool:
    """Whether a computed K (with its log10 and ``sup |x1|``) is stated as a transient bound.

    False when one of them overflowed (not finite) or K exceeds
    :data:`~formation_verify.defaults.TRANSIENT_K_MAX`: the file then says :data:`NO_USEFUL_TRANSIENT`.
    """
    vals = (overshoot, log10_overshoot, x1_sup)
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in vals) and overshoot <= TRANSIENT_K_MAX


def verdict_statements(rate: Any, overshoot: Any, ball_radius: Any) -> dict[str, str]:
    """``{"stability": ..., "transient": ...}``: what a certified file states, one sentence each.

    The rate and the transient constant are separate statements: a certificate may certify
    exponential stability with rate lambda and still have :data:`NO_USEFUL_TRANSIENT`.
    """
    if not isinstance(rate, (int, float)) or isinstance(rate, bool):
        raise TypeError(f"closed_loop_rate: expected a number, got {rate!r:.40}")
    out = {"stability": f"exponentially stable on the ball max_j |e_j(t0)| <= {ball_radius} with rate lambda = "
                        f"{rate:.6g} (certified)"}
    if overshoot is None:
        out["transient"] = NO_USEFUL_TRANSIENT
    else:
        if not isinstance(overshoot, (int, float)) or isinstance(overshoot, bool):
            raise TypeError(f"overshoot: expected a number, got {overshoot!r:.40}")
        out["transient"] = (f"K = {overshoot:.4g}: |e_i(t)| <= K e^(-lambda (t-t0)) |e_i(t0)| for max_j |e_j(t0)| <= "
                            f"{ball_radius} (certified)")
    return out


# ---------------------------------------------------------------------------------------------
# The schema: what `check` does with every field of a certificate file.
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Field:
    """How ``check`` treats a field: ``kind`` and, for numbers, which direction is *stronger*.

    kind
        ``"input"``: the set-up the certificate is about (model, reference, gains, tree, ball
        radius, disturbance, target); validated, and everything else is recomputed from it.
        ``"checked"``: the exact data of a Lyapunov certificate, decided by
        :func:`~formation_verify.certification.routes.check_lyapunov`, and shown to belong to
        its robot, subsystem, gains, model and reference.  ``"recomputed"``: recomputed from
        the inputs and the checked data by the same functions ``certify`` uses.
        ``"structural"``: keys, ids, labels, counts, order: must equal the recomputed exactly.
        ``"informational"``: not checked (evidence text, notes, the necessity simulation).
    sense
        ``"="``: must equal the recomputed value; ``"<="``: a lower bound (a rate: the stated
        value may not exceed the recomputed one; larger is stronger); ``">="``: an upper bound
        (K, a sup, an ultimate bound: it may not fall below; smaller is stronger).
    """

    kind: str
    sense: str = "="


_IN, _IN_LO = Field("input"), Field("input", "<=")
_CHK = Field("checked")
_RE, _RE_LO, _RE_UP = Field("recomputed"), Field("recomputed", "<="), Field("recomputed", ">=")
_ST, _INFO = Field("structural"), Field("informational")

#: Field path (dot-separated; ``*`` matches any one key or list index) -> :class:`Field`.  Every
#: leaf of a certificate file has exactly one entry (tests/test_forgery.py walks real files);
#: a new field is declared here, and `check` recomputes it or it is informational.
SCHEMA: dict[str, Field] = {
    "format": _ST, "certified": _RE, "model": _IN, "robots": _ST, "reason": _RE,
    "reference.v0": _IN, "reference.w0": _IN,
    "verdict.stability": _ST, "verdict.transient": _ST,
    "hypotheses.*.name": _ST, "hypotheses.*.equations": _ST, "hypotheses.*.verdict": _RE,
    "hypotheses.*.evidence": _INFO,
    "pe.mu": _RE_LO, "pe.T": _RE, "pe.mu_float": _RE_LO, "pe.T_float": _RE, "pe.exact": _RE, "pe.method": _RE,
    "pe.curve.*.T": _RE, "pe.curve.*.mu": _RE_LO, "pe.curve.*.exact": _RE, "pe.curve_note": _INFO,
    "bounds.*": _RE_UP,
    "nominal_rate": _RE_LO, "heading_rate": _RE_LO, "closed_loop_rate": _RE_LO,
    "overshoot": _RE_UP, "log10_overshoot": _RE_UP, "ball_radius": _IN_LO, "route": _RE,
    "per_robot.*.robot": _ST, "per_robot.*.nominal": _ST, "per_robot.*.heading": _ST,
    "per_robot.*.nominal_rate": _RE_LO, "per_robot.*.heading_rate": _RE_LO, "per_robot.*.closed_loop_rate": _RE_LO,
    "per_robot.*.overshoot": _RE_UP, "per_robot.*.log10_overshoot": _RE_UP, "per_robot.*.x1_sup": _RE_UP,
    "per_robot.*.ultimate_bound": _RE_UP,
    "lyapunov.*.model": _CHK, "lyapunov.*.subsystem": _CHK, "lyapunov.*.equation": _CHK, "lyapunov.*.route": _CHK,
    "lyapunov.*.gains.*": _CHK, "lyapunov.*.A0.*.*": _CHK, "lyapunov.*.A1.*.*": _CHK,
    "lyapunov.*.rate": Field("checked", "<="), "lyapunov.*.pmin": Field("checked", "<="),
    "lyapunov.*.pmax": Field("checked", ">="), "lyapunov.*.nodes.*.*.*": _CHK, "lyapunov.*.w0": _CHK,
    "lyapunov.*.interval.*": _CHK, "lyapunov.*.period": _CHK, "lyapunov.*.segments.*.*": _CHK,
    # route (d): the constants its check recomputes rate, p_min, p_max from ...
    **{f"lyapunov.*.pe_bound.{k}": _CHK for k in ("mu", "T", "bw", "bd", "delta", "a", "fraction", "conservative")},
    # ... and what that check does not read: the proof's intermediate transition bound (lambda, k), labels
    **{f"lyapunov.*.pe_bound.{k}": _INFO for k in ("lambda", "k", "pe_method", "theorem")},
    "robustness.robot": _IN, "robustness.bound": _IN_LO, "robustness.ultimate_bounds.*": _RE_UP,
    "robustness.channel": _RE, "robustness.method.*": _RE, "robustness.note": _INFO,
    "margins.target_rate": _IN_LO, "margins.rate_margin": _RE_LO,
    "composition.bv0": _RE_UP, "composition.om.*": _RE_UP, "composition.nu.*": _RE_UP,
    "composition.leaders.*": _IN,
    "gains.*.*": _IN, "conservative": _RE,
    "necessity": _INFO, "necessity.*": _INFO, "necessity.*.*": _INFO,
    # [certify] gain_tolerance (issue 13): region certificates of the boxes around each robot's gains
    "tolerance.gain_tolerance": _IN_LO, "tolerance.closed_loop_rate": _RE_LO, "tolerance.per_robot.*": _ST,
    "tolerance.boxes.*.gains.*.*": _RE, "tolerance.boxes.*.rate": _RE_LO,
    **{f"tolerance.boxes.*.{s}.subsystem": _CHK for s in ("nominal", "heading")},
    **{f"tolerance.boxes.*.{s}.rate": Field("checked", "<=") for s in ("nominal", "heading")},
    **{f"tolerance.boxes.*.{s}.pmin": Field("checked", "<=") for s in ("nominal", "heading")},
    **{f"tolerance.boxes.*.{s}.pmax": Field("checked", ">=") for s in ("nominal", "heading")},
    **{f"tolerance.boxes.*.{s}.P.*.*": _CHK for s in ("nominal", "heading")},
    # [limits] (issue 13): command bounds through the envelope; the simulation search is informational
    "limits.limits.*": _IN, "limits.largest_ball": _RE_LO, "limits.holds_on_certified_ball": _RE,
    "limits.bounds_ball": _RE, "limits.bounds.*.*": _RE_UP,
    "limits.search": _INFO, "limits.search.*": _INFO, "limits.search.*.*": _INFO,
    # the offset schedule (13): the formation's offsets from t0, then every switch (input) ...
    "schedule.*.start": _IN, "schedule.*.offsets.*.*": _IN,
    # ... and the certified separation over it (certification/separation.py), recomputed
    "separation.phases.*.start": _RE, "separation.phases.*.offsets.*.*": _RE,
    "separation.phases.*.ball_radius": _RE_UP, "separation.phases.*.min_distance": _RE_LO,
    "separation.phases.*.closest_pair.*": _RE, "separation.collision_free": _RE,
    "separation.collision_free_radius": _RE_LO, "separation.first_phase_radius": _RE_LO, "separation.note": _INFO,
    # the sampled-data section (certify --sample-time): H is an input, the certificates are checked exactly
    # (certification/sampled.py), the rates and max_sample_time recomputed from them
    "sampled.sample_time": _IN, "sampled.rate": _RE_LO, "sampled.nominal_rate": _RE_LO,
    "sampled.heading_rate": _RE_LO, "sampled.max_sample_time": _RE, "sampled.limit_rate": _RE_LO,
    "sampled.note": _INFO,
    **{f"sampled.{part}.*.{k}": _CHK for part in ("certificates", "limit")
       for k in ("model", "subsystem", "equation", "gains.*", "w0", "sample_time", "Ac.*.*", "Bs.*.*", "P.*.*",
                 "pieces")},
    **{f"sampled.{part}.*.{k}": Field("checked", sense) for part in ("certificates", "limit")
       for k, sense in (("rate", "<="), ("pmin", "<="), ("pmax", ">="), ("gamma2", ">="))},
    # measured tightness (certified rate / numeric estimate, the "conservative" label): a simulation, not a proof
    "tightness": _INFO,
    # the falsification search beside the bounds (certify --search): simulations, not proofs
    "search": _INFO,
}


def field_of(path: tuple) -> Field | None:
    """The :class:`Field` of a leaf path (a tuple of keys and list indices), or None if undeclared.

    The most specific pattern wins (fewest ``*``); a pattern whose field is informational
    also covers everything below it.  A key that is no literal component of any pattern (a
    robot number, a list index, a certificate id) can only be matched by ``*``, so it is looked
    up as ``*``: the answer is the same, and the lookups of a 10 000-robot file are a few dozen
    distinct ones instead of one scan of the schema per leaf.
    """
    literals = _schema_literals()
    return _field_of(tuple(p if p in literals else "*" for p in map(str, path)))


@lru_cache(maxsize=1)
def _schema_literals() -> frozenset[str]:
    """Every non-``*`` component of a :data:`SCHEMA` pattern."""
    return frozenset(c for pattern in SCHEMA for c in pattern.split(".") if c != "*")


@lru_cache(maxsize=1 << 16)
def _field_of(parts: tuple[str, ...]) -> Field | None:
    best: tuple[int, Field] | None = None
    for pattern, fld in SCHEMA.items():
        pat = pattern.split(".")
        if len(pat) > len(parts) or (len(pat) < len(parts) and fld.kind != "informational"):
            continue
        if all(a == "*" or a == b for a, b in zip(pat, parts)):
            score = (len(pat) == len(parts), -pat.count("*"))
            if best is None or score > best[0]:
                best = (score, fld)
    return None if best is None else best[1]


def save_certificate(cert: Certificate, path: str | Path) -> Path:
    """Write ``cert`` as JSON (atomically)."""
    path = Path(path)
    write_text_atomic(path, json.dumps(cert.to_json(), indent=1) + "\n")
    return path


def save_certificates(certs: "tuple[Certificate, ...] | list[Certificate]", path: str | Path) -> Path:
    """Write one certificate as itself, several as one :data:`SET_FORMAT` file ``{"format", "certificates"}``."""
    certs = tuple(certs)
    if len(certs) == 1:
        return save_certificate(certs[0], path)
    path = Path(path)
    data = {"format": SET_FORMAT, "certificates": [c.to_json() for c in certs]}
    write_text_atomic(path, json.dumps(data, indent=1) + "\n")
    return path


def _read_json(path: str | Path) -> Any:
    p = Path(path)
    if not p.is_file():
        raise SpecError(str(path), "no such certificate file")
    try:
        return json.loads(p.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as err:
        raise SpecError(str(path), f"invalid JSON: {err}") from None


def certificates_from_json(data: Any) -> tuple[Certificate, ...]:
    """The certificates of a file's JSON: one certificate, or a :data:`SET_FORMAT` set of them."""
    if isinstance(data, Mapping) and data.get("format") == SET_FORMAT:
        if set(data) != {"format", "certificates"} or not isinstance(data["certificates"], list) \
                or not data["certificates"]:
            raise MalformedCertificate(f"a {SET_FORMAT} file has the keys format and certificates (a non-empty list)")
        out = []
        for k, c in enumerate(data["certificates"]):
            try:
                out.append(Certificate.from_json(c))
            except MalformedCertificate as err:
                model = c.get("model") if isinstance(c, Mapping) else None
                raise MalformedCertificate(f"certificates[{k}] ({model!r:.20}): {err.problem}") from None
        return tuple(out)
    return (Certificate.from_json(data),)


def load_certificates(path: str | Path) -> tuple[Certificate, ...]:
    """Read a certificate file (one certificate or a set); unreadable input raises :class:`SpecError`,
    a malformed certificate :class:`MalformedCertificate`."""
    return certificates_from_json(_read_json(path))


def load_certificate(path: str | Path) -> Certificate:
    """Read a file holding one certificate; malformed input raises :class:`SpecError`."""
    certs = load_certificates(path)
    if len(certs) != 1:
        raise SpecError(str(path), f"holds {len(certs)} certificates; read it with load_certificates")
    return certs[0]
