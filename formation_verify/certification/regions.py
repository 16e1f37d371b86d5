"""Region certificates: one decay rate certified for every gain of a box at once, (20)/(32) and (17b)/(30).

Soundness
---------
For a subsystem ``x' = A(g, w) x`` the derivation gives ``A = A0(g) + w A1(g)``
(:func:`~formation_verify.certification.family.gain_dependence`); :func:`multi_affine` checks on
that derivation that every entry is a polynomial of degree at most 1 in each gain (the
paper's matrices are affine: ``[[-c2, w], [-w, 0]]``, ``-c1``, ``[[0, -1, w], [c3, -c4, 0],
[-w, 0, 0]]``, ``[[0, -1], [c5, -c6]]``).  For one fixed symmetric ``P`` the matrix
``M(g, w) = A^T P + P A + 2 lambda P`` is then multi-affine in ``(g, w)``, and so is
``x^T M x`` for every ``x``; a multi-affine function on a box attains its maximum at a vertex.
Hence ``M <= 0`` at every vertex of ``box x [w_lo, w_hi]`` gives ``M <= 0`` on the whole box:
``V = x^T P x`` has ``V' <= -2 lambda V`` for every constant gain in the box and every
``w_0(t)`` with values in ``[w_lo, w_hi]``.  Each vertex is decided by the route checker of the
registry (:func:`~formation_verify.certification.routes.check_lyapunov`, route ``constant`` (a)
when ``w_lo = w_hi`` or A does not depend on w, ``polytopic`` (b) otherwise): the vertex's
``A(w)`` regenerated from the derivation, ``P`` positive definite with ``p_min I <= P <= p_max I``,
the vertex LMIs by principal minors, and ``w_0``'s enclosure inside ``[w_lo, w_hi]``.

A box's closed-loop rate is :func:`~formation_verify.certification.envelope.envelope_rate` of
its nominal and heading rates (the rate :func:`~formation_verify.certification.certify` states
for any gain set whose certificates are these ``P``).  Because the subsystem certificates of
different robots are independent, a box certifies every robot whose gains lie in the box,
equal or not.  The gains outside the box are ``fixed`` (the set-up's robot 1 values).  No
transient constant K is stated for a region (K also depends on the gains through (15)/(24)).

:func:`cover` is a branch and bound over a domain of gains: a box whose sampled pointwise
rates (vertices and centre; the spectral rate for constant ``w``, an upper bound of any
common-P rate) are all at or above the target is proposed a common P (cvxpy + Clarabel,
float stage) and kept if the exact check passes; otherwise it is halved along its widest
axis, down to :data:`~formation_verify.defaults.REGION_MAX_DEPTH`.  Only the exact check
decides; the samples only steer the search.  Regions need an exact interval enclosure of
``w_0`` (constant, or enclosed away from 0): a periodic ``w_0`` crossing 0 is refused
(:class:`RegionsRefused`).
"""
from __future__ import annotations

import itertools
import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import flint
import numpy as np
import sympy as sp

from formation_verify.arith import grid_down, grid_up, parse_q, q_of, q_str
from formation_verify.certification.certificate import Field, LyapunovCertificate, MalformedCertificate, freeze, thaw
from formation_verify.certification.envelope import envelope_rate, interconnection_structure
from formation_verify.certification.family import family, gain_dependence, spectral_rate
from formation_verify.certification.reference import pe_constants, sup_bound
from formation_verify.certification.routes import check_lyapunov
from formation_verify.certification.routes._sdp import DecayProblem
from formation_verify.certification.routes.base import fail, matrix_text, ok, round_nodes
from formation_verify.certification.routes.polytopic import enclosure
from formation_verify.claims import Check
from formation_verify.defaults import (BISECTION_TOL, LAMBDA_FRACTION, RATE_BACKOFF, REGION_BISECTION_STEPS,
                                       REGION_DEPTH_PER_AXIS, REGION_DROP_DEPTH, REGION_DROP_FRACTION, REGION_MAX_DEPTH)
from formation_verify.errors import SpecError
from formation_verify.expr import T, parse_expression
from formation_verify.files import write_text_atomic
from formation_verify.models import get_model, model_names

__all__ = ["FORMAT", "SCHEMA", "RegionsRefused", "BoxLyapunov", "Box", "RegionSet", "multi_affine", "w_interval",
           "vertices", "propose_box", "check_box", "certify_box", "box_rate", "point_rate", "cover", "recheck_regions",
           "apply_task", "regions_from_json", "load_regions", "save_regions", "is_regions_data", "field_of"]

