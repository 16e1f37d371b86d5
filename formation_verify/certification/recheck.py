"""``formation-verify check``: re-check a saved certificate without any solver.

Every Lyapunov certificate is decided again by
:func:`~formation_verify.certification.routes.check_lyapunov`; the reference, the gains and the
composition data (``sup|v0|``, the recursion gradient bounds of (15)/(24)) are recomputed from
the file's exact data (expressions through the whitelist parser); the envelope of
:mod:`formation_verify.certification.envelope` is recomputed, and no stated rate may exceed, no
stated overshoot fall below, the recomputed one (relative slack
:data:`~formation_verify.defaults.RECHECK_SLACK` on the float figures only).
"""
from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from formation_verify.arith import parse_q, pq, rational_upper
from formation_verify.certification.certificate import Certificate
from formation_verify.certification.envelope import compose_envelopes, interconnection_structure
from formation_verify.certification.family import family
from formation_verify.certification.reference import sup_bound
from formation_verify.certification.routes import check_lyapunov
from formation_verify.claims import REFUTED, Check
from formation_verify.defaults import RECHECK_SLACK
from formation_verify.expr import T as t
from formation_verify.expr import parse_expression
from formation_verify.models import get_model
from formation_verify.spec import Formation
from formation_verify.symbolic.symbols import PAIR

__all__ = ["Recheck", "recheck"]


@dataclass(frozen=True)
class Recheck:
    """The outcome of :func:`recheck`: whether the certificate holds, and the messages (in order)."""

    ok: bool
    messages: tuple[str, ...]


def _exact(text: object) -> sp.Rational:
    """A rational read from the file: only ``"p/q"`` text or an int (never sympify)."""
    return sp.Rational(*pq(parse_q(text)))


def recheck(cert: Certificate) -> Recheck:
    """Re-check a saved certificate without any solver (see the module docstring)."""
    ok, msgs = _recheck(cert)
    return Recheck(ok, tuple(msgs))


def _recheck(cert: Certificate) -> tuple[bool, list[str]]:
    msgs: list[str] = []
    if not cert.certified:
        return False, [f"the certificate says not certified: {cert.reason}"]
    ok = True
    for key, lc in cert.lyapunov.items():
        try:
            chk = check_lyapunov(lc)
        except (ValueError, TypeError, ZeroDivisionError) as err:
            chk = Check(REFUTED, f"malformed: {err}")
        msgs.append(f"{key}: {chk.verdict}: {chk.evidence}")
        ok &= chk.holds
        if lc.w0 != sp.sstr(parse_expression(cert.reference["w0"], key="reference.w0")) and lc.subsystem == "nominal":
            msgs.append(f"{key}: w0 of the certificate differs from the reference")
            ok = False
    if not ok:
        return False, msgs
    slack = 1 + RECHECK_SLACK
    try:
        comp = cert.composition
        leaders = tuple(int(x) for x in comp["leaders"])
        n = len(leaders)
        v0 = parse_expression(cert.reference["v0"], key="reference.v0")
        chk, b = sup_bound(v0, t, label="v0")
        if not chk.holds or rational_upper(b) > parse_q(comp["bv0"]):
            return False, msgs + ["sup|v0| bound of the composition is not valid"]
        _, om_expr, nu_expr = interconnection_structure(cert.model)
        om, nu = {}, {}
        for i in range(1, n + 1):
            sub = {PAIR.gains[k]: _exact(cert.gains[k][i - 1]) for k in get_model(cert.model).gains}
            om[i], nu[i] = rational_upper(om_expr.xreplace(sub)), rational_upper(nu_expr.xreplace(sub))
            if om[i] > parse_q(comp["om"][str(i)]) or nu[i] > parse_q(comp["nu"][str(i)]):
                return False, msgs + [f"robot {i}: recursion gradient bounds are not valid"]
        nominal, heading = {}, {}
        for r in cert.per_robot:
            i = int(r.robot)
            nominal[i], heading[i] = cert.lyapunov[r.nominal], cert.lyapunov[r.heading]
            gi = {k: _exact(cert.gains[k][i - 1]) for k in get_model(cert.model).gains}
            for lc in (nominal[i], heading[i]):
                want = {k: sp.Rational(v) for k, v in family(cert.model, lc.subsystem, gi).gains.items()}
                if {k: _exact(v) for k, v in lc.gains.items()} != want:
                    return False, msgs + [f"robot {i}: certificate {lc.subsystem} is for other gains"]
        order = Formation(leaders, tuple((0, 0, 0) for _ in leaders)).order
        env = compose_envelopes(leaders, order, nominal, heading, om, nu, comp["bv0"], cert.ball_radius)
    except (KeyError, ValueError, TypeError, ZeroDivisionError) as err:
        return False, msgs + [f"malformed composition data: {err}"]
    for e, r in zip(env, sorted(cert.per_robot, key=lambda r: r.robot)):
        lam = e.rate_float
        if r.closed_loop_rate is None or r.closed_loop_rate > lam * slack:
            return False, msgs + [f"robot {e.robot}: stated rate {r.closed_loop_rate} exceeds the recomputed {lam}"]
        if r.log10_overshoot is None or r.log10_overshoot < e.log10_overshoot * (1 - RECHECK_SLACK) - RECHECK_SLACK:
            return False, msgs + [f"robot {e.robot}: stated log10 K {r.log10_overshoot} is below the "
                                  f"recomputed {e.log10_overshoot}"]
    cl = min(e.rate_float for e in env)
    if cert.closed_loop_rate is None or cert.closed_loop_rate > cl * slack:
        return False, msgs + [f"stated closed-loop rate {cert.closed_loop_rate} exceeds the recomputed {cl}"]
    nom = min(cert.lyapunov[r.nominal].rate_float for r in cert.per_robot)
    head = min(cert.lyapunov[r.heading].rate_float for r in cert.per_robot)
    if cert.nominal_rate > nom * slack or cert.heading_rate > head * slack:
        return False, msgs + ["stated nominal/heading rate exceeds the certificates'"]
    msgs.append(f"envelope recomputed: closed-loop rate {cl:.6g}, max log10 K "
                f"{max(e.log10_overshoot for e in env):.4g}")
    return True, msgs
