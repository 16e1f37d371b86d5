"""Gain tolerances: the closed loop certified for every gain within +-tau of the configured value.

``[certify] gain_tolerance = tau`` (``0 < tau < 1``) asks for a certificate that survives an
implementation whose gains are off by up to ``tau`` relatively, each robot and each gain on its
own: robot i's gains may be any constants ``g`` with ``|g - g_i| <= tau g_i``.

Soundness.  For each distinct gain set of the formation the box
``prod_k [g_k (1 - tau), g_k (1 + tau)]`` of the model's gains is certified by a region
certificate (:mod:`formation_verify.certification.regions`: one P per subsystem, exactly
checked at every vertex, valid on the whole box because A(g, w) is multi-affine in the gains).
Every robot whose gains lie in its box then has the nominal and heading certificates of the
box, and its closed-loop rate is :func:`~formation_verify.certification.regions.box_rate`; the
formation's tolerant rate is the minimum over robots.  The statement is about the rate (the
exponential stability on the ball); the transient constant K of the certificate is for the
configured gains only.  The tolerance needs an interval enclosure of ``w_0`` (constant, or
enclosed away from 0): otherwise it is not certified, with the reason.
"""
from __future__ import annotations

from typing import Any, Mapping

import flint
import sympy as sp

from formation_verify.arith import parse_q, q_of, q_str
from formation_verify.certification.certificate import Hypothesis
from formation_verify.certification.regions import (Box, BoxLyapunov, box_rate, certify_box, check_box, w_interval)
from formation_verify.claims import INCONCLUSIVE, VERIFIED, Check
from formation_verify.models import get_model
from formation_verify.spec import Spec

__all__ = ["tolerance_box", "certify_tolerance", "recompute_tolerance", "tolerance_hypothesis"]


def tolerance_box(gains: Mapping[str, Any], tau: Any) -> dict[str, tuple[flint.fmpq, flint.fmpq]]:
    """``{name: (g (1 - tau), g (1 + tau))}`` exactly."""
    t = q_of(sp.Rational(str(tau)))
    out = {}
    for name, g in gains.items():
        q = q_of(sp.Rational(str(g)))
        out[name] = (q * (1 - t), q * (1 + t))
    return out


def _robot_boxes(spec: Spec, tau: Any) -> tuple[list[str], dict[str, dict]]:
    """Box ids per robot (first appearance of each distinct gain set) and the boxes."""
    names = get_model(spec.model).gains
    ids: dict[tuple, str] = {}
    boxes: dict[str, dict] = {}
    per: list[str] = []
    for i in range(1, spec.robots + 1):
        gi = {n: spec.gains.of(n, i) for n in names}
        key = tuple(sorted((n, str(v)) for n, v in gi.items()))
        if key not in ids:
            ids[key] = f"box-{len(ids) + 1}"
            boxes[ids[key]] = tolerance_box(gi, tau)
        per.append(ids[key])
    return per, boxes


def _json(tau: Any, per: list[str], boxes: Mapping[str, Box], rates: Mapping[str, flint.fmpq]) -> dict:
    return {"gain_tolerance": q_str(q_of(sp.Rational(str(tau)))),
            "closed_loop_rate": q_str(min(rates[per_i] for per_i in per)),
            "per_robot": list(per),
            "boxes": {k: {**b.to_json(), "rate": q_str(rates[k])} for k, b in boxes.items()}}


def certify_tolerance(spec: Spec, tau: Any) -> tuple[dict | None, str]:
    """The ``tolerance`` section of a certificate (JSON view) and a one-line summary, or ``(None, why not)``."""
    w0 = spec.reference.w0_expr
    interval = w_interval(w0)
    if interval is None:
        return None, (f"w0 = {w0} has no exact interval enclosure excluding 0: gain tolerances need a constant w0 "
                      "or one enclosed away from 0")
    per, raw = _robot_boxes(spec, tau)
    boxes, rates = {}, {}
    for k, box in raw.items():
        got = certify_box(spec.model, box, {}, w0, interval, 0.0)
        if got is None:
            span = ", ".join(f"{n} in [{float(lo):.4g}, {float(hi):.4g}]" for n, (lo, hi) in box.items())
            return None, f"no common Lyapunov matrix found for {span}"
        boxes[k], rates[k] = got, box_rate(got.nominal, got.heading)
    data = _json(tau, per, boxes, rates)
    return data, f"every gain within +-{float(parse_q(data['gain_tolerance'])):.4g} (relative): closed-loop rate >= " \
                 f"{float(parse_q(data['closed_loop_rate'])):.6g} ({len(boxes)} box(es), exact vertex checks)"


def recompute_tolerance(spec: Spec, stated: Mapping[str, Any]) -> dict:
    """``check``: the ``tolerance`` section recomputed from the file's gains, its stated tolerance and its P.

    Every stated P is decided at the vertices of the box *recomputed* from the robot's gains
    (:func:`~formation_verify.certification.regions.check_box`); a P that fails raises
    ``ValueError`` with the reason.  The returned JSON carries the recomputed boxes, ids and
    rates beside the (checked) P, for the leaf-by-leaf comparison of ``check``.
    """
    tau = parse_q(stated["gain_tolerance"])
    if not 0 < tau < 1:
        raise ValueError(f"tolerance.gain_tolerance = {stated['gain_tolerance']} is not in (0, 1)")
    interval = w_interval(spec.reference.w0_expr)
    if interval is None:
        raise ValueError("tolerance: w0 has no interval enclosure excluding 0")
    per, raw = _robot_boxes(spec, q_str(tau))
    given = stated.get("boxes")
    if not isinstance(given, Mapping):
        raise ValueError("tolerance.boxes: expected a table")
    boxes, rates = {}, {}
    w0 = sp.sstr(spec.reference.w0_expr)
    for k, box in raw.items():
        if k not in given or not isinstance(given[k], Mapping):
            raise ValueError(f"tolerance.boxes.{k}: missing")
        parts = []
        for sub in ("nominal", "heading"):
            d = given[k].get(sub)
            if not isinstance(d, Mapping) or set(d) != {"subsystem", "rate", "pmin", "pmax", "P"}:
                raise ValueError(f"tolerance.boxes.{k}.{sub}: malformed")
            bl = BoxLyapunov(str(d["subsystem"]), str(d["rate"]), str(d["pmin"]), str(d["pmax"]),
                             tuple(tuple(str(x) for x in row) for row in d["P"]))
            if bl.subsystem != sub:
                raise ValueError(f"tolerance.boxes.{k}.{sub} is labelled {bl.subsystem!r:.20}")
            chk = check_box(spec.model, box, {}, bl, w0, interval)
            if not chk.holds:
                raise ValueError(f"tolerance.boxes.{k}: {chk.evidence}")
            parts.append(bl)
        boxes[k] = Box({n: (q_str(lo), q_str(hi)) for n, (lo, hi) in box.items()}, "0", *parts)
        rates[k] = box_rate(*parts)
    return _json(q_str(tau), per, boxes, rates)


def tolerance_hypothesis(data: Mapping[str, Any] | None, why: str) -> Hypothesis:
    """The ``gain-tolerance`` hypothesis of a certificate (pipeline and ``check``)."""
    chk = Check(VERIFIED, why) if data is not None else Check(INCONCLUSIVE, why)
    return Hypothesis("gain-tolerance", "gain tolerance", "[certify].gain_tolerance", chk.verdict, chk.evidence)
