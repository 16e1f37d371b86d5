"""Certify a gain set: hypotheses, subsystem certificates, cascade envelope, robustness.

:func:`certify` checks, in order (the first failure is the ``reason``; every step is a
:class:`~formation_verify.certification.certificate.Hypothesis` with a stable id):

1. ``gains-positive``: every gain positive (Propositions 3.1/3.2 assume ``c_ki > 0``), ``m_i, j_i > 0``;
2. ``heading-offsets-zero``: with ``dth != 0`` the derived ``g(t, x)`` does not vanish at
   ``x2 = 0`` (A2 (38) of Theorem 6.1 fails);
3. ``bounds-19-*``: the bounds (19) of ``v_0, w_0, w_0'``;
4. ``pe-11``: PE (11) of ``w_0`` (:mod:`formation_verify.certification.reference`);
5. ``interconnection``: the interconnection structure used by the envelope, checked on the
   derivation (:func:`~formation_verify.certification.envelope.interconnection_structure`);
6. ``nominal-lyapunov`` / ``heading-lyapunov``: exact Lyapunov certificates of the nominal
   subsystem (20)/(32) and of the heading subsystem (17b)/(30) for every distinct gain set
   (:func:`~formation_verify.certification.subsystem.select_certificate`: the routes propose,
   :func:`~formation_verify.certification.routes.check_lyapunov` decides);
7. ``cascade-envelope``: :func:`~formation_verify.certification.envelope.compose_envelopes`;
   robustness (:mod:`formation_verify.certification.robustness`); ``target-rate`` when a target is set;
   the certified separation over the offset schedule (:mod:`formation_verify.certification.separation`).

Route for the dynamic model: the paper's V (33) and Theorem 2.1 are not used (the proofs
show (33) fails unless C3 = I and no P with PB = C gives A^T P + P A < 0); the nominal
subsystem (32) is certified directly by a decay-rate LMI on the derived matrix.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from fractions import Fraction
from functools import lru_cache
from typing import Any, Mapping, Sequence

import flint
import sympy as sp

from formation_verify import scenarios
from formation_verify.arith import q_str, rational_upper
from formation_verify.certification.certificate import (NO_USEFUL_TRANSIENT, Certificate, Hypothesis,
                                                        LyapunovCertificate, RobotEnvelope, SampledLoop,
                                                        useful_transient)
from formation_verify.certification.envelope import (compose_envelopes, heading_outputs, interconnection_structure,
                                                     velocity_gradient)
from formation_verify.certification.falsify import falsification_search, necessity_demo
from formation_verify.certification.family import family, rate_estimate
from formation_verify.certification.reference import mu_curve, pe_constants, period_of, sup_bound
from formation_verify.certification.robustness import CHANNEL, RobustBound, ultimate_bounds
from formation_verify.certification.sampled import sampled_loop, search_sampled, unsupported_reference
from formation_verify.certification.routes import route_named
from formation_verify.certification.separation import Phase, separation
from formation_verify.certification.subsystem import Outcome, select_certificate
from formation_verify.certification.limits import limits_from_spec, limits_section, search_violation
from formation_verify.certification.tolerance import certify_tolerance, tolerance_hypothesis
from formation_verify.claims import INCONCLUSIVE, REFUTED, VERIFIED, Check
from formation_verify.defaults import (CONSERVATIVE_FRACTION, MAX_CERTIFY_FREQUENCY, MIN_CERTIFY_FREQUENCY,
                                       SAMPLED_SCAN_MAX, TRANSIENT_K_MAX)
from formation_verify.errors import SpecError
from formation_verify.expr import T as t
from formation_verify.expr import parse_expression
from formation_verify.models import get_model
from formation_verify.parallel import map_tasks
from formation_verify.spec import Spec, number_option
from formation_verify.symbolic.symbols import PAIR

__all__ = ["CERTIFY_KEYS", "CertifyOptions", "options_from_spec", "schedule_phases", "sample_time_option", "certify",
           "certify_many",
           "pe_curve_data", "assemble", "tightness",
           "lyapunov_hypothesis", "robustness_bounds", "limits_hypothesis"]

#: Keys accepted in the optional ``[certify]`` section of a spec.
CERTIFY_KEYS = ("ball_radius", "target_rate", "disturbance_robot", "disturbance_bound", "sample_time", "search",
                "search_seed", "gain_tolerance")


@dataclass(frozen=True)
class CertifyOptions:
    """``[certify]`` settings: ball radius rho, target rate, disturbance (robot, bound), sample time H (or None),
    search budget and seed; the offset schedule.

    ``search``: seconds of the falsification search run beside the certificate
    (:func:`~formation_verify.certification.falsify.falsification_search`); None leaves it to the caller
    (``certify --search``; the API: off).
    ``phases``: the phases of the offset schedule (:class:`~formation_verify.certification.separation.Phase`,
    the first one the formation's offsets) for the certified separation; empty: no separation.
    """

    ball_radius: sp.Rational = sp.Integer(1)
    target_rate: sp.Rational = sp.Integer(0)
    disturbance_robot: int | None = 2
    disturbance_bound: sp.Rational = sp.Rational(1, 2)
    gain_tolerance: sp.Rational = sp.Integer(0)
    limits: tuple = ()
    sample_time: sp.Rational | None = None
    search: float | None = None
    search_seed: int = 0
    phases: tuple = ()


def sample_time_option(value: Any, key: str) -> sp.Rational:
    """A sample time H [s]: a positive number up to ``SAMPLED_SCAN_MAX``, read exactly (``SpecError(key)`` otherwise)."""
    H = number_option(value, key, positive=True)
    if H > SAMPLED_SCAN_MAX:
        raise SpecError(key, f"{value!r} exceeds {SAMPLED_SCAN_MAX:g} s")
    return H


def options_from_spec(spec: Spec) -> CertifyOptions:
    """Validate ``spec.extra["certify"]``; a bad key raises ``SpecError("certify.<key>", ...)``."""
    raw = dict(spec.extra.get("certify", {}))
    for key in raw:
        if key not in CERTIFY_KEYS:
            raise SpecError(f"certify.{key}", f"unknown key; expected one of {', '.join(CERTIFY_KEYS)}")
    opts = {}
    if "ball_radius" in raw:
        opts["ball_radius"] = number_option(raw["ball_radius"], "certify.ball_radius", positive=True)
    if "target_rate" in raw:
        opts["target_rate"] = number_option(raw["target_rate"], "certify.target_rate", positive=False)
    if "disturbance_bound" in raw:
        opts["disturbance_bound"] = number_option(raw["disturbance_bound"], "certify.disturbance_bound", positive=False)
    if "gain_tolerance" in raw:
        tau = number_option(raw["gain_tolerance"], "certify.gain_tolerance", positive=True)
        if tau >= 1:
            raise SpecError("certify.gain_tolerance", f"expected a relative tolerance in (0, 1), got {raw['gain_tolerance']!r}")
        opts["gain_tolerance"] = tau
    if "sample_time" in raw:
        opts["sample_time"] = sample_time_option(raw["sample_time"], "certify.sample_time")
    if "disturbance_robot" in raw:
        r = raw["disturbance_robot"]
        if isinstance(r, bool) or not isinstance(r, int) or not 1 <= r <= spec.robots:
            raise SpecError("certify.disturbance_robot", f"expected a robot index in 1..{spec.robots}, got {r!r}")
        opts["disturbance_robot"] = r
    elif spec.robots < 2:
        opts["disturbance_robot"] = None
    if "search" in raw:
        opts["search"] = float(number_option(raw["search"], "certify.search", positive=False))
    if "search_seed" in raw:
        r = raw["search_seed"]
        if isinstance(r, bool) or not isinstance(r, int) or r < 0:
            raise SpecError("certify.search_seed", f"expected a non-negative integer, got {r!r}")
        opts["search_seed"] = r
    limits = limits_from_spec(spec)
    if limits:
        opts["limits"] = tuple(limits.items())
    opts["phases"] = schedule_phases(spec)
    return CertifyOptions(**opts)


def schedule_phases(spec: Spec) -> tuple[Phase, ...]:
    """The offset schedule as phases: the formation's offsets (13) from t0, then every switch of the scenario.

    The scenario is the paper's (triangle -> line at 70 s) for the paper set-up, else the spec's
    ``[schedule]`` (:func:`formation_verify.scenarios.scenario_from_spec`); switch offsets given as
    floats are taken as the exact rationals they are.
    """
    sc = scenarios.paper(spec.model) if spec.source == "paper" else scenarios.scenario_from_spec(spec)
    out = [Phase(sp.Integer(0), tuple(tuple(sp.sympify(v) for v in row) for row in spec.formation.offsets))]
    for sw in sc.switches:
        out.append(Phase(sp.Rational(sw.time), tuple(tuple(sp.Rational(v) for v in row) for row in sw.offsets)))
    return tuple(out)


def _hyp(hid: str, name: str, eq: str, chk: Check) -> Hypothesis:
    return Hypothesis(hid, name, eq, chk.verdict, chk.evidence)


def _not_certified(spec: Spec, hyps: list, reason: str, **kw: Any) -> Certificate:
    return Certificate(False, spec.model, spec.robots, spec.reference.as_dict(), reason,
                       tuple(hyps), kw.pop("pe", {}), kw.pop("bounds", {}), **kw)


def certify(spec: Spec, options: CertifyOptions | None = None, *, necessity: bool | None = None,
            pe_curve: bool = False, search: float | None = None) -> Certificate:
    """Certify the closed loop of ``spec`` (see the module docstring); never raises for a failed hypothesis.

    ``necessity``: attach :func:`~formation_verify.certification.falsify.necessity_demo` (True: always;
    None: only when refusing because the reference is not PE; False: never).  ``pe_curve``:
    attach the mu(T) curve (:func:`pe_curve_data`) as ``pe["curve"]``.  ``search``: seconds of
    the falsification search beside a certified result (None: ``options.search``, else off),
    attached as ``search`` (informational: its ``violations`` list any certified bound it broke).
    """
    budget = _work_budget(spec)
    opts = options or options_from_spec(spec)
    cert = _certify(spec, opts) if budget is None else budget
    if cert.lyapunov:
        cert = cert.with_(tightness=tightness(cert.lyapunov))
    if cert.certified and opts.gain_tolerance > 0:
        cert = _with_tolerance(cert, spec, opts.gain_tolerance)
    if cert.certified and opts.limits:
        cert = _with_limits(cert, spec, dict(opts.limits))
    seconds = search if search is not None else (opts.search or 0.0)
    if seconds > 0 and cert.certified:
        cert = cert.with_(search=falsification_search(spec, cert, seconds, seed=opts.search_seed).to_json())
    pe = cert.hypothesis("pe-11")
    pe_refuted = pe is not None and pe.verdict == REFUTED
    if necessity or (necessity is None and pe_refuted):
        cert = cert.with_(necessity=necessity_demo(spec))
    if pe_curve:
        curve, note = pe_curve_data(spec.reference.w0_expr, refuted=pe_refuted)
        cert = cert.with_(pe={**dict(cert.pe), "curve": curve, "curve_note": note})
    return cert


def _certify_item(shared: tuple[bool | None, bool], item: tuple[Spec, CertifyOptions | None, float | None]
                  ) -> Certificate:
    """One set-up of :func:`certify_many` (a pure task of :func:`~formation_verify.parallel.map_tasks`)."""
    necessity, pe_curve = shared
    spec, opts, search = item
    return certify(spec, opts, necessity=necessity, pe_curve=pe_curve, search=search)


def certify_many(specs: Sequence[Spec], options: Sequence[CertifyOptions | None] | None = None, *,
                 necessity: bool | None = None, pe_curve: bool = False,
                 search: float | Sequence[float | None] | None = None, backend: Any = None,
                 progress: bool | None = None) -> list[Certificate]:
    """:func:`certify` of every set-up, in input order: serially (default), or one set-up per task on a Dask
    cluster (``backend``: a :class:`~formation_verify.parallel.Backend` or an open ``Session``).

    ``options`` and ``search`` (seconds, or one value per set-up) as for :func:`certify`.  Every certified
    number is the serial one whatever the backend (each certificate is computed by the same pure function
    of its set-up).  A time-bounded falsification search (``search`` > 0) is the exception, as between two
    serial runs: how many simulations fit in its budget depends on the machine's speed (the ``search``
    section is informational; its seed fixes which initial conditions are tried first).
    """
    specs = list(specs)
    opts = list(options) if options is not None else [None] * len(specs)
    seconds = list(search) if isinstance(search, (list, tuple)) else [search] * len(specs)
    if not len(opts) == len(seconds) == len(specs):
        raise SpecError("certify_many", f"{len(specs)} set-ups, {len(opts)} options and {len(seconds)} search "
                                        "budgets: expected one of each per set-up")
    return map_tasks(_certify_item, list(zip(specs, opts, seconds)), context=(necessity, pe_curve), backend=backend,
                     progress=progress, desc="certify")


def _with_tolerance(cert: Certificate, spec: Spec, tau: sp.Rational) -> Certificate:
    """Attach the gain-tolerance section (:mod:`~formation_verify.certification.tolerance`), or refuse."""
    data, why = certify_tolerance(spec, tau)
    hyps = tuple(cert.hypotheses) + (tolerance_hypothesis(data, why),)
    if data is None:
        return cert.with_(certified=False, reason=f"gain tolerance +-{float(tau):.4g} not certified: {why}",
                          hypotheses=hyps)
    return cert.with_(hypotheses=hyps, tolerance=data)


def _with_limits(cert: Certificate, spec: Spec, limits: dict) -> Certificate:
    """Attach the actuator-limits section (:mod:`~formation_verify.certification.limits`) and its search."""
    data = limits_section(spec, cert.lyapunov, cert.per_robot, cert.composition, cert.ball_radius, limits)
    if data["largest_ball"] != "none":
        data["search"] = search_violation(spec, limits, float(Fraction(data["largest_ball"])))
    hyp = limits_hypothesis(data, cert.ball_radius)
    cert = cert.with_(hypotheses=tuple(cert.hypotheses) + (hyp,), limits=data)
    if not data["holds_on_certified_ball"]:
        return cert.with_(certified=False, reason=hyp.evidence)
    return cert


def limits_hypothesis(data: dict, ball_radius: str) -> Hypothesis:
    """The ``actuator-limits`` hypothesis (pipeline and ``check``)."""
    rho = data["largest_ball"]
    lims = ", ".join(f"{k} = {v}" for k, v in data["limits"].items() if v != "none")
    if data["holds_on_certified_ball"]:
        chk = Check(VERIFIED, f"{lims}: every command bounded within its limit along every trajectory from the ball "
                              f"{ball_radius} (largest ball found: {float(Fraction(rho)):.6g})")
    elif rho == "none":
        chk = Check(REFUTED, f"actuator limits {lims}: no ball found on which the certified command bounds stay "
                             "within the limits")
    else:
        chk = Check(REFUTED, f"actuator limits {lims} certified only on the ball max_j |e_j(t0)| <= "
                             f"{float(Fraction(rho)):.6g}, smaller than ball_radius = {ball_radius}")
    return _hyp("actuator-limits", "actuator limits", "(15)/(26), [limits]", chk)


def tightness(lyap: Mapping[str, LyapunovCertificate]) -> dict[str, Any]:
    """Measured tightness of every subsystem certificate (informational): its rate against a numeric estimate.

    For each certificate id: the certified rate, the estimate of the true rate
    (:func:`~formation_verify.certification.family.rate_estimate`), their ratio ``fraction`` and
    ``conservative`` (the ratio is below :data:`~formation_verify.defaults.CONSERVATIVE_FRACTION`, or the
    route is declared conservative).  A numeric label, never a proof: ``check`` does not recompute it
    (``tightness`` is informational in :data:`~formation_verify.certification.certificate.SCHEMA`).
    """
    subs: dict[str, Any] = {}
    for cid, c in lyap.items():
        fam = family(c.model, c.subsystem, dict(c.gains))
        est = rate_estimate(fam, parse_expression(c.w0, key=f"lyapunov.{cid}.w0"))
        declared = bool(getattr(route_named(c.route), "conservative", False))
        entry: dict[str, Any] = {"route": c.route, "rate": c.rate_float}
        if est is not None and est.rate > 0:
            frac = c.rate_float / est.rate
            entry.update(estimate=est.rate, method=est.method, fraction=frac,
                         conservative=declared or frac < CONSERVATIVE_FRACTION)
        else:
            entry.update(method="no numeric estimate for this reference", conservative=declared)
        subs[cid] = entry
    return {"threshold": CONSERVATIVE_FRACTION, "conservative": any(e["conservative"] for e in subs.values()),
            "subsystems": subs,
            "note": "certified rate / numeric estimate of the true rate (not a proof); conservative below the "
                    "threshold (defaults.CONSERVATIVE_FRACTION)"}


def _frequencies(w0: sp.Expr) -> list[sp.Expr]:
    """|omega| of every oscillation sin/cos/tan(omega t + phi) of ``w0``."""
    rates = []
    for f in w0.atoms(sp.sin, sp.cos, sp.tan):
        omega = sp.diff(f.args[0], t)
        if omega != 0 and not omega.has(t):
            rates.append(sp.Abs(omega))
    return rates


def _slowest_frequency(w0: sp.Expr) -> sp.Expr | None:
    """Smallest |omega| over the oscillations sin/cos/tan(omega t + phi) of ``w0`` (None if none)."""
    rates = _frequencies(w0)
    return min(rates, key=float) if rates else None


def _work_budget(spec: Spec) -> Certificate | None:
    """Refuse up front (not certified, inconclusive) a set-up past the work budget of defaults.py.

    The periodic route integrates the converse Lyapunov equation over one period of w0; an
    oscillation slower than ``MIN_CERTIFY_FREQUENCY``, or a common period above
    ``2 pi / MIN_CERTIFY_FREQUENCY`` (e.g. ``sin(0.123457 t) + sin(0.654321 t)``, period about
    6e6 s), makes that integration run for minutes (measured: ``3 sin(0.001 t)`` did not end in
    60 s), so it is refused with the reason instead; so is an oscillation faster than
    ``MAX_CERTIFY_FREQUENCY`` (measured: ``3 sin(1e6 t)`` made route (d) fail on an infinite enclosure).
    """
    w0 = spec.reference.w0_expr
    slowest = _slowest_frequency(w0)
    if slowest is None:
        return None
    why = None
    fastest = max(_frequencies(w0), key=float)
    if float(fastest) > MAX_CERTIFY_FREQUENCY:
        why = f"w0 oscillates at {fastest} rad/s, faster than {MAX_CERTIFY_FREQUENCY:g} rad/s"
    elif float(slowest) < MIN_CERTIFY_FREQUENCY:
        why = f"w0 oscillates at {slowest} rad/s, slower than {MIN_CERTIFY_FREQUENCY:g} rad/s"
    else:
        period = period_of(w0, t)
        if period is not None and float(period) > 2 * float(sp.pi) / MIN_CERTIFY_FREQUENCY:
            why = (f"w0 has period {sp.sstr(period)} = {float(period):.4g} s, longer than 2 pi / "
                   f"{MIN_CERTIFY_FREQUENCY:g} rad/s")
    if why is None:
        return None
    why = (f"work budget: {why} (defaults.MIN_CERTIFY_FREQUENCY, MAX_CERTIFY_FREQUENCY); certificates for "
           "such references are not attempted")
    # the step not attempted is the subsystem certificate (HYPOTHESIS_IDS is certificate.py's registry)
    hyp = _hyp("nominal-lyapunov", "nominal subsystem exponentially stable",
               get_model(spec.model).equations.get("nominal", "(nominal)"), Check(INCONCLUSIVE, why))
    return _not_certified(spec, [hyp], why)


def pe_curve_data(w0: sp.Expr, *, refuted: bool = False) -> tuple[list[dict] | None, str]:
    """The mu(T) curve for the JSON and ``--pe-curve``: ``([{"T", "mu", "exact"}], note)``.

    Periodic / constant ``w0``: :func:`formation_verify.certification.reference.mu_curve` (exact at
    multiples of the period, validated lower bounds elsewhere); a trigonometric polynomial: the
    torus lower bound.  A reference refuted as not PE has ``mu(T) = 0`` for every T (that is what
    each refutation proves), reported exactly.  Otherwise ``(None, why)``.
    """
    w0 = sp.sympify(w0)
    if refuted:
        return [{"T": float(T), "mu": 0.0, "exact": True} for T in (0.5, 1, 2, 4, 8, 16, 32)], \
            "not PE: inf_t int_t^(t+T) w0^2 = 0 for every T (the refutation)"
    try:
        Ts = None if w0.has(t) else [sp.Rational(k, 4) for k in range(1, 17)]
        curve = mu_curve(w0, t, Ts)
    except (ValueError, NotImplementedError) as err:
        return None, f"no mu(T) curve: {err}"
    return curve, "mu(T) = inf_t int_t^(t+T) w0^2: exact points, elsewhere validated lower bounds"


@lru_cache(maxsize=32)
def _pe_constants(w0: sp.Expr):
    """pe_constants on the reference, memoized (deterministic in w0; ``check`` re-reads files of one reference)."""
    return pe_constants(w0, t)


@dataclass(frozen=True)
class _Premises:
    """What steps 1-5 establish (or the not-certified certificate of the first failure)."""

    hyps: tuple
    bounds: dict
    pe: dict
    om: dict
    nu: dict
    bv0: Any
    failure: Certificate | None = None
    outputs: dict | None = None
    ygrad: dict | None = None


def _premises(spec: Spec) -> _Premises:
    """Steps 1-5 of the module docstring: gains, heading offsets, (19), PE (11), interconnection."""
    model, n, g = spec.model, spec.robots, spec.gains
    declared = get_model(model)
    prop = declared.paper_result or "the cascade hypotheses"
    hyps: list[Hypothesis] = []

    def fail(reason: str, **kw: Any) -> _Premises:
        return _Premises(tuple(hyps), kw.get("bounds", {}), kw.get("pe", {}), {}, {}, None,
                         _not_certified(spec, hyps, reason, **kw))

    # 1. gains (and physical parameters such as m, j): exact rationals, positive
    names = tuple(declared.gains) + tuple(declared.parameters)
    # each distinct value is classified once (a 10 000-robot chain has a handful of distinct gains)
    rational = _memo(lambda v: bool(sp.sympify(v).is_Rational))
    positive = _memo(lambda v: bool(sp.sympify(v).is_positive))
    irrational = [(name, i, g.of(name, i)) for name in names for i in range(1, n + 1)
                  if not rational(g.of(name, i))]
    if irrational:
        name, i, v = irrational[0]
        chk = Check(INCONCLUSIVE, f"gain {name} of robot {i} is {v}, not an exact rational (certificates hold "
                                  "exact rational data)")
        hyps.append(_hyp("gains-positive", "gains positive", prop, chk))
        return fail(f"gain not an exact rational: gains.{name}[{i - 1}] = {v}")
    bad = [(name, i, g.of(name, i)) for name in names for i in range(1, n + 1)
           if not positive(g.of(name, i))]
    if bad:
        name, i, v = bad[0]
        chk = Check(REFUTED, f"gain {name} of robot {i} is {v} <= 0 ({prop} needs positive gains)")
        hyps.append(_hyp("gains-positive", "gains positive", prop, chk))
        return fail(f"non-positive gain: gains.{name}[{i - 1}] = {v}")
    hyps.append(_hyp("gains-positive", "gains positive", prop,
                     Check(VERIFIED, f"all of {', '.join(names)} > 0 for every robot")))
    # 2. heading offsets
    dth = [i for i in range(1, n + 1) if spec.formation.offset(i)[2] != 0]
    if dth:
        chk = Check(REFUTED, f"robot {dth[0]} has heading offset dth = {spec.formation.offset(dth[0])[2]}: the derived "
                             "g(t, x) contains v_L (cos(dth + e_th) - 1), which does not vanish at x2 = 0")
        hyps.append(_hyp("heading-offsets-zero", "A2: g(t, x)|x2=0 = 0", "(38)", chk))
        return fail(f"heading offset of robot {dth[0]} is non-zero (A2 fails)")
    # 3. bounds (19)
    w0, v0 = spec.reference.w0_expr, spec.reference.v0_expr
    parts = {"v0": sup_bound(v0, t, label="v0"), "w0": sup_bound(w0, t, label="w0"),
             "w0_dot": sup_bound(sp.diff(w0, t), t, label="w0'")}
    bounds = {k: (None if b is None else sp.sstr(b)) for k, (_, b) in parts.items()}
    for k, (chk, _) in parts.items():
        hyps.append(_hyp(f"bounds-19-{k}", f"sup|{k}| < oo", "(19)", chk))
        if not chk.holds:
            why = "unbounded reference" if chk.verdict == REFUTED else "reference bound not established"
            return fail(f"{why}: {chk.evidence}", bounds=bounds)
    # 4. PE
    pe = _pe_constants(w0)
    pe_json = {"mu": None if pe.mu is None else sp.sstr(pe.mu), "T": None if pe.T is None else sp.sstr(pe.T),
               "mu_float": None if pe.mu is None else float(pe.mu), "T_float": None if pe.T is None else float(pe.T),
               "exact": pe.exact, "method": pe.method}
    hyps.append(_hyp("pe-11", "w0 persistently exciting", "(11)", pe.check))
    if not pe.check.holds:
        why = "reference not PE" if pe.check.verdict == REFUTED else "PE of the reference not decided"
        return fail(f"{why}: {pe.check.evidence}", pe=pe_json, bounds=bounds)
    # 5. interconnection structure
    chk, om_expr, nu_expr = interconnection_structure(model)
    # the model's own label of its nominal subsystem ((20) kinematic, (32) dynamic, a user's own), and (38)
    hyps.append(_hyp("interconnection", "interconnection bound",
                     f"{declared.equations.get('nominal', '(nominal)')}, (38)", chk))
    if not chk.holds:
        return fail("interconnection structure", pe=pe_json, bounds=bounds)
    om, nu, outputs, ygrad = {}, {}, {}, {}
    hout, vgrad = heading_outputs(model), velocity_gradient(model)
    gain_symbols = tuple(PAIR.gains[k] for k in declared.gains)

    def exact_rows(rows, sub) -> tuple | None:
        vals = [sp.sympify(x).xreplace(sub) for x in rows]
        return tuple(sp.sstr(x) for x in vals) if all(x.is_Rational for x in vals) else None

    # once per distinct gain set (a 10 000-robot chain has two or three): bounds (38), heading outputs,
    # velocity-error gradient
    @_memo
    def per_gains(gains: tuple) -> tuple:
        sub = dict(zip(gain_symbols, gains))
        o, v = tuple(rational_upper(e.xreplace(sub)) for e in (om_expr, nu_expr))
        return (o, v, None if hout is None else exact_rows(hout[0], sub),
                None if vgrad is None else exact_rows(vgrad, sub))

    for i in range(1, n + 1):
        om[i], nu[i], gw, nv = per_gains(tuple(g.of(k, i) for k in declared.gains))
        if gw is not None:
            outputs[i] = (gw, hout[1])
        if nv is not None:
            ygrad[i] = nv
    return _Premises(tuple(hyps), bounds, pe_json, om, nu, rational_upper(parts["v0"][1]), outputs=outputs,
                     ygrad=ygrad)


def _ranges(robots: list[int]) -> str:
    """Ascending robot numbers as runs, ``"1, 3-5, 9"`` (a 10 000-robot chain: ``"2-10000"``, not 50 kB)."""
    runs: list[list[int]] = []
    for r in robots:
        if runs and r == runs[-1][1] + 1:
            runs[-1][1] = r
        else:
            runs.append([r, r])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)


def _memo(fn: Any) -> Any:
    """``fn`` memoized on its (hashable, exact) argument: one evaluation per distinct gain value or gain set."""
    seen: dict = {}

    def call(arg: Any) -> Any:
        if arg not in seen:
            seen[arg] = fn(arg)
        return seen[arg]
    return call


def lyapunov_hypothesis(cid: str, cert: LyapunovCertificate) -> Hypothesis:
    """The hypothesis ``<subsystem>-lyapunov`` stated for the certificate ``cid`` (pipeline and ``check``)."""
    route = route_named(cert.route)
    note = (f" (CONSERVATIVE: explicit PE bound, far below the true rate; {cert.pe_bound['theorem']})"
            if route is not None and route.conservative and cert.pe_bound else "")
    eq = family(cert.model, cert.subsystem, dict(cert.gains)).equation
    return _hyp(f"{cert.subsystem}-lyapunov", f"{cert.subsystem} subsystem {cid} exponentially stable", eq,
                Check(VERIFIED, f"route {cert.route}: rate {float(Fraction(cert.rate)):.6g}, "
                                f"k = {cert.overshoot:.4g}; exact re-check passed{note}"))


def robustness_bounds(model: str, leaders: tuple[int, ...], nominal: dict, q: int | None, d: Any,
                      w0: sp.Expr) -> dict[int, RobustBound]:
    """Robot i -> ultimate bound of ``|x1_i|`` for ``|delta| <= d`` on robot q's velocity (pipeline and ``check``).

    :func:`~formation_verify.certification.robustness.ultimate_bounds` (its soundness argument is
    that module's docstring): the exact worst case of the linearized loop, bounded rigorously,
    for constant ``w0``; from the nominal Lyapunov certificate otherwise.
    """
    return ultimate_bounds(model, leaders, nominal, q, d, w0)


def _certify(spec: Spec, options: CertifyOptions | None = None) -> Certificate:
    opts = options or options_from_spec(spec)
    model, n, g = spec.model, spec.robots, spec.gains
    declared = get_model(model)
    if opts.sample_time is not None:
        why = unsupported_reference(spec.reference.v0_expr, spec.reference.w0_expr)
        if why is not None:
            return _not_certified(spec, [_hyp("sampled-decay", SAMPLED_NAME, SAMPLED_EQ, Check(INCONCLUSIVE, why))],
                                  f"not certified: {why}")
    pre = _premises(spec)
    if pre.failure is not None:
        return pre.failure
    hyps = list(pre.hyps)
    w0 = spec.reference.w0_expr
    # 6. subsystem certificates, shared between robots with equal gains
    lyap: dict[str, LyapunovCertificate] = {}
    ids: dict[tuple, str] = {}
    per_id: dict[str, dict[int, str]] = {"nominal": {}, "heading": {}}
    # robots with the same exact gains have the same families, hence the same certificates: each
    # distinct gain set is derived and decided once (equal gains, equal A(w), equal w0)
    keys_of: dict[tuple, dict[str, tuple]] = {}
    count: dict[str, int] = {}
    for i in range(1, n + 1):
        raw = tuple(g.of(name, i) for name in declared.gains)
        if raw in keys_of:
            for subsystem, k in keys_of[raw].items():
                per_id[subsystem][i] = ids[k]
            continue
        keys_of[raw] = {}
        gi = dict(zip(declared.gains, raw))
        for subsystem in ("nominal", "heading"):
            fam = family(model, subsystem, gi)
            k = (subsystem, tuple(sorted(fam.gains.items())))
            keys_of[raw][subsystem] = k
            if k not in ids:
                sel = select_certificate(model, subsystem, gi, w0)
                if sel.certificate is None:
                    hyps.append(_hyp(f"{subsystem}-lyapunov", f"{subsystem} subsystem exponentially stable",
                                     fam.equation, Check(INCONCLUSIVE, sel.reason)))
                    lead = "no certificate" if sel.outcome is Outcome.REFUSED else "solver could not certify"
                    return _not_certified(spec, hyps, f"{lead} {fam.equation} for robot {i}: {sel.reason}",
                                          pe=pre.pe, bounds=pre.bounds)
                count[subsystem] = count.get(subsystem, 0) + 1
                ids[k] = f"{subsystem}-{count[subsystem]}"
                cert = sel.certificate
                if not fam.depends_on_w and cert.w0 != sp.sstr(w0):
                    # selection shares w-independent certificates between references: state this file's w0
                    # (sound: A does not depend on w, so w0 enters no inequality of the certificate)
                    cert = replace(cert, w0=sp.sstr(w0))
                lyap[ids[k]] = cert
                hyps.append(lyapunov_hypothesis(ids[k], cert))
            per_id[subsystem][i] = ids[k]
    sampled = None
    if opts.sample_time is not None:
        H = flint.fmpq(int(opts.sample_time.p), int(opts.sample_time.q))
        problems = {cid: (model, c.subsystem, dict(c.gains), sp.sstr(w0)) for cid, c in lyap.items()}
        found = search_sampled(problems, H)
        sampled = sampled_loop(H, found.certificates, found.max_sample_time, found.limit, per_id)
    return assemble(spec, opts, pre, tuple(hyps), lyap, per_id, sampled)


def assemble(spec: Spec, opts: CertifyOptions, pre: _Premises, hyps: tuple, lyap: dict[str, LyapunovCertificate],
             per_id: dict[str, dict[int, str]], sampled: SampledLoop | None = None) -> Certificate:
    """Steps 7-8: the envelope, robustness, target and the :class:`Certificate` (pipeline and ``check``).

    ``lyap`` are exactly checked certificates, ``per_id[subsystem][i]`` the id robot i uses;
    ``sampled`` the sampled-data section built from exactly checked certificates (``--sample-time``).
    ``check`` calls this with the file's certificates: one definition of every derived field.
    """
    model, n, g = spec.model, spec.robots, spec.gains
    hyps = list(hyps)
    per = {s: {i: lyap[cid] for i, cid in per_id[s].items()} for s in ("nominal", "heading")}
    # 7. envelope
    rho = q_str(flint.fmpq(int(opts.ball_radius.p), int(opts.ball_radius.q)))
    env = compose_envelopes(spec.formation.leaders, spec.formation.order, per["nominal"], per["heading"],
                            pre.om, pre.nu, pre.bv0, rho, pre.outputs, pre.ygrad)
    # 8. robustness
    q = opts.disturbance_robot
    rb = robustness_bounds(model, spec.formation.leaders, per["nominal"], q, opts.disturbance_bound,
                           spec.reference.w0_expr)
    ub = {i: b.bound for i, b in rb.items()}
    robots = []
    for e in env:
        i = e.robot
        useful = useful_transient(e.overshoot, e.log10_overshoot, e.x1_sup)
        robots.append(RobotEnvelope(i, per_id["nominal"][i], per_id["heading"][i], per["nominal"][i].rate_float,
                                    per["heading"][i].rate_float, e.rate_float,
                                    e.overshoot if useful else None, e.log10_overshoot if useful else None,
                                    e.x1_sup if useful else None, ub[i]))
    cl = min(r.closed_loop_rate for r in robots)
    finite = all(math.isfinite(e.log10_overshoot) for e in env)
    all_useful = all(r.overshoot is not None for r in robots)
    worst = max(robots, key=lambda r: r.log10_overshoot) if all_useful else None
    target = float(opts.target_rate)
    margins = {"target_rate": target, "rate_margin": cl - target}
    kpart = (f"max K = {worst.overshoot:.4g}" if worst is not None else
             f"{NO_USEFUL_TRANSIENT} (K > {TRANSIENT_K_MAX:g}) for robot(s) "
             + _ranges([r.robot for r in robots if r.overshoot is None]))
    hyps.append(_hyp("cascade-envelope", "cascade envelope", "Theorem 6.1", Check(
        VERIFIED if finite else INCONCLUSIVE,
        f"|e_i(t)| <= K_i e^(-lambda_i (t-t0)) |e_i(t0)| for max_j |e_j(t0)| <= {opts.ball_radius}; "
        f"min lambda = {cl:.6g}; {kpart}" if finite else "the envelope constant overflowed the ball arithmetic")))
    certified = finite and cl > 0 and cl >= target
    reason = None if certified else (f"certified closed-loop rate {cl:.6g} is below the target {target:.6g}"
                                     if finite else "no finite envelope constant")
    if target > 0:
        hyps.append(_hyp("target-rate", "rate >= target", "[certify].target_rate",
                         Check(VERIFIED if certified else REFUTED, f"{cl:.6g} vs target {target:.6g}")))
    if sampled is not None:
        chk, why = _sampled_check(sampled)
        hyps.append(_hyp("sampled-decay", SAMPLED_NAME, SAMPLED_EQ, chk))
        if certified and why is not None:
            certified, reason = False, why
    sep = None
    if opts.phases and all(math.isfinite(e.overshoot) and math.isfinite(e.x1_sup) for e in env):
        def envelope_on(radius: str) -> tuple:
            return compose_envelopes(spec.formation.leaders, spec.formation.order, per["nominal"], per["heading"],
                                     pre.om, pre.nu, pre.bv0, radius, pre.outputs, pre.ygrad)
        found = separation(model, spec.formation.leaders, opts.phases, rho, envelope_on)
        sep = None if found is None else found.to_json()
    robust = {"robot": q, "bound": float(opts.disturbance_bound), "channel": CHANNEL,
              "ultimate_bounds": {str(r.robot): r.ultimate_bound for r in robots},
              "method": {str(i): b.method for i, b in rb.items()},
              "note": "limsup of |x1_i| over every solution of the nonlinear loop (any initial error), and sup_t "
                      "|x1_i(t)| from x1(0) = 0; impulse-l1: the exact worst case of the linearized loop, bounded "
                      "above rigorously; lyapunov: from the nominal certificate; headings unaffected"}
    conservative = any(getattr(route_named(c.route), "conservative", False) for c in lyap.values())
    return Certificate(
        certified, model, n, spec.reference.as_dict(), reason, tuple(hyps), pre.pe, pre.bounds,
        nominal_rate=min(r.nominal_rate for r in robots), heading_rate=min(r.heading_rate for r in robots),
        closed_loop_rate=cl, overshoot=None if worst is None else worst.overshoot,
        log10_overshoot=None if worst is None else worst.log10_overshoot,
        ball_radius=sp.sstr(opts.ball_radius), route=", ".join(sorted({c.route for c in lyap.values()})),
        per_robot=tuple(robots), lyapunov=lyap, robustness=robust, margins=margins, conservative=conservative,
        composition={"bv0": q_str(pre.bv0), "om": {str(i): q_str(v) for i, v in pre.om.items()},
                     "nu": {str(i): q_str(v) for i, v in pre.nu.items()}, "leaders": list(spec.formation.leaders)},
        gains={name: [sp.sstr(v) for v in g[name]] for name in g.names}, sampled=sampled, separation=sep,
        # the schedule is stated with the separation it is the input of (none: nothing depends on it)
        schedule=() if sep is None else tuple(
            {"start": sp.sstr(ph.start), "offsets": [[sp.sstr(sp.sympify(v)) for v in row] for row in ph.offsets]}
            for ph in opts.phases))


#: Display name and equations of the sampled-data hypothesis (id ``sampled-decay``).
SAMPLED_NAME = "sampled-data loop exponentially stable"
SAMPLED_EQ = "(15)/(26) under zero-order hold"


def _sampled_check(s: SampledLoop) -> tuple[Check, str | None]:
    """The sampled hypothesis' verdict and, when the sample time is not certified, the reason."""
    limit = (f"max_sample_time = {s.max_sample_time_float:.6g} s (rate {s.limit_rate:.6g} there)"
             if s.limit else "no sample time is certified")
    if not s.certificates:
        why = f"sampled-data loop: sample time H = {float(Fraction(s.sample_time)):.6g} s is not certified; {limit}"
        return Check(REFUTED, why), why
    return Check(VERIFIED, f"at H = {float(Fraction(s.sample_time)):.6g} s: rate {s.rate:.6g} (nominal "
                           f"{s.nominal_rate:.6g}, heading {s.heading_rate:.6g}); {limit}; exact re-check of "
                           "every subsystem (ball matrix exponentials, intersample included); linearized sampled "
                           "loop: local"), None
