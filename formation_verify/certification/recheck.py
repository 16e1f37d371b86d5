"""``formation-verify check``: re-check a saved certificate without any solver.

``check`` is ``certify`` with the solver replaced by the file's own Lyapunov certificates:

1. the set-up the certificate is about (its *inputs*: model, reference, gains, tree, ball
   radius, disturbance, target; :data:`~formation_verify.certification.certificate.SCHEMA`) is
   read and validated (expressions by the whitelist parser, gains exact rationals);
2. the premises (gains positive, (19), PE (11), interconnection structure, gradient bounds of
   the recursions) are recomputed by the pipeline's own
   :func:`~formation_verify.certification.pipeline._premises`;
3. every Lyapunov certificate is decided by
   :func:`~formation_verify.certification.routes.check_lyapunov`, and each robot's
   ``nominal``/``heading`` entry must name a certificate of *that* subsystem, of that robot's
   gains, of the file's model and of the reference's ``w0`` (a re-pointed id is rejected);
   every certificate in the file is used by some robot;
4. the envelope, rates, transient constants, robustness bounds, target, ``conservative``,
   route and hypotheses are recomputed by :func:`~formation_verify.certification.pipeline.assemble`
   (the same function ``certify`` uses: one definition of every derived field);
5. the file is compared with the recomputation leaf by leaf, as the schema says: structural
   and exact fields equal, a stated rate (a lower bound) never above the recomputed one, a
   stated K, sup or ultimate bound (an upper bound) never below it (relative slack
   :data:`~formation_verify.defaults.RECHECK_SLACK` on floats only), informational fields
   skipped; a missing, extra, duplicated or reordered entry is rejected.

Anything malformed is a rejection with a one-line reason, never a traceback; only an
expression that the whitelist refuses is bad input (``SpecError``, exit 2).
"""
from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from functools import lru_cache
from typing import Any

import sympy as sp

from formation_verify.arith import parse_q, q_str
from formation_verify.certification.certificate import (NO_USEFUL_TRANSIENT, Certificate, LyapunovCertificate,
                                                        SampledCertificate, field_of, useful_transient)
from formation_verify.certification.family import family
from formation_verify.certification.limits import limit_keys, limits_from_spec, limits_section
from formation_verify.certification.pipeline import (CertifyOptions, _premises, assemble, limits_hypothesis,
                                                     lyapunov_hypothesis, pe_curve_data)
from formation_verify.certification.routes import check_lyapunov, route_named
from formation_verify.certification.tolerance import recompute_tolerance, tolerance_hypothesis
from formation_verify.certification.separation import Phase
from formation_verify.certification.sampled import check_sampled, sampled_loop, unsupported_reference
from formation_verify.claims import REFUTED, Check
from formation_verify.defaults import RECHECK_SLACK
from formation_verify.errors import SpecError
from formation_verify.expr import parse_constant, parse_expression
from formation_verify.models import get_model, model_names
from formation_verify.spec import spec_from_dict

__all__ = ["Recheck", "recheck"]

#: Transient fields a file may leave out (stating "no useful transient bound" instead).
_TRANSIENT = ("log10_overshoot", "x1_sup")


@dataclass(frozen=True)
class Recheck:
    """The outcome of :func:`recheck`: whether the certificate holds, the messages, the reason if not."""

    ok: bool
    messages: tuple[str, ...]
    reason: str | None = None


class _Rejected(Exception):
    """Internal: the first reason a certificate is rejected."""


