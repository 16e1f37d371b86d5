"""Certificate routes: ONE registry in preference order, and the exact checker that dispatches through it.

Every route is one module of this package holding its ``accepts``, ``propose``, exact ``check``
and, as the module docstring, its soundness argument:

====================  =====  ============================================================
route                 label  applies to
====================  =====  ============================================================
``scalar``                   1x1 subsystem without w dependence ((17b)); exact, no solver
``constant``          (a)    constant ``A``: no w dependence, or rational constant ``w_0``
``polytopic``         (b)    ``w_0(t)`` enclosed in an interval excluding 0 for ``t >= 0``
``periodic``          (c)    periodic ``w_0`` (may cross zero); piecewise-linear ``P(t)``
``torus-step``        (e')   two-frequency quasi-periodic ``w_0``; a discrete-step ``P`` on the 2-torus
``torus``             (e)    fallback of (e'): the same signals; bilinear ``P`` on the 2-torus
``converging``        (f)    ``w_0 -> w_inf`` (``2 - exp(-t)``): ``P(t)`` on [0, T] joined to a constant ``P``
``pe-bound``          (d)    fallback: ``[[-c, w], [-w, 0]]`` with PE (11) and (19); conservative
====================  =====  ============================================================

All routes certify ``V(t, x) = x^T P(t) x`` with ``p_min I <= P(t) <= p_max I`` (``p_min > 0``) and
``dV/dt <= -2 lambda V`` along ``x' = A(w_0(t)) x``, hence ``|x(t)| <= k e^{-lambda (t - t0)} |x(t0)|``
with ``k = sqrt(p_max / p_min)``.  The solver-based routes (a)-(c) normalize ``P >= I``; route (d)
does not (its ``p_min = 1/(2c)``).

A new route is one module plus one line in :data:`REGISTRY`.  :func:`check_lyapunov` decides
what every route shares (the stored ``A(w)`` is the derivation's, the rate and ``p_min``,
``p_max`` are positive, ``w_0`` parses by the whitelist) and hands the rest to the route named
by the certificate; no code outside the route modules branches on a route name.
"""
from __future__ import annotations

import contextlib
from typing import Any, Iterator

import sympy as sp

from formation_verify.arith import parse_q, q_of, q_str, qmat
from formation_verify.certification.certificate import LyapunovCertificate
from formation_verify.certification.family import family
from formation_verify.certification.routes import (constant, converging, pe_bound, periodic, polytopic, scalar, torus,
                                                  torus_step)
from formation_verify.certification.routes.base import Acceptance, Proposal, Route, fail
from formation_verify.claims import Check
from formation_verify.expr import parse_expression

__all__ = ["REGISTRY", "Route", "Acceptance", "Proposal", "register", "unregister", "without", "route_named",
           "hull_nodes", "check_lyapunov"]

#: The routes in preference order (like cvxpy's SOLVER_MAP): one line per route.
REGISTRY: tuple[Route, ...] = (
    scalar.ROUTE,
    constant.ROUTE,
    polytopic.ROUTE,
    periodic.ROUTE,
    torus_step.ROUTE,
    torus.ROUTE,
    converging.ROUTE,
    pe_bound.ROUTE,
)


def register(route: Route, *, before: str | None = None) -> None:
    """Add ``route`` to :data:`REGISTRY` (at the end, or before the route named ``before``)."""
    global REGISTRY
    if route_named(route.name) is not None:
        raise ValueError(f"route {route.name!r} is already registered")
    routes = list(REGISTRY)
    idx = next((k for k, r in enumerate(routes) if r.name == before), len(routes))
    routes.insert(idx, route)
    REGISTRY = tuple(routes)


def unregister(name: str) -> Route:
    """Remove the route called ``name`` from :data:`REGISTRY` and return it."""
    global REGISTRY
    route = route_named(name)
    if route is None:
        raise KeyError(f"no route {name!r}")
    REGISTRY = tuple(r for r in REGISTRY if r.name != name)
    return route


@contextlib.contextmanager
def without(*names: str) -> Iterator[None]:
    """Within the block, the routes ``names`` are not registered; afterwards :data:`REGISTRY` is exactly
    as it was (same routes, same order; re-registering "before" a neighbour would move a route when
    routes are added later)."""
    global REGISTRY
    saved = REGISTRY
    try:
        for name in names:
            unregister(name)
        yield
    finally:
        REGISTRY = saved


def route_named(name: Any) -> Route | None:
    """The registered route called ``name``, or None."""
    return next((r for r in REGISTRY if r.name == name), None)


def hull_nodes(cert: LyapunovCertificate) -> tuple:
    """The certificate's nodes when its route's ``P(t)`` lies in their convex hull for every t, else ``()``.

    Node maxima (the envelope's log-norm and dual-norm bounds, the robustness bound's ``max_t E^T P(t) E``)
    bound every ``P(t)`` only then; a route whose ``P(t)`` leaves the hull (``torus-step``: a transported
    node inside each cell), or that has no nodes (route (d)), gets the bounds from ``p_min``, ``p_max`` alone
    (``Route.hull_of_nodes``).
    """
    route = route_named(cert.route)
    return tuple(cert.nodes) if route is not None and route.hull_of_nodes else ()


def check_lyapunov(cert: LyapunovCertificate) -> Check:
    """Exactly re-check one :class:`~formation_verify.certification.certificate.LyapunovCertificate`.

    First what all routes share: the system matrices ``A(w) = A0 + w A1`` are regenerated from
    the sympy derivation (:func:`~formation_verify.certification.family.family`, gains read as exact
    rationals) and must equal the stored ones exactly; ``rate > 0``, ``0 < p_min <= p_max``;
    ``w_0`` parses by the whitelist.  Then the route's own ``check``, found in :data:`REGISTRY`
    by the certificate's route name.  Returns ``Check(verified)`` only if every inequality
    holds exactly; otherwise ``Check(refuted)`` naming the first failure.  No solver.
    """
    try:
        gains = {k: q_str(parse_q(v)) for k, v in dict(cert.gains).items()}
        fam = family(cert.model, cert.subsystem, gains)
    except (KeyError, ValueError, TypeError) as err:
        return fail(f"cannot regenerate the system matrices: {err}")
    A0, A1 = qmat(cert.A0), qmat(cert.A1)
    want0 = [[q_of(sp.Rational(x)) for x in row] for row in fam.A0.tolist()]
    want1 = [[q_of(sp.Rational(x)) for x in row] for row in fam.A1.tolist()]
    if A0 != want0 or A1 != want1:
        return fail(f"stored A(w) differs from the derivation {fam.equation} with these gains")
    lam, pmin, pmax = parse_q(cert.rate), parse_q(cert.pmin), parse_q(cert.pmax)
    if lam <= 0:
        return fail(f"rate {cert.rate} is not positive")
    if pmin <= 0 or pmax < pmin:
        return fail("p_min must be positive and p_max >= p_min")
    # the certificate is user input: its expressions go through the whitelist parser, never sympify
    parse_expression(str(cert.w0), key="certificate.w0")
    route = route_named(cert.route)
    if route is None:
        return fail(f"unknown route {cert.route!r}")
    return route.check(cert, fam)
