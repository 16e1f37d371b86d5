"""Route selection for one subsystem (20)/(32) or (17b)/(30): an exactly re-checked certificate, or why not.

The routes of :data:`formation_verify.certification.routes.REGISTRY` are consulted in preference
order.  Every preferred route that accepts ``(family, w0)`` proposes (a route may withdraw by
returning no proposal); each proposal is rounded exactly and decided by
:func:`~formation_verify.certification.routes.check_lyapunov`; the best re-checked rate is kept.
Fallback routes (route (d)) are consulted only when no preferred route produced a proposal.
The answer is a typed :class:`Selection`.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any, Mapping

import sympy as sp

import formation_verify.certification.routes as routes
from formation_verify.certification.certificate import LyapunovCertificate
from formation_verify.certification.family import family
from formation_verify.certification.routes import check_lyapunov

__all__ = ["Outcome", "Selection", "select_certificate", "remember"]


class Outcome(str, enum.Enum):
    """How a subsystem's route selection ended (string-valued)."""

    CERTIFIED = "certified"
    #: a preferred route applied but neither its solver nor the exact re-check gave a certificate
    SOLVER_FAILED = "solver-failed"
    #: only fallback routes applied and they refused (their hypotheses fail or are not established)
    REFUSED = "refused"


@dataclass(frozen=True)
class Selection:
    """The outcome of :func:`select_certificate`: the certificate (if any), the reason, the outcome."""

    certificate: LyapunovCertificate | None
    reason: str
    outcome: Outcome

    @property
    def found(self) -> bool:
        return self.certificate is not None


_CACHE: dict = {}


def _key(fam: Any, w0: sp.Expr) -> tuple:
    return (fam.model, fam.subsystem, tuple(sorted((k, str(v)) for k, v in fam.gains.items())),
            sp.srepr(w0) if fam.depends_on_w else "", tuple(r.name for r in routes.REGISTRY))


def select_certificate(model: str, subsystem: str, gains: Mapping[str, Any], w0: sp.Expr) -> Selection:
    """An exactly re-checked certificate of ``x' = A(w_0(t)) x`` for the subsystem, or the reason there is none."""
    fam = family(model, subsystem, gains)
    w0 = sp.sympify(w0)
    key = _key(fam, w0)
    if key not in _CACHE:
        _CACHE[key] = _select(fam, w0)
    return _CACHE[key]


def remember(model: str, subsystem: str, gains: Mapping[str, Any], w0: sp.Expr, selection: Selection) -> None:
    """Make :func:`select_certificate` of these arguments return ``selection`` in this process.

    For a parallel sweep: each distinct subsystem is selected once, by some worker process,
    and the selections are shipped to the processes that assemble the grid points.  Only a
    :class:`Selection` that :func:`select_certificate` returned for the same arguments may be
    remembered (its certificate passed the exact re-check where it was made); a selection
    whose certificate is for other data is refused.
    """
    if not isinstance(selection, Selection):
        raise TypeError(f"expected a Selection, got {type(selection).__name__}")
    fam = family(model, subsystem, gains)
    cert = selection.certificate
    w0 = sp.sympify(w0)
    if cert is not None and ((cert.model, cert.subsystem) != (model, subsystem)
                             or {k: str(v) for k, v in cert.gains.items()} != {k: str(v) for k, v in fam.gains.items()}
                             or (fam.depends_on_w and cert.w0 != sp.sstr(w0))):
        raise ValueError(f"the selection's certificate is not for {model} {subsystem} with gains {dict(fam.gains)}"
                         + (f" and w0 = {w0}" if fam.depends_on_w else ""))
    _CACHE.setdefault(_key(fam, w0), selection)


def _select(fam: Any, w0: sp.Expr) -> Selection:
    proposals = []
    for route in routes.REGISTRY:
        if not route.fallback and route.accepts(fam, w0):
            proposal = route.propose(fam, w0)
            if proposal is not None:
                proposals.append(proposal)
    if not proposals:
        return _fallback(fam, w0)
    best, reason = None, "no candidate"
    for p in proposals:
        if not p.found:
            reason = f"solver could not certify {fam.equation} ({p.route}): {p.status}"
            continue
        chk = check_lyapunov(p.certificate)
        if not chk.holds:
            reason = f"exact re-check of {fam.equation} ({p.route}) failed: {chk.evidence}"
            continue
        if best is None or p.certificate.rate_float > best.rate_float:
            best = p.certificate
    if best is None:
        return Selection(None, reason, Outcome.SOLVER_FAILED)
    return Selection(best, "exact re-check passed", Outcome.CERTIFIED)


def _fallback(fam: Any, w0: sp.Expr) -> Selection:
    reason = f"no route applies to {fam.equation} with w0 = {w0}"
    for route in routes.REGISTRY:
        if not route.fallback:
            continue
        pre = f"route {route.label} {route.name} for w0 = {w0} (no preferred route applies)"
        acc = route.accepts(fam, w0)
        if not acc:
            reason = f"{pre}: {acc.reason}"
            continue
        p = route.propose(fam, w0)
        if p is None or not p.found:
            reason = f"{pre}: {'withdrawn' if p is None else p.status}"
            continue
        chk = check_lyapunov(p.certificate)
        if not chk.holds:
            reason = f"{pre}: exact re-check failed: {chk.evidence}"
            continue
        kind = "conservative bound, " if route.conservative else ""
        return Selection(p.certificate, f"{pre}: {kind}exact re-check passed", Outcome.CERTIFIED)
    return Selection(None, reason, Outcome.REFUSED)
