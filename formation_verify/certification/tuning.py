"""Gains tuned for the best certified closed-loop rate (or the largest certified ball) under actuator limits.

:func:`tune` searches one gain set shared by every robot (the model's gains; parameters such as
m, j are kept) and returns the tuned set-up with its certificate from
:func:`~formation_verify.certification.certify`: what is reported is what that certificate
states, never the search's own estimate.

The search (Nelder-Mead on the logarithms of the gains, from the configured gains and
:data:`~formation_verify.defaults.TUNE_STARTS` scaled copies, each start an independent task of
``map_``) maximizes

* ``objective="rate"``, no limits: the closed-loop rate of the envelope, estimated by the
  spectral rates at the vertices of ``w_0``'s enclosure (an upper bound of any certified rate;
  :func:`~formation_verify.certification.regions.point_rate`) when ``w_0`` has one, otherwise the
  certified rate of every point (:func:`certified_rate`);
* ``objective="rate"`` with limits: the certified rate, penalized by ``rho* / rho`` when the
  largest ball ``rho*`` on which the limits hold (:mod:`~formation_verify.certification.limits`) is
  smaller than the configured ``ball_radius`` rho;
* ``objective="ball"`` (limits required): ``rho*``, penalized by ``rate / target`` below the
  configured ``target_rate``.

The winner's gains are rounded to :data:`~formation_verify.defaults.TUNE_DIGITS` significant
digits (exact rationals) and certified; that certificate decides.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, Callable, Iterable, Mapping

import numpy as np
import sympy as sp
from scipy.optimize import minimize

from formation_verify.certification.certificate import Certificate
from formation_verify.certification.pipeline import CertifyOptions, certify, options_from_spec
from formation_verify.certification.envelope import envelope_rate
from formation_verify.certification.regions import point_rate, w_interval
from formation_verify.certification.subsystem import select_certificate
from formation_verify.certification.limits import limits_hold_on_ball, limits_section
from formation_verify.defaults import TUNE_DIGITS, TUNE_GAIN_RANGE, TUNE_MAX_EVALUATIONS, TUNE_STARTS
from formation_verify.errors import SpecError
from formation_verify.models import get_model
from formation_verify.spec import Gains, Spec

__all__ = ["OBJECTIVES", "TuneResult", "tune", "with_gains", "certified_rate"]

#: What :func:`tune` can maximize.
OBJECTIVES = ("rate", "ball")


@dataclass(frozen=True)
class TuneResult:
    """The tuned set-up, its certificate, the objective and the certified value reached (rate or ball)."""

    spec: Spec
    certificate: Certificate
    objective: str
    value: float
    evaluations: int

    @property
    def gains(self) -> dict[str, sp.Rational]:
        return {g: self.spec.gains.of(g, 1) for g in get_model(self.spec.model).gains}


def with_gains(spec: Spec, gains: Mapping[str, Any], limits: Mapping[str, Any] | None = None) -> Spec:
    """``spec`` with every robot's ``gains`` replaced (others kept) and ``[limits]`` merged with ``limits``."""
    values = {name: tuple(spec.gains[name]) for name in spec.gains.names}
    for name, v in gains.items():
        values[name] = (sp.Rational(str(v)),) * spec.robots
    extra = {k: dict(v) for k, v in spec.extra.items()}
    if limits:
        extra["limits"] = {**extra.get("limits", {}), **{k: sp.sstr(sp.Rational(str(v))) for k, v in limits.items()}}
    return Spec(spec.model, spec.robots, spec.reference, Gains(values, spec.robots), spec.formation,
                source=spec.source, extra=extra)


def certified_rate(model: str, gains: Mapping[str, Any], w0: sp.Expr) -> float:
    """The closed-loop rate certified for a robot with ``gains``: exactly re-checked nominal and heading
    certificates (:func:`~formation_verify.certification.subsystem.select_certificate`) combined by
    :func:`~formation_verify.certification.envelope.envelope_rate`; 0 when either is not certified."""
    if any(sp.Rational(str(v)) <= 0 for v in gains.values()):
        return 0.0
    nominal = select_certificate(model, "nominal", gains, w0).certificate
    heading = select_certificate(model, "heading", gains, w0).certificate
    if nominal is None or heading is None:
        return 0.0
    return float(envelope_rate(nominal.rate, heading.rate))


def _rounded(x: float) -> sp.Rational:
    return sp.Rational(f"{x:.{TUNE_DIGITS}g}")