#: Format tag of a regions file (``sweep --regions --out DIR`` writes ``DIR/regions.json``).
FORMAT = "formation-verify-regions/1"

QPair = tuple  # (lo, hi) of exact rationals (flint.fmpq)


class RegionsRefused(ValueError):
    """A set-up for which region certificates are not attempted (no interval enclosure of ``w_0``)."""


# ----------------------------------------------------------------------------------------------------
# records
# ----------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BoxLyapunov:
    """One ``P`` for one subsystem over a box: ``V = x^T P x``, ``V' <= -2 rate V`` at every vertex (exact text)."""

    subsystem: str
    rate: str
    pmin: str
    pmax: str
    P: tuple

    def __post_init__(self) -> None:
        object.__setattr__(self, "P", freeze(self.P))

    def to_json(self) -> dict:
        return {"subsystem": self.subsystem, "rate": self.rate, "pmin": self.pmin, "pmax": self.pmax,
                "P": thaw(self.P)}


@dataclass(frozen=True)
class Box:
    """A box of gains (name -> ``(lo, hi)`` rational text), its certified closed-loop rate, its two P."""

    gains: Mapping[str, tuple[str, str]]
    rate: str
    nominal: BoxLyapunov
    heading: BoxLyapunov

    def __post_init__(self) -> None:
        object.__setattr__(self, "gains", freeze(self.gains))

    def bounds(self) -> dict[str, QPair]:
        """The box as exact rationals."""
        return {k: (parse_q(lo), parse_q(hi)) for k, (lo, hi) in self.gains.items()}

    def to_json(self) -> dict:
        return {"gains": {k: list(v) for k, v in self.gains.items()}, "rate": self.rate,
                "nominal": self.nominal.to_json(), "heading": self.heading.to_json()}


@dataclass(frozen=True)
class RegionSet:
    """The boxes certified at or above ``target_rate`` over ``domain`` (``DIR/regions.json``).

    ``covered`` is the fraction of the domain's volume covered by the boxes (exact text; the
    boxes have disjoint interiors, checked).  ``interval`` is the enclosure ``[w_lo, w_hi]``
    of ``w_0`` used at the vertices.
    """

    model: str
    reference: Mapping[str, str]
    fixed: Mapping[str, str]
    domain: Mapping[str, tuple[str, str]]
    target_rate: str
    interval: tuple[str, str]
    boxes: tuple[Box, ...]
    covered: str
    format: str = FORMAT

    def __post_init__(self) -> None:
        for name in ("reference", "fixed", "domain", "interval", "boxes"):
            object.__setattr__(self, name, freeze(getattr(self, name)))

    @property
    def covered_float(self) -> float:
        return float(parse_q(self.covered).p) / float(parse_q(self.covered).q)

    def to_json(self) -> dict:
        return {"format": self.format, "model": self.model, "reference": dict(self.reference),
                "fixed": dict(self.fixed), "domain": {k: list(v) for k, v in self.domain.items()},
                "target_rate": self.target_rate, "interval": list(self.interval),
                "boxes": [b.to_json() for b in self.boxes], "covered": self.covered}


_IN, _CHK, _ST = Field("input"), Field("checked"), Field("structural")
_RE_LO = Field("recomputed", "<=")

#: What ``check`` does with every leaf of a regions file (same kinds as ``certificate.SCHEMA``).
SCHEMA: dict[str, Field] = {
    "format": _ST, "model": _IN, "reference.v0": _IN, "reference.w0": _IN, "fixed.*": _IN,
    "domain.*.*": _IN, "target_rate": Field("input", "<="), "interval.*": _CHK, "covered": _RE_LO,
    "boxes.*.gains.*.*": _IN, "boxes.*.rate": _RE_LO,
    **{f"boxes.*.{s}.subsystem": _ST for s in ("nominal", "heading")},
    **{f"boxes.*.{s}.rate": Field("checked", "<=") for s in ("nominal", "heading")},
    **{f"boxes.*.{s}.pmin": Field("checked", "<=") for s in ("nominal", "heading")},
    **{f"boxes.*.{s}.pmax": Field("checked", ">=") for s in ("nominal", "heading")},
    **{f"boxes.*.{s}.P.*.*": _CHK for s in ("nominal", "heading")},
}