def recheck(cert: Certificate) -> Recheck:
    """Re-check a saved certificate without any solver (see the module docstring)."""
    msgs: list[str] = []
    if not cert.certified:
        reason = f"the certificate says not certified: {cert.reason}"
        return Recheck(False, (reason,), reason)
    # the only bad-input case: an expression the whitelist refuses (raised, exit 2)
    ref = cert.reference
    if not hasattr(ref, "keys") or set(ref) != {"v0", "w0"}:
        return _reject(msgs, "reference: expected the keys v0, w0")
    for key in ("v0", "w0"):
        if not isinstance(ref[key], str):
            return _reject(msgs, f"reference.{key}: expected a string")
        parse_expression(ref[key], key=f"reference.{key}")
    try:
        _recheck(cert, msgs)
    except _Rejected as err:
        return _reject(msgs, str(err))
    except SpecError as err:
        return _reject(msgs, str(err))
    except (KeyError, TypeError, ValueError, AttributeError, IndexError, ZeroDivisionError, ArithmeticError) as err:
        return _reject(msgs, f"malformed certificate: {type(err).__name__}: {err}")
    return Recheck(True, tuple(msgs))


def _reject(msgs: list[str], reason: str) -> Recheck:
    reason = " ".join(str(reason).split())
    return Recheck(False, tuple(msgs) + (f"rejected: {reason}",), reason)


@lru_cache(maxsize=64)
def _decide(lc: LyapunovCertificate) -> Check:
    """check_lyapunov, memoized on the certificate's full (frozen) content."""
    try:
        return check_lyapunov(lc)
    except (ValueError, TypeError, ZeroDivisionError, KeyError, AttributeError) as err:
        return Check(REFUTED, f"malformed: {err}")


@lru_cache(maxsize=16)
def _curve(w0: sp.Expr) -> tuple:
    """pe_curve_data, memoized on the reference (the same curve certify attached)."""
    return pe_curve_data(w0)