@dataclass(frozen=True)
class _Objective:
    """The penalized objective of one start (module docstring); picklable for a parallel map."""

    spec: Spec
    names: tuple[str, ...]
    objective: str
    limits: tuple
    fast: bool

    def value(self, logg: np.ndarray) -> float:
        lo, hi = (math.log(x) for x in TUNE_GAIN_RANGE)
        if np.any(logg < lo) or np.any(logg > hi) or not np.all(np.isfinite(logg)):
            return 0.0
        gains = {n: _rounded(math.exp(x)) for n, x in zip(self.names, logg)}
        if any(g <= 0 for g in gains.values()):
            return 0.0
        model, w0 = self.spec.model, self.spec.reference.w0_expr
        if self.fast and not self.limits:
            iv = w_interval(w0)
            return max(0.0, point_rate(model, {k: str(v) for k, v in gains.items()}, iv))
        rate = certified_rate(model, gains, w0)
        if not self.limits or rate <= 0:
            return rate
        rho_star = self._ball(gains)
        opts = options_from_spec(self.spec)
        rho = float(opts.ball_radius)
        if self.objective == "rate":
            return rate * min(1.0, rho_star / rho)
        target = float(opts.target_rate)
        return rho_star * (1.0 if target <= 0 or rate >= target else rate / target)

    def _ball(self, gains: Mapping[str, Any]) -> float:
        spec = with_gains(self.spec, gains)
        # no separation radius search per candidate (phases=()): the ball only needs the envelope, and the
        # search recomputes it several times (measured 1.08 s -> 0.19 s a certify on the paper set-up)
        cert = certify(spec, CertifyOptions(**{**_opts_dict(options_from_spec(spec)), "limits": (), "phases": ()}))
        if not cert.certified:
            return 0.0
        if self.objective == "rate" and limits_hold_on_ball(spec, cert.lyapunov, cert.per_robot, cert.composition,
                                                             cert.ball_radius, dict(self.limits)):
            # the rate objective's penalty is min(1, rho*/rho): 1 once the limits hold on rho itself, so the
            # bisection for rho* (about 30 envelopes, most of tune's time) is needed only when they do not
            return float(Fraction(str(cert.ball_radius)))
        data = limits_section(spec, cert.lyapunov, cert.per_robot, cert.composition, cert.ball_radius,
                              dict(self.limits))
        return 0.0 if data["largest_ball"] == "none" else float(Fraction(data["largest_ball"]))

    def __call__(self, start: np.ndarray) -> tuple[float, tuple[float, ...], int]:
        res = minimize(lambda x: -self.value(x), start, method="Nelder-Mead",
                       options={"maxfev": TUNE_MAX_EVALUATIONS if self.fast and not self.limits
                                else max(20, TUNE_MAX_EVALUATIONS // 8),
                                "xatol": 1e-4, "fatol": 1e-6, "initial_simplex": _simplex(start)})
        return -float(res.fun), tuple(float(v) for v in res.x), int(res.nfev)


def _opts_dict(opts: CertifyOptions) -> dict:
    return {f: getattr(opts, f) for f in CertifyOptions.__dataclass_fields__}


def _simplex(start: np.ndarray) -> np.ndarray:
    """A simplex of relative steps (+40 % per gain) around ``start`` (log space)."""
    pts = [start]
    for k in range(len(start)):
        p = start.copy()
        p[k] += math.log(1.4)
        pts.append(p)
    return np.array(pts)


def tune(spec: Spec, *, objective: str = "rate", limits: Mapping[str, Any] | None = None,
         map_: Callable[[Callable, Iterable], Iterable] = map) -> TuneResult:
    """Tune ``spec``'s gains (module docstring); ``limits`` override ``[limits]``.  ``SpecError`` for bad input."""
    if objective not in OBJECTIVES:
        raise SpecError("--objective", f"expected one of {', '.join(OBJECTIVES)}, got {objective!r}")
    merged = with_gains(spec, {}, limits)
    opts = options_from_spec(merged)  # validates [certify] and [limits]
    if objective == "ball" and not opts.limits:
        raise SpecError("--objective", "objective ball needs actuator limits ([limits] or --limits)")
    names = tuple(get_model(spec.model).gains)
    fast = w_interval(spec.reference.w0_expr) is not None
    f = _Objective(merged, names, objective, opts.limits, fast)
    base = np.array([math.log(float(spec.gains.of(n, 1))) if spec.gains.of(n, 1) > 0 else 0.0 for n in names])
    starts = [base + math.log(s) for s in (1.0,) + TUNE_STARTS]
    results = list(map_(f, starts))
    evaluations = sum(r[2] for r in results)
    ranked = sorted(results, key=lambda r: -r[0])
    best_cert, best_spec, best_value = None, None, -1.0
    for value, logg, _ in ranked:
        gains = {n: _rounded(math.exp(x)) for n, x in zip(names, logg)}
        cand = with_gains(merged, gains)
        cert = certify(cand)
        got = _value(cert, objective)
        if cert.certified and got > best_value:
            best_cert, best_spec, best_value = cert, cand, got
        if best_cert is not None:
            break
    if best_cert is None:  # nothing certified: report the configured set-up's certificate and why
        cert = certify(merged)
        return TuneResult(merged, cert, objective, _value(cert, objective), evaluations)
    return TuneResult(best_spec, best_cert, objective, best_value, evaluations)


def _value(cert: Certificate, objective: str) -> float:
    if not cert.certified:
        return 0.0
    if objective == "rate":
        return float(cert.closed_loop_rate)
    return float(Fraction(cert.limits["largest_ball"]))