def field_of(path: tuple) -> Field | None:
    """The :class:`~formation_verify.certification.certificate.Field` of a regions-file leaf, or None."""
    parts = tuple(str(p) for p in path)
    best = None
    for pattern, fld in SCHEMA.items():
        pat = pattern.split(".")
        if len(pat) == len(parts) and all(a == "*" or a == b for a, b in zip(pat, parts)):
            score = -pat.count("*")
            if best is None or score > best[0]:
                best = (score, fld)
    return None if best is None else best[1]


# ----------------------------------------------------------------------------------------------------
# the exact part
# ----------------------------------------------------------------------------------------------------


@lru_cache(maxsize=None)
def multi_affine(model: str, subsystem: str) -> Check:
    """Whether the derived ``A0(g), A1(g)`` are polynomials of degree <= 1 in each gain (the module docstring)."""
    A0, A1, syms = gain_dependence(model, subsystem)
    gens = tuple(syms.values())
    for M in (A0, A1):
        for e in M:
            e = sp.expand(e)
            if not e.is_polynomial(*gens) or any(sp.degree(e, s) > 1 for s in gens if e.has(s)):
                return fail(f"{model} {subsystem}: entry {e} of A(w) is not multi-affine in the gains")
    return ok(f"A(w) of the {model} {subsystem} subsystem is multi-affine in {', '.join(sorted(syms))}")


def relevant_gains(model: str, subsystem: str) -> tuple[str, ...]:
    """The gains that occur in the subsystem's matrix, sorted."""
    A0, A1, syms = gain_dependence(model, subsystem)
    free = A0.free_symbols | A1.free_symbols
    return tuple(sorted(name for name, s in syms.items() if s in free))


def w_interval(w0: sp.Expr) -> tuple[flint.fmpq, flint.fmpq] | None:
    """Exact ``[w_lo, w_hi]`` of ``w_0`` over t >= 0: ``(w, w)`` for a rational constant, the outward-rounded
    enclosure for a ``w_0`` enclosed away from 0 (route (b)), else None."""
    w0 = sp.sympify(w0)
    if not w0.has(T):
        if w0.is_Rational:
            q = flint.fmpq(int(w0.p), int(w0.q))
            return q, q
    box = enclosure(w0)
    if box is None or not (box[0].is_positive or box[1].is_negative):
        return None
    return grid_down(box[0]), grid_up(box[1])


def vertices(model: str, subsystem: str, box: Mapping[str, QPair], fixed: Mapping[str, Any]) -> list[dict[str, str]]:
    """The vertices of ``box`` in the gains of the subsystem (the other gains ``fixed``), as exact text maps."""
    names = relevant_gains(model, subsystem)
    axes = []
    for name in names:
        if name in box:
            lo, hi = q_of(box[name][0]), q_of(box[name][1])
            axes.append([lo] if lo == hi else [lo, hi])
        elif name in fixed:
            axes.append([q_of(sp.Rational(str(fixed[name])))])
        else:
            raise KeyError(f"gain {name} is neither in the box nor fixed")
    return [{n: q_str(v) for n, v in zip(names, combo)} for combo in itertools.product(*axes)]


def _route_of(fam: Any, interval: tuple[Any, Any]) -> tuple[str, tuple[str, str]]:
    if not fam.depends_on_w:
        return "constant", ("0", "0")
    lo, hi = q_of(interval[0]), q_of(interval[1])
    return ("constant" if lo == hi else "polytopic"), (q_str(lo), q_str(hi))


def check_box(model: str, box: Mapping[str, QPair], fixed: Mapping[str, Any], bl: BoxLyapunov, w0: str,
              interval: tuple[Any, Any]) -> Check:
    """Exact: ``bl`` certifies its subsystem at every vertex of ``box`` (module docstring), no solver."""
    if bl.subsystem not in ("nominal", "heading"):
        return fail(f"unknown subsystem {bl.subsystem!r:.20}")
    affine = multi_affine(model, bl.subsystem)
    if not affine.holds:
        return affine
    if any(not (q_of(lo) <= q_of(hi)) for lo, hi in box.values()):
        return fail("a box has lo > hi")
    verts = vertices(model, bl.subsystem, box, fixed)
    for v in verts:
        fam = family(model, bl.subsystem, v)
        route, iv = _route_of(fam, interval)
        lc = LyapunovCertificate(model, bl.subsystem, fam.equation, route, v, matrix_text(fam.A0),
                                 matrix_text(fam.A1), bl.rate, bl.pmin, bl.pmax, (bl.P,), w0, iv)
        try:
            chk = check_lyapunov(lc)
        except (ValueError, TypeError, ZeroDivisionError, KeyError, AttributeError) as err:
            return fail(f"malformed {bl.subsystem} certificate: {err}")
        if not chk.holds:
            return fail(f"{bl.subsystem} at the vertex {v}: {chk.evidence}")
    return ok(f"{bl.subsystem}: one P, rate {bl.rate} at all {len(verts)} gain vertices (exact)")


