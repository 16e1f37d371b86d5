"""Certificate data model and its JSON form.

A :class:`LyapunovCertificate` holds one subsystem's exact rational Lyapunov data
(route, rate, nodes P_k, enclosures); a :class:`Certificate` is the whole closed loop:
hypotheses with verdicts, PE constants, per-robot rates and envelopes, robustness
bound, and the Lyapunov certificates it was composed from.  Everything numeric that
the checker relies on is stored as exact rational text (``"p/q"``).
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any, Mapping

from formation_verify.errors import SpecError

__all__ = ["FORMAT", "LyapunovCertificate", "Hypothesis", "RobotEnvelope", "Certificate",
           "save_certificate", "load_certificate"]

#: Format tag written into every certificate file.
FORMAT = "formation-verify-certificate/1"


@dataclass(frozen=True)
class LyapunovCertificate:
    """Exact data of ``V = x^T P(t) x`` with ``V' <= -2 rate V`` for one subsystem.

    Attributes
    ----------
    model, subsystem, equation, route : str
        e.g. ``"kinematic"``, ``"nominal"``, ``"(20)"``, ``"constant"``.
    gains : dict of str to str
        The exact gains the matrices were generated with.
    A0, A1 : list of list of str
        ``A(w) = A0 + w A1`` (re-derived and compared by the checker).
    rate, pmin, pmax : str
        Rational decay rate and bounds ``pmin I <= P_k <= pmax I``.
    nodes : list of matrices of str
        ``[P]`` or the periodic nodes ``P_0 .. P_{N-1}`` (``P_N = P_0``).
    w0 : str
        The reference ``w_0(t)`` (sympy text).
    interval : [str, str]
        ``[w, w]`` (constant), ``[a, b]`` (polytopic) or ``["0", "0"]`` (no w dependence).
    period : str or None
        The period T of the periodic route (sympy text, e.g. ``"2*pi"``).
    segments : list of [str, str]
        Enclosures of ``w_0`` on the N periodic segments.
    pe_bound : dict or None
        Route ``"pe-bound"`` (d) only: the constants ``mu, T, bw, bd, delta, a, fraction``
        of :func:`formation_verify.exact.pe_bound` (rational text; ``T`` sympy text), the
        transition bound ``lambda, k`` and ``conservative: true``.  ``nodes`` is empty: the
        Lyapunov matrix is the converse one of that proof, known only through its bounds.
    """

    model: str
    subsystem: str
    equation: str
    route: str
    gains: dict
    A0: list
    A1: list
    rate: str
    pmin: str
    pmax: str
    nodes: list
    w0: str
    interval: list = field(default_factory=lambda: ["0", "0"])
    period: str | None = None
    segments: list = field(default_factory=list)
    pe_bound: dict | None = None

    @property
    def rate_float(self) -> float:
        return float(Fraction(self.rate))

    @property
    def overshoot(self) -> float:
        """``k = sqrt(pmax / pmin)``: ``|x(t)| <= k e^{-rate (t - t0)} |x(t0)|``."""
        return math.sqrt(float(Fraction(self.pmax) / Fraction(self.pmin)))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "LyapunovCertificate":
        names = cls.__dataclass_fields__
        unknown = set(data) - set(names)
        if unknown:
            raise SpecError("certificate", f"unknown Lyapunov certificate keys {sorted(unknown)}")
        missing = [n for n in ("model", "subsystem", "equation", "route", "gains", "A0", "A1", "rate",
                               "pmin", "pmax", "nodes", "w0") if n not in data]
        if missing:
            raise SpecError("certificate", f"Lyapunov certificate misses {missing}")
        return cls(**{k: data[k] for k in data})


@dataclass(frozen=True)
class Hypothesis:
    """One checked hypothesis: name, equation numbers, verdict, evidence."""

    name: str
    equations: str
    verdict: str
    evidence: str


@dataclass(frozen=True)
class RobotEnvelope:
    """Robot i's rates and envelope ``|e_i(t)| <= K e^{-rate (t - t0)} |e_i(t0)|`` on the ball."""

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


@dataclass
class Certificate:
    """The closed-loop certificate written by ``formation-verify certify --json``."""

    certified: bool
    model: str
    robots: int
    reference: dict
    reason: str | None
    hypotheses: list
    pe: dict
    bounds: dict
    nominal_rate: float | None = None
    heading_rate: float | None = None
    closed_loop_rate: float | None = None
    overshoot: float | None = None
    log10_overshoot: float | None = None
    ball_radius: str = "1"
    route: str | None = None
    per_robot: list = field(default_factory=list)
    lyapunov: dict = field(default_factory=dict)
    robustness: dict = field(default_factory=dict)
    margins: dict = field(default_factory=dict)
    composition: dict = field(default_factory=dict)
    gains: dict = field(default_factory=dict)
    conservative: bool = False
    necessity: dict | None = None
    format: str = FORMAT

    def to_json(self) -> dict:
        out = asdict(self)
        out["lyapunov"] = {k: (asdict(v) if isinstance(v, LyapunovCertificate) else v)
                           for k, v in self.lyapunov.items()}
        return _finite(out)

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
            kwargs["lyapunov"] = {k: LyapunovCertificate.from_dict(v) for k, v in data.get("lyapunov", {}).items()}
            return cls(**kwargs)
        except TypeError as err:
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