def _int(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise _Rejected(f"{what}: expected an integer, got {value!r:.40}")
    return value


def _number(value: Any, what: str) -> Fraction:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _Rejected(f"{what}: expected a number, got {value!r:.40}")
    q = Fraction(value)
    if q < 0:
        raise _Rejected(f"{what}: expected a non-negative number, got {value!r}")
    return q


def _setup(cert: Certificate):
    """The inputs of the file as a Spec and CertifyOptions (structure checked on the way)."""
    if cert.model not in model_names():
        raise _Rejected(f"model: {cert.model!r:.40} is not a registered model")
    declared = get_model(cert.model)
    comp = cert.composition
    leaders = comp.get("leaders") if hasattr(comp, "get") else None
    if not isinstance(leaders, tuple) or not leaders:
        raise _Rejected("composition.leaders: expected a non-empty list")
    leaders = tuple(_int(x, "composition.leaders") for x in leaders)
    n = len(leaders)
    if _int(cert.robots, "robots") != n:
        raise _Rejected(f"robots = {cert.robots} but the tree has {n} robots")
    names = tuple(declared.gains) + tuple(declared.parameters)
    if set(cert.gains) != set(names):
        raise _Rejected(f"gains: expected the keys {', '.join(names)}, got {', '.join(map(str, cert.gains))}")
    exact: set[str] = set()  # gain texts already read as exact rationals (a chain repeats a few values)
    for k in names:
        row = cert.gains[k]
        if not isinstance(row, tuple) or len(row) != n:
            raise _Rejected(f"gains.{k}: expected {n} values (one per robot)")
        for i, v in enumerate(row):
            if not isinstance(v, str):
                raise _Rejected(f"gains.{k}[{i}]: expected rational text, got {v!r:.40}")
            if v in exact:
                continue
            try:
                parse_q(v)
            except (ValueError, ZeroDivisionError):
                raise _Rejected(f"gains.{k}[{i}] = {v!r:.40} is not an exact rational") from None
            exact.add(v)
    robots = [r.robot for r in cert.per_robot]
    if robots != list(range(1, n + 1)):
        raise _Rejected(f"per_robot: expected the robots 1..{n} once each, in order, got {robots[:12]}")
    data = {"model": cert.model, "robots": n, "reference": dict(cert.reference),
            "gains": {k: list(cert.gains[k]) for k in names},
            "formation": {"leaders": list(leaders), "offsets": [[0, 0, 0] for _ in leaders]}}
    try:
        spec = spec_from_dict(data, source="certificate")
    except SpecError as err:
        raise _Rejected(f"set-up of the certificate: {err}") from None
    if not isinstance(cert.ball_radius, str):
        raise _Rejected("ball_radius: expected rational text")
    try:
        rho = parse_q(cert.ball_radius)
    except (ValueError, ZeroDivisionError):
        raise _Rejected(f"ball_radius = {cert.ball_radius!r:.40} is not an exact rational") from None
    if rho <= 0:
        raise _Rejected(f"ball_radius = {cert.ball_radius} is not positive")
    rb, mg = cert.robustness, cert.margins
    q = rb.get("robot")
    if (q is None) != (n < 2):
        raise _Rejected("robustness.robot: a disturbance robot is stated exactly when there are 2 or more robots")
    if q is not None and not 1 <= _int(q, "robustness.robot") <= n:
        raise _Rejected(f"robustness.robot = {q} is not a robot of 1..{n}")
    H = None
    if cert.sampled is not None:
        try:
            Hq = parse_q(cert.sampled.sample_time)
        except (ValueError, ZeroDivisionError):
            raise _Rejected(f"sampled.sample_time = {cert.sampled.sample_time!r:.40} is not an exact rational") from None
        if Hq <= 0:
            raise _Rejected(f"sampled.sample_time = {cert.sampled.sample_time} is not positive")
        H = sp.Rational(int(Hq.p), int(Hq.q))
    phases = _phases(cert.schedule, n)
    opts = CertifyOptions(ball_radius=sp.Rational(int(rho.p), int(rho.q)), sample_time=H, phases=phases,
                          target_rate=sp.Rational(_number(mg.get("target_rate"), "margins.target_rate")),
                          disturbance_robot=q,
                          disturbance_bound=sp.Rational(_number(rb.get("bound"), "robustness.bound")))
    return spec, opts


def _phases(phases: Any, n: int) -> tuple[Phase, ...]:
    """The offset schedule stated in the file (input), validated; () without one."""
    if not isinstance(phases, tuple):
        raise _Rejected("schedule: expected a list")
    out: list[Phase] = []
    for k, ph in enumerate(phases):
        where = f"schedule[{k}]"
        if not hasattr(ph, "get") or not isinstance(ph.get("start"), str) or not isinstance(ph.get("offsets"), tuple):
            raise _Rejected(f"{where}: expected start (text) and offsets (rows)")
        start = parse_constant(ph["start"], key=f"{where}.start")
        rows = ph["offsets"]
        if len(rows) != n or any(not isinstance(r, tuple) or len(r) != 3 or not all(isinstance(v, str) for v in r)
                                 for r in rows):
            raise _Rejected(f"{where}.offsets: expected {n} rows of 3 exact texts")
        offs = tuple(tuple(parse_constant(v, key=f"{where}.offsets") for v in r) for r in rows)
        if (k == 0 and start != 0) or (k > 0 and not bool(start > out[-1].start)):
            raise _Rejected(f"{where}.start: phases start at 0 and at increasing times")
        out.append(Phase(start, offs))
    return tuple(out)


def _recheck(cert: Certificate, msgs: list[str]) -> None:
    spec, opts = _setup(cert)
    n, model = spec.robots, spec.model
    pre = _premises(spec)
    if pre.failure is not None:
        raise _Rejected(f"recomputed from the file's set-up: not certified: {pre.failure.reason}")
    w0 = sp.sstr(spec.reference.w0_expr)
    declared = get_model(model)
    lyap: dict[str, LyapunovCertificate] = {}
    per_id: dict[str, dict[int, str]] = {"nominal": {}, "heading": {}}
    # (subsystem, certificate id, exact gains) already shown to belong together: every test below
    # depends only on these (and on the file's model and w0), so a robot whose triple was checked
    # for an earlier robot passes the same tests; each robot's own triple is still formed and checked
    belongs: set[tuple] = set()
    for r in cert.per_robot:
        i = r.robot
        raw = tuple(spec.gains.of(k, i) for k in declared.gains)
        gi = dict(zip(declared.gains, raw))
        for subsystem in ("nominal", "heading"):
            cid = r[subsystem]
            lc = cert.lyapunov.get(cid)
            if lc is None:
                raise _Rejected(f"robot {i}: {subsystem} certificate {cid!r:.40} is not in the file")
            if (subsystem, cid, raw) in belongs:
                per_id[subsystem][i] = cid
                continue
            where = f"robot {i}: {subsystem} certificate {cid}"
            if lc.subsystem != subsystem:
                raise _Rejected(f"{where} is a certificate of the {lc.subsystem!r:.20} subsystem")
            if lc.model != model:
                raise _Rejected(f"{where} is for the model {lc.model!r:.20}, the file is {model}")
            fam = family(model, subsystem, gi)
            if lc.equation != fam.equation:
                raise _Rejected(f"{where} is labelled {lc.equation!r:.20}, the subsystem is {fam.equation}")
            want = {k: sp.Rational(v) for k, v in fam.gains.items()}
            try:
                have = {k: sp.Rational(*_pq(v)) for k, v in lc.gains.items()}
            except (ValueError, TypeError, ZeroDivisionError):
                raise _Rejected(f"{where}: gains are not exact rationals") from None
            if have != want:
                raise _Rejected(f"{where} is for other gains ({dict(lc.gains)}), robot {i} has {fam.gains}")
            if not fam.depends_on_w and (tuple(lc.interval) != ("0", "0") or lc.period is not None or lc.segments):
                raise _Rejected(f"{where}: {fam.equation} does not depend on w, so its interval is (0, 0), with "
                                "no period and no segments")
            if fam.depends_on_w and (lc.segments or lc.pe_bound is not None) and tuple(lc.interval) != ("0", "0"):
                raise _Rejected(f"{where}: a certificate with segment enclosures or PE-bound constants has no "
                                "interval (0, 0 expected)")
            route = route_named(lc.route)
            if lc.pe_bound is not None and route is not None and \
                    lc.pe_bound.get("conservative") is not bool(route.conservative):
                raise _Rejected(f"{where}: pe_bound.conservative must say {bool(route.conservative)} for route "
                                f"{lc.route}")
            if not isinstance(lc.w0, str) or sp.sstr(parse_expression(lc.w0, key=f"lyapunov.{cid}.w0")) != w0:
                raise _Rejected(f"{where} is for w0 = {lc.w0!r:.40}, the reference is w0 = {w0}")
            if cid not in lyap:
                chk = _decide(lc)
                msgs.append(f"{cid}: {chk.verdict}: {chk.evidence}")
                if not chk.holds:
                    raise _Rejected(f"{cid}: {chk.evidence}")
                lyap[cid] = lc
            belongs.add((subsystem, cid, raw))
            per_id[subsystem][i] = cid
    unused = [k for k in cert.lyapunov if k not in lyap]
    if unused:
        raise _Rejected(f"lyapunov: certificate(s) {', '.join(map(str, unused))} used by no robot")
    hyps = tuple(pre.hyps) + tuple(lyapunov_hypothesis(cid, lc) for cid, lc in lyap.items())
    sampled = None if cert.sampled is None else _recheck_sampled(cert, spec, lyap, per_id, msgs)
    rec = assemble(spec, opts, pre, hyps, lyap, per_id, sampled)
    if not rec.certified:
        raise _Rejected(f"recomputed: not certified: {rec.reason}")
    if "curve" in cert.pe or "curve_note" in cert.pe:
        curve, note = _curve(spec.reference.w0_expr)
        rec = rec.with_(pe={**dict(rec.pe), "curve": curve, "curve_note": note})
    if cert.necessity is not None:
        rec = rec.with_(necessity=cert.necessity)
    if cert.tolerance is not None:
        try:
            tol = recompute_tolerance(spec, cert.tolerance)
        except (ValueError, KeyError, TypeError) as err:
            raise _Rejected(f"tolerance: {err}") from None
        rec = rec.with_(tolerance=tol, hypotheses=tuple(rec.hypotheses) + (tolerance_hypothesis(tol, "recomputed"),))
    if cert.limits is not None:
        stated = cert.limits.get("limits") if hasattr(cert.limits, "get") else None
        if not hasattr(stated, "items") or set(stated) != set(limit_keys(model)):
            raise _Rejected(f"limits.limits: expected the keys {', '.join(limit_keys(model))}")
        try:
            limits = limits_from_spec(spec, {str(k): v for k, v in stated.items()})
        except SpecError as err:
            raise _Rejected(f"limits: {err}") from None
        lim = limits_section(spec, rec.lyapunov, rec.per_robot, rec.composition, rec.ball_radius, limits)
        if "search" in cert.limits:
            lim["search"] = cert.limits["search"]
        rec = rec.with_(limits=lim, hypotheses=tuple(rec.hypotheses) + (limits_hypothesis(lim, rec.ball_radius),))
    _compare(cert.to_json(), rec.to_json(), ())
    stated_k = [("overshoot", cert.overshoot)] + [(f"per_robot[{r.robot - 1}].overshoot", r.overshoot)
                                                  for r in cert.per_robot]
    for where, k in stated_k:
        if k is not None and not useful_transient(k, 0.0, 0.0):
            raise _Rejected(f"{where} = {k:.4g} is above the usefulness threshold TRANSIENT_K_MAX: the file must say "
                            f"{NO_USEFUL_TRANSIENT!r}")
    k = "no useful transient bound" if rec.overshoot is None else f"max K {rec.overshoot:.4g}"
    msgs.append(f"recomputed every field: closed-loop rate {rec.closed_loop_rate:.6g}, {k}")


@lru_cache(maxsize=64)
def _decide_sampled(sc: SampledCertificate) -> Check:
    """check_sampled, memoized on the certificate's full (frozen) content."""
    try:
        return check_sampled(sc)
    except (ValueError, TypeError, ZeroDivisionError, KeyError, AttributeError, IndexError) as err:
        return Check(REFUTED, f"malformed: {err}")


def _recheck_sampled(cert: Certificate, spec, lyap: dict, per_id: dict, msgs: list[str]):
    """The sampled section rebuilt from its exactly checked certificates, each tied to its robots, gains and w0."""
    s = cert.sampled
    why = unsupported_reference(spec.reference.v0_expr, spec.reference.w0_expr)
    if why is not None:
        raise _Rejected(f"sampled: {why}")
    w0 = parse_q(sp.sstr(spec.reference.w0_expr))
    H = parse_q(s.sample_time)
    limits = {sc.sample_time for sc in s.limit.values()}
    if len(limits) != 1:
        raise _Rejected("sampled.limit: the certificates at max_sample_time must share one sample time")
    Hmax = parse_q(next(iter(limits)))
    for part, certs, want in (("certificates", s.certificates, H), ("limit", s.limit, Hmax)):
        if set(certs) != set(lyap):
            raise _Rejected(f"sampled.{part}: expected one certificate per Lyapunov id {sorted(lyap)}, "
                            f"got {sorted(map(str, certs))[:8]}")
        for cid, sc in certs.items():
            where = f"sampled.{part}.{cid}"
            lc = lyap[cid]
            if sc.model != spec.model or sc.subsystem != lc.subsystem:
                raise _Rejected(f"{where} is for {sc.model!r:.20} {sc.subsystem!r:.20}, the id is {spec.model} "
                                f"{lc.subsystem}")
            if parse_q(sc.sample_time) != want:
                raise _Rejected(f"{where}: sample time {sc.sample_time!r:.30} is not {q_str(want)}")
            if parse_q(sc.w0) != w0:
                raise _Rejected(f"{where} is for w0 = {sc.w0!r:.30}, the reference is w0 = {q_str(w0)}")
            for i, c in per_id[lc.subsystem].items():
                if c == cid and any(parse_q(v) != parse_q(sp.sstr(spec.gains.of(k, i))) for k, v in sc.gains.items()):
                    raise _Rejected(f"{where} is for other gains ({dict(sc.gains)}) than robot {i}'s")
            chk = _decide_sampled(sc)
            msgs.append(f"{where}: {chk.verdict}: {chk.evidence}")
            if not chk.holds:
                raise _Rejected(f"{where}: {chk.evidence}")
    return sampled_loop(H, dict(s.certificates) or None, Hmax, dict(s.limit), per_id)


def _pq(text: Any) -> tuple[int, int]:
    q = parse_q(text)
    return int(q.p), int(q.q)


def _path(path: tuple) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "<top>"


def _compare(stated: Any, rec: Any, path: tuple) -> None:
    """Compare the file (canonical JSON) with the recomputation, as :data:`SCHEMA` says."""
    fld = field_of(path) if path else None
    if fld is not None and fld.kind == "informational":
        return
    if path == ("verdict",):
        return  # derived from the stated values; checked against them when the file is read
    if isinstance(rec, dict):
        if not isinstance(stated, dict):
            raise _Rejected(f"{_path(path)}: expected a table")
        no_k = stated.get("overshoot") == NO_USEFUL_TRANSIENT
        for k in rec:
            if k not in stated and not (no_k and k in _TRANSIENT) and not _informational(path + (k,)):
                raise _Rejected(f"{_path(path + (k,))}: missing")
        for k in stated:
            if k not in rec and not _informational(path + (k,)):
                raise _Rejected(f"{_path(path + (k,))}: not a field of this certificate (recomputed: absent)")
        for k in rec:
            if k in stated:
                _compare(stated[k], rec[k], path + (k,))
        return
    if isinstance(rec, list):
        if not isinstance(stated, list):
            raise _Rejected(f"{_path(path)}: expected a list")
        if len(stated) != len(rec):
            raise _Rejected(f"{_path(path)}: {len(stated)} entries, recomputed {len(rec)}")
        for k, (a, b) in enumerate(zip(stated, rec)):
            _compare(a, b, path + (k,))
        return
    if fld is None:
        raise _Rejected(f"{_path(path)}: field not declared in the certificate schema")
    sense = fld.sense if fld.kind == "recomputed" else "="
    if not _holds(stated, rec, sense):
        word = {"=": "differs from", "<=": "exceeds", ">=": "is below"}[sense]
        raise _Rejected(f"{_path(path)}: stated {stated!r:.60} {word} the recomputed {rec!r:.60}")


def _informational(path: tuple) -> bool:
    fld = field_of(path)
    return fld is not None and fld.kind == "informational"


def _holds(stated: Any, rec: Any, sense: str) -> bool:
    """``stated`` vs ``rec`` for one leaf: equal, or no stronger than it in the field's sense."""
    if sense == "=" or isinstance(rec, bool) or isinstance(stated, bool):
        return type(stated) is type(rec) and stated == rec
    if isinstance(stated, str) and stated == NO_USEFUL_TRANSIENT:
        return sense == ">="  # stating no transient bound is never stronger than stating one
    if isinstance(rec, str) and rec == NO_USEFUL_TRANSIENT:
        return False  # a K stated where the recomputed one is not a useful bound
    if isinstance(rec, (int, float)):
        if isinstance(stated, bool) or not isinstance(stated, (int, float)):
            return False
        slack = RECHECK_SLACK * max(abs(rec), 1e-300)
        return stated <= rec + slack if sense == "<=" else stated >= rec - slack
    if isinstance(rec, str):
        if not isinstance(stated, str):
            return False
        if stated == rec:
            return True
        a = parse_expression(stated, key="certificate value", variables=())
        b = parse_expression(rec, key="certificate value", variables=())
        diff = sp.simplify(b - a if sense == "<=" else a - b)
        return bool(diff.is_nonnegative)
    return False