def box_rate(nominal: BoxLyapunov, heading: BoxLyapunov) -> flint.fmpq:
    """The closed-loop rate of a box: ``envelope_rate`` of its nominal and heading rates (exact)."""
    return envelope_rate(nominal.rate, heading.rate)


# ----------------------------------------------------------------------------------------------------
# the float proposal
# ----------------------------------------------------------------------------------------------------


def _vertex_matrices(model: str, subsystem: str, box: Mapping[str, QPair], fixed: Mapping[str, Any],
                     interval: tuple[Any, Any]) -> tuple[list[np.ndarray], Any]:
    mats, fam0 = [], None
    for v in vertices(model, subsystem, box, fixed):
        fam = family(model, subsystem, v)
        fam0 = fam0 or fam
        ws = sorted({float(q_of(interval[0])), float(q_of(interval[1]))}) if fam.depends_on_w else [0.0]
        mats += [fam.numeric(w) for w in ws]
    return mats, fam0


def propose_box(model: str, subsystem: str, box: Mapping[str, QPair], fixed: Mapping[str, Any], w0: sp.Expr,
                interval: tuple[Any, Any], floor: float = 0.0) -> BoxLyapunov | None:
    """A common P over the box's vertices at the largest rate found above ``floor`` (float stage), exactly
    re-checked by :func:`check_box`; None if there is none."""
    mats, fam0 = _vertex_matrices(model, subsystem, box, fixed, interval)
    upper = min(spectral_rate(A) for A in mats)
    lo = floor / (1 - 2 * RATE_BACKOFF) if floor > 0 else 0.0
    first = upper * (1 - 2 * BISECTION_TOL)
    if first <= lo:
        return None
    prob = DecayProblem(fam0.size, mats)
    best, P = first, prob.solve(first)
    if P is None:
        if lo > 0:
            P = prob.solve(lo)
            if P is None:
                return None
        best, hi = lo, first
        for _ in range(REGION_BISECTION_STEPS):
            mid = 0.5 * (best + hi)
            got = prob.solve(mid)
            if got is None:
                hi = mid
            else:
                best, P = mid, got
        if P is None:
            return None
    lc = round_nodes(fam0, "constant", best * (1 - RATE_BACKOFF), [P], w0, (0, 0))
    bl = BoxLyapunov(subsystem, lc.rate, lc.pmin, lc.pmax, lc.nodes[0])
    return bl if check_box(model, box, fixed, bl, sp.sstr(w0), interval).holds else None


@dataclass(frozen=True)
class _Setup:
    model: str
    w0: sp.Expr
    fixed: Mapping[str, Any]
    interval: tuple[Any, Any]
    target: float


@lru_cache(maxsize=4096)
def _heading(model: str, key: tuple, fixed: tuple, w0: str, interval: tuple, floor: float) -> BoxLyapunov | None:
    return propose_box(model, "heading", dict(key), dict(fixed), parse_expression(w0, key="w0"), interval, floor)


def certify_box(model: str, box: Mapping[str, QPair], fixed: Mapping[str, Any], w0: sp.Expr,
                interval: tuple[Any, Any], target: float = 0.0) -> Box | None:
    """A :class:`Box` whose closed-loop rate is at least ``target``, every part exactly re-checked, or None."""
    floor_h = target
    nominal = propose_box(model, "nominal", box, fixed, w0, interval, target)
    if nominal is None:
        return None
    hkey = tuple(sorted((k, (q_of(v[0]), q_of(v[1]))) for k, v in box.items()
                        if k in relevant_gains(model, "heading")))
    hfixed = tuple(sorted((k, str(v)) for k, v in fixed.items()))
    heading = _heading(model, hkey, hfixed, sp.sstr(w0), tuple(q_of(x) for x in interval), floor_h)
    if heading is None:
        return None
    rate = box_rate(nominal, heading)
    if float(rate) < target or rate <= 0:
        return None
    return Box({k: (q_str(lo), q_str(hi)) for k, (lo, hi) in box.items()}, q_str(rate), nominal, heading)


def point_rate(model: str, gains: Mapping[str, Any], interval: tuple[Any, Any]) -> float:
    """Upper bound of any common-P closed-loop rate at one gain point (spectral rates at the w vertices)."""
    rates = []
    for subsystem in ("nominal", "heading"):
        fam = family(model, subsystem, {k: v for k, v in gains.items()})
        ws = sorted({float(q_of(interval[0])), float(q_of(interval[1]))}) if fam.depends_on_w else [0.0]
        rates.append(min(spectral_rate(fam.numeric(w)) for w in ws))
    l1, l2 = rates
    f = LAMBDA_FRACTION[0] / LAMBDA_FRACTION[1]
    return min(l1, l2, f * max(l1, l2))


def _samples(box: Mapping[str, QPair], fixed: Mapping[str, Any]) -> list[dict[str, str]]:
    names = sorted(box)
    corners = itertools.product(*[[box[n][0], box[n][1]] for n in names])
    centre = [(box[n][0] + box[n][1]) / 2 for n in names]
    base = {k: str(v) for k, v in fixed.items()}
    return [{**base, **{n: q_str(x) for n, x in zip(names, pt)}} for pt in list(corners) + [centre]]


def _decide(setup: _Setup, node: tuple[dict[str, QPair], int]) -> Box | str:
    """One node ``(box, depth)`` of the branch and bound: a certified :class:`Box`, ``"split"`` or ``"drop"``."""
    box, depth = node
    rates = [point_rate(setup.model, g, setup.interval) for g in _samples(box, setup.fixed)]
    if depth >= REGION_DROP_DEPTH * len(box) and max(rates) < REGION_DROP_FRACTION * setup.target:
        return "drop"  # a heuristic: it only steers the search (coverage), never what is certified
    if min(rates) < setup.target:
        return "split"
    got = certify_box(setup.model, box, setup.fixed, setup.w0, setup.interval, setup.target)
    return "split" if got is None else got


def _halves(box: dict[str, QPair], domain: Mapping[str, QPair]) -> list[dict[str, QPair]]:
    name = max(sorted(box), key=lambda n: (box[n][1] - box[n][0]) / (domain[n][1] - domain[n][0]))
    lo, hi = box[name]
    mid = (lo + hi) / 2
    return [{**box, name: (lo, mid)}, {**box, name: (mid, hi)}]


def _volume(box: Mapping[str, QPair]) -> flint.fmpq:
    v = flint.fmpq(1)
    for lo, hi in box.values():
        v *= (q_of(hi) - q_of(lo))
    return v


def _premises(model: str, reference: Mapping[str, str], gains: Mapping[str, Any]) -> Check:
    """The gain-independent hypotheses of the envelope: (19) of v0, w0, w0', PE (11), interconnection (38)."""
    v0 = parse_expression(str(reference["v0"]), key="reference.v0")
    w0 = parse_expression(str(reference["w0"]), key="reference.w0")
    for expr, label in ((v0, "v0"), (w0, "w0"), (sp.diff(w0, T), "w0'")):
        chk, _ = sup_bound(expr, T, label=label)
        if not chk.holds:
            return fail(f"(19): {chk.evidence}")
    pe = pe_constants(w0, T)
    if not pe.check.holds:
        return fail(f"(11): {pe.check.evidence}")
    chk = interconnection_structure(model)[0]
    if not chk.holds:
        return fail(f"interconnection: {chk.evidence}")
    return ok("(19), (11) and the interconnection structure hold")


def cover(model: str, reference: Mapping[str, str], fixed: Mapping[str, Any], domain: Mapping[str, tuple[Any, Any]],
          target: float, *, max_depth: int | None = None,
          map_: Callable[[Callable, Iterable], Iterable] = map) -> RegionSet:
    """Branch and bound (module docstring): certified boxes at or above ``target`` inside ``domain``.

    ``domain``: gain name -> ``(lo, hi)`` (exact, ``0 < lo < hi``); ``fixed``: every other gain of
    the model (exact).  ``max_depth``: halvings in all (default :data:`~formation_verify.defaults.REGION_MAX_DEPTH`
    for one gain, plus :data:`~formation_verify.defaults.REGION_DEPTH_PER_AXIS` per further gain).  ``map_`` evaluates the nodes of one level (the builtin ``map``, or a
    parallel engine's map with the same signature).  Raises :class:`RegionsRefused` when
    ``w_0`` has no interval enclosure or a premise fails, ``SpecError`` for bad names.
    """
    gains = get_model(model).gains
    for name in domain:
        if name not in gains:
            raise SpecError("--x", f"gain {name!r} is not a gain of the {model} model ({', '.join(gains)})")
    missing = [g for g in gains if g not in domain and g not in fixed]
    if missing:
        raise SpecError("gains", f"no value for {', '.join(missing)}")
    qdom = {k: (q_of(sp.Rational(str(lo))), q_of(sp.Rational(str(hi)))) for k, (lo, hi) in domain.items()}
    for k, (lo, hi) in qdom.items():
        if not 0 < lo < hi:
            raise SpecError("--x", f"{k}: expected 0 < LO < HI, got {q_str(lo)}:{q_str(hi)}")
    qfixed = {k: q_str(q_of(sp.Rational(str(v)))) for k, v in fixed.items() if k in gains and k not in domain}
    w0 = parse_expression(str(reference["w0"]), key="reference.w0")
    interval = w_interval(w0)
    if interval is None:
        raise RegionsRefused(f"w0 = {w0} has no exact interval enclosure excluding 0 over t >= 0: region "
                             "certificates need a constant w0 or one enclosed away from 0")
    corner = {**qfixed, **{k: q_str(lo) for k, (lo, _) in qdom.items()}}
    pre = _premises(model, reference, corner)
    if not pre.holds:
        raise RegionsRefused(pre.evidence)
    setup = _Setup(model, w0, qfixed, interval, float(target))
    if max_depth is None:
        max_depth = REGION_MAX_DEPTH + REGION_DEPTH_PER_AXIS * (len(qdom) - 1)
    level, boxes = [(qdom, 0)], []
    while level:
        results = list(map_(_Decider(setup), level))
        nxt = []
        for (box, depth), res in zip(level, results):
            if isinstance(res, Box):
                boxes.append(res)
            elif res == "split" and depth < max_depth:
                nxt += [(h, depth + 1) for h in _halves(box, qdom)]
        level = nxt
    boxes.sort(key=lambda b: tuple(parse_q(b.gains[k][0]) for k in sorted(b.gains)))
    covered = sum((_volume(b.bounds()) for b in boxes), flint.fmpq(0)) / _volume(qdom)
    return RegionSet(model, {"v0": str(reference["v0"]), "w0": str(reference["w0"])}, qfixed,
                     {k: (q_str(lo), q_str(hi)) for k, (lo, hi) in qdom.items()}, q_str(_target_q(target)),
                     (q_str(interval[0]), q_str(interval[1])), tuple(boxes), q_str(covered))


@dataclass(frozen=True)
class _Decider:
    """Picklable ``box -> _decide(setup, box)`` for a parallel map."""

    setup: _Setup

    def __call__(self, node: tuple[dict[str, QPair], int]) -> Box | str:
        return _decide(self.setup, node)


def apply_task(fn: Callable[[Any], Any], item: Any) -> Any:
    """``fn(item)``: the module-level task through which a parallel engine maps a picklable callable."""
    return fn(item)


def _target_q(target: Any) -> flint.fmpq:
    return q_of(sp.nsimplify(target) if isinstance(target, float) else sp.Rational(str(target)))


# ----------------------------------------------------------------------------------------------------
# the check of a regions file
# ----------------------------------------------------------------------------------------------------


def recheck_regions(rs: RegionSet) -> Check:
    """Re-check a regions file exactly, without any solver (the module docstring).

    The set-up (model, reference, fixed gains, domain, target) is the input; for every box: inside
    the domain, ``0 < lo <= hi``, both P decided at every vertex by :func:`check_box`, the stated
    rate no above :func:`box_rate` and at least the target; the boxes' interiors are disjoint and
    the stated ``covered`` is at most their exact volume fraction.  Returns ``Check(verified)`` or
    ``Check(refuted)`` naming the first failure.
    """
    try:
        return _recheck(rs)
    except (KeyError, TypeError, ValueError, AttributeError, IndexError, ZeroDivisionError, ArithmeticError) as err:
        if isinstance(err, SpecError) and err.key.startswith("reference"):
            raise
        return fail(f"malformed regions file: {type(err).__name__}: {err}")


def _recheck(rs: RegionSet) -> Check:
    if rs.format != FORMAT:
        return fail(f"format: expected {FORMAT}")
    if rs.model not in model_names():
        return fail(f"model: {rs.model!r:.40} is not a registered model")
    gains = get_model(rs.model).gains
    if set(rs.reference) != {"v0", "w0"}:
        return fail("reference: expected the keys v0, w0")
    w0 = parse_expression(str(rs.reference["w0"]), key="reference.w0")
    parse_expression(str(rs.reference["v0"]), key="reference.v0")
    dom = {k: (parse_q(lo), parse_q(hi)) for k, (lo, hi) in rs.domain.items()}
    if not dom or set(dom) & set(rs.fixed) or set(dom) | set(rs.fixed) != set(gains):
        return fail(f"domain and fixed must split the gains {', '.join(gains)} between them")
    fixed = {k: parse_q(v) for k, v in rs.fixed.items()}
    if any(v <= 0 for v in fixed.values()) or any(not 0 < lo < hi for lo, hi in dom.values()):
        return fail("gains must be positive and every domain axis 0 < lo < hi")
    target = parse_q(rs.target_rate)
    if target < 0:
        return fail("target_rate is negative")
    iv = (parse_q(rs.interval[0]), parse_q(rs.interval[1]))
    if len(rs.interval) != 2 or iv[0] > iv[1]:
        return fail("interval: expected [w_lo, w_hi] with w_lo <= w_hi")
    if not w0.has(T) and w0.is_Rational and iv[0] != iv[1]:
        return fail("interval: a constant w0 has the interval [w0, w0]")
    pre = _premises(rs.model, rs.reference, {**{k: q_str(v) for k, v in fixed.items()},
                                             **{k: q_str(lo) for k, (lo, _) in dom.items()}})
    if not pre.holds:
        return pre
    fixed_text = {k: q_str(v) for k, v in fixed.items()}
    total = flint.fmpq(0)
    done: list[dict[str, QPair]] = []
    for k, b in enumerate(rs.boxes):
        where = f"boxes[{k}]"
        box = b.bounds()
        if set(box) != set(dom):
            return fail(f"{where}: gains {sorted(box)} are not the domain's {sorted(dom)}")
        for name, (lo, hi) in box.items():
            if not (dom[name][0] <= lo <= hi <= dom[name][1]):
                return fail(f"{where}: {name} in [{q_str(lo)}, {q_str(hi)}] is not inside the domain")
        for other_k, other in enumerate(done):
            if all(box[n][0] < other[n][1] and other[n][0] < box[n][1] for n in dom):
                return fail(f"{where} overlaps boxes[{other_k}]")
        if b.nominal.subsystem != "nominal" or b.heading.subsystem != "heading":
            return fail(f"{where}: the nominal and heading certificates are swapped or relabelled")
        for bl in (b.nominal, b.heading):
            chk = check_box(rs.model, box, fixed_text, bl, sp.sstr(w0), iv)
            if not chk.holds:
                return fail(f"{where}: {chk.evidence}")
        rate = box_rate(b.nominal, b.heading)
        stated = parse_q(b.rate)
        if stated > rate:
            return fail(f"{where}: stated rate {b.rate} exceeds the recomputed {q_str(rate)}")
        if stated < target or stated <= 0:
            return fail(f"{where}: rate {b.rate} is below the target {rs.target_rate}")
        total += _volume(box)
        done.append(box)
    frac = total / _volume(dom)
    if parse_q(rs.covered) > frac:
        return fail(f"covered: stated {rs.covered} exceeds the recomputed {q_str(frac)}")
    if parse_q(rs.covered) < 0:
        return fail("covered is negative")
    return ok(f"{len(rs.boxes)} box(es), each certified at rate >= {rs.target_rate} on every gain of the box "
              f"(exact vertex checks); covered fraction {float(frac):.4f} of the domain")


# ----------------------------------------------------------------------------------------------------
# JSON at the file boundary
# ----------------------------------------------------------------------------------------------------


def is_regions_data(data: Any) -> bool:
    """Whether parsed JSON is a regions file (by its format tag)."""
    return isinstance(data, Mapping) and data.get("format") == FORMAT


def _strict(data: Any, keys: Sequence[str], what: str) -> Mapping:
    if not isinstance(data, Mapping):
        raise MalformedCertificate(f"{what}: expected a table")
    if set(data) != set(keys):
        raise MalformedCertificate(f"{what}: expected the keys {', '.join(keys)}, got {', '.join(map(str, data))}")
    return data


def _text(value: Any, what: str) -> str:
    if not isinstance(value, str):
        raise MalformedCertificate(f"{what}: expected rational text, got {value!r:.40}")
    try:
        parse_q(value)
    except (ValueError, ZeroDivisionError):
        raise MalformedCertificate(f"{what}: {value!r:.40} is not an exact rational") from None
    return value


def _pair(value: Any, what: str) -> tuple[str, str]:
    if not isinstance(value, list) or len(value) != 2:
        raise MalformedCertificate(f"{what}: expected [lo, hi]")
    return _text(value[0], what), _text(value[1], what)


def _box_lyapunov(data: Any, what: str) -> BoxLyapunov:
    d = _strict(data, ("subsystem", "rate", "pmin", "pmax", "P"), what)
    if not isinstance(d["subsystem"], str):
        raise MalformedCertificate(f"{what}.subsystem: expected text")
    P = d["P"]
    if not isinstance(P, list) or not P or any(not isinstance(r, list) or len(r) != len(P) for r in P):
        raise MalformedCertificate(f"{what}.P: expected a square matrix")
    rows = tuple(tuple(_text(x, f"{what}.P") for x in r) for r in P)
    return BoxLyapunov(d["subsystem"], _text(d["rate"], f"{what}.rate"), _text(d["pmin"], f"{what}.pmin"),
                       _text(d["pmax"], f"{what}.pmax"), rows)


def regions_from_json(data: Any) -> RegionSet:
    """A :class:`RegionSet` from a file's JSON; a malformed file raises ``MalformedCertificate``."""
    d = _strict(data, ("format", "model", "reference", "fixed", "domain", "target_rate", "interval", "boxes",
                       "covered"), "regions file")
    if d["format"] != FORMAT or not isinstance(d["model"], str):
        raise MalformedCertificate("format/model: not a regions file")
    ref = _strict(d["reference"], ("v0", "w0"), "reference")
    if not all(isinstance(v, str) for v in ref.values()):
        raise MalformedCertificate("reference: expected expression text")
    if not isinstance(d["fixed"], Mapping) or not isinstance(d["domain"], Mapping) or not d["domain"]:
        raise MalformedCertificate("fixed, domain: expected tables (domain non-empty)")
    fixed = {str(k): _text(v, f"fixed.{k}") for k, v in d["fixed"].items()}
    domain = {str(k): _pair(v, f"domain.{k}") for k, v in d["domain"].items()}
    if not isinstance(d["boxes"], list):
        raise MalformedCertificate("boxes: expected a list")
    boxes = []
    for k, b in enumerate(d["boxes"]):
        bd = _strict(b, ("gains", "rate", "nominal", "heading"), f"boxes[{k}]")
        if not isinstance(bd["gains"], Mapping) or not bd["gains"]:
            raise MalformedCertificate(f"boxes[{k}].gains: expected a non-empty table")
        boxes.append(Box({str(n): _pair(v, f"boxes[{k}].gains.{n}") for n, v in bd["gains"].items()},
                         _text(bd["rate"], f"boxes[{k}].rate"), _box_lyapunov(bd["nominal"], f"boxes[{k}].nominal"),
                         _box_lyapunov(bd["heading"], f"boxes[{k}].heading")))
    return RegionSet(d["model"], dict(ref), fixed, domain, _text(d["target_rate"], "target_rate"),
                     _pair(d["interval"], "interval"), tuple(boxes), _text(d["covered"], "covered"))


def save_regions(rs: RegionSet, path: str | Path) -> Path:
    """Write ``rs`` as JSON, atomically."""
    path = Path(path)
    write_text_atomic(path, json.dumps(rs.to_json(), indent=1) + "\n")
    return path


def load_regions(path: str | Path) -> RegionSet:
    """Read a regions file (``SpecError`` if unreadable, ``MalformedCertificate`` if malformed)."""
    p = Path(path)
    if not p.is_file():
        raise SpecError(str(path), "no such regions file")
    try:
        data = json.loads(p.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as err:
        raise SpecError(str(path), f"invalid JSON: {err}") from None
    return regions_from_json(data)
