"""Actuator limits: the commands (15)/(26) along every trajectory from a ball, bounded through the envelope.

``[limits]`` names one bound per input of the model: ``v_max``, ``w_max`` for the kinematic
controller (15) (linear and angular velocity), ``u1_max``, ``u2_max`` for the force/torque
controller (26); generally ``<input>_max`` for each declared input.

Soundness
---------
:func:`command_laws` reads every input's law from the model's controller and checks, on the
declaration, that it has the form ``u_i = s_i (l_i + r_i(e_i))``: ``l`` one of the leader's
velocities ``v_L, w_L`` or their derivatives, entering linearly with a coefficient ``s`` (a
parameter such as m, or 1), and ``r`` linear in the robot's errors, with the recursion
property that the follower's ``l`` *is* this robot's ``u / s``: for ``l = v_L`` the input is the
velocity itself (kinematic (15)); for ``l = v_L'`` the plant rule gives ``v' = u / s`` ((22d),
(22e)).  At R0, ``l`` is the reference ``v_0, w_0`` or its derivative.  Hence, along the path
``i, L(i), ...`` to R0,

    |u_i(t)| <= |s_i| ( sup|l_0| + sum_{j in path(i)} |grad r_j| S_j ),

where ``S_j`` bounds ``sup_t`` of the part of ``e_j`` that ``r_j`` reads: ``M_j = x1_sup`` of the
cascade envelope (:func:`~formation_verify.certification.envelope.compose_envelopes`, on the ball
``max_j |e_j(t0)| <= rho``) when it reads x1 only; ``k2_j rho`` (the heading certificate's
``sqrt(p_max / p_min)``; (17b)/(30) are decoupled per robot) when it reads x2 only; ``K_j rho``
otherwise.  Every term is an upper bound (the envelope's ball arithmetic rounded up, the gain
norms :func:`~formation_verify.arith.rational_upper`), summed exactly in rationals.  The bound
grows with rho, so :func:`largest_ball` bisects on rho and re-verifies its answer at the exact
rational rho it states.  The unsaturated analysis applies on that ball: the commands never hit
the limits.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from functools import lru_cache
from typing import Any, Mapping, Sequence

import flint
import numpy as np
import sympy as sp

from formation_verify.arith import arb_of, ball_bounds, parse_q, q_str, rational_down, rational_upper
from formation_verify.certification.envelope import compose_envelopes
from formation_verify.certification.falsify import error_size, simulate_errors
from formation_verify.certification.reference import sup_bound
from formation_verify.defaults import (LIMITS_BALL_RANGE, LIMITS_BISECTION_STEPS, LIMITS_SEARCH_DT, LIMITS_SEARCH_SAMPLES,
                                       LIMITS_SEARCH_T_END)
from formation_verify.errors import SpecError
from formation_verify.expr import T
from formation_verify.models import get_model
from formation_verify.models.base import unicycle
from formation_verify.spec import Spec, number_option
from formation_verify.symbolic.symbols import PAIR

__all__ = ["CommandLaw", "command_laws", "limit_keys", "limits_from_spec", "command_bounds", "largest_ball",
           "limits_hold_on_ball", "limits_section", "commands_along", "search_violation"]

#: The leader quantities a law may read: symbol -> (velocity, derivative order).
_LEADER = {PAIR.vL: (PAIR.v, 0), PAIR.wL: (PAIR.w, 0), PAIR.vL_dot: (PAIR.v, 1), PAIR.wL_dot: (PAIR.w, 1)}
#: The same quantities at R0: the reference and its derivative.
_ROOT = {PAIR.vL: (PAIR.v0, 0), PAIR.wL: (PAIR.w0, 0), PAIR.vL_dot: (PAIR.v0, 1), PAIR.wL_dot: (PAIR.w0, 1)}


@dataclass(frozen=True)
class CommandLaw:
    """One input's law ``u = s (l + r(e))`` (module docstring), derived from the model's controller."""

    input: str
    scale: sp.Expr
    leader: sp.Symbol
    r: sp.Expr
    gradient: sp.Expr
    part: str

    @property
    def key(self) -> str:
        return _key(self.input)


@lru_cache(maxsize=None)
def command_laws(model: str) -> tuple[CommandLaw, ...]:
    """The laws of the model's inputs; ``ValueError`` if one does not have the form the bound needs."""
    declared = get_model(model)
    law = declared.controller()
    x1, x2 = tuple(declared.x1), tuple(declared.x2)
    states = x1 + x2
    body = unicycle("i")
    rules = declared.plant_rules(body)
    out = []
    for u in declared.inputs:
        e = sp.expand(sp.sympify(law[u]))
        leaders = [s for s in _LEADER if e.has(s)]
        if len(leaders) != 1:
            raise ValueError(f"{model}: the law of {u} reads {len(leaders)} leader quantities, not one")
        lead = leaders[0]
        s = sp.simplify(e.diff(lead))
        if s.has(lead, *states) or s == 0:
            raise ValueError(f"{model}: {lead} does not enter the law of {u} linearly")
        r = sp.expand(sp.simplify(e / s - lead))
        if r.has(*_LEADER) or any(sp.diff(r, a, b) != 0 for a in states for b in states):
            raise ValueError(f"{model}: the law of {u} is not l + (linear in the errors)")
        vel, order = _LEADER[lead]
        if order == 0:
            ok = vel == u
        else:
            body_vel = {PAIR.v: body.v, PAIR.w: body.w}[vel]
            rule = rules.get(sp.Derivative(body_vel, T))
            ok = rule is not None and sp.simplify(rule - u / s) == 0
        if not ok:
            raise ValueError(f"{model}: a follower's {lead} is not its leader's {u}/{s}: the recursion does not hold")
        grad = [sp.diff(r, a) for a in states]
        used = {a for a, g in zip(states, grad) if g != 0}
        part = "x1" if used <= set(x1) else ("x2" if used <= set(x2) else "e")
        out.append(CommandLaw(str(u), s, lead, r, sp.sqrt(sum(g ** 2 for g in grad)), part))
    return tuple(out)


def limit_keys(model: str) -> tuple[str, ...]:
    """The keys of ``[limits]`` for the model: ``<input>_max`` per declared input."""
    return tuple(_key(u) for u in get_model(model).inputs)


def _key(u: Any) -> str:
    return f"{str(u).replace('_', '')}_max"


def limits_from_spec(spec: Spec, override: Mapping[str, Any] | None = None) -> dict[str, sp.Rational] | None:
    """Validate ``[limits]`` (and command-line overrides): key -> positive exact bound; None when absent.

    A value ``"none"`` (how a certificate states an unlimited input) is left out."""
    raw = dict(spec.extra.get("limits", {}))
    raw.update(override or {})
    raw = {k: v for k, v in raw.items() if v != "none"}
    if not raw:
        return None
    keys = limit_keys(spec.model)
    out = {}
    for key, value in raw.items():
        where = f"limits.{key}"
        if key not in keys:
            raise SpecError(where, f"unknown key; the {spec.model} model has the inputs {', '.join(keys)}")
        out[key] = number_option(value, where, positive=True, state_range=True)
    try:
        command_laws(spec.model)
    except ValueError as err:
        raise SpecError("limits", f"limits are not supported for this model: {err}") from None
    return out


def _root_bound(lead: sp.Symbol, reference: Mapping[str, sp.Expr]) -> Fraction:
    sym, order = _ROOT[lead]
    expr = reference["v0" if sym == PAIR.v0 else "w0"]
    if order:
        expr = sp.diff(expr, T)
    chk, b = sup_bound(expr, T, label=str(lead))
    if not chk.holds or b is None:
        raise ValueError(f"no bound of sup|{lead}| at R0: {chk.evidence}")
    return _frac(rational_upper(b))


def _frac(q: Any) -> Fraction:
    q = q if isinstance(q, flint.fmpq) else parse_q(q)
    return Fraction(int(q.p), int(q.q))


def _upper_float(x: float) -> Fraction | None:
    return Fraction(x) if math.isfinite(x) else None


def _k2(cert: Any) -> Fraction:
    k = (arb_of(cert.pmax) / arb_of(cert.pmin)).sqrt()
    return _frac(ball_bounds(k)[1])


def command_bounds(spec: Spec, nominal: Mapping[int, Any], heading: Mapping[int, Any], om: Mapping[int, Any],
                   nu: Mapping[int, Any], bv0: Any, rho: Any) -> dict[str, dict[int, Fraction | None]]:
    """Input key -> robot -> upper bound of ``sup_t |u_i(t)|`` on the ball rho (None: no finite bound).

    ``nominal``/``heading``: robot -> its exactly checked Lyapunov certificates; ``om, nu, bv0``
    as for :func:`~formation_verify.certification.envelope.compose_envelopes`.
    """
    return _bounds_at(spec, _static(spec, heading), nominal, heading, om, nu, bv0, rho)


def _static(spec: Spec, heading: Mapping[int, Any]) -> dict:
    """What the bounds need that does not depend on rho: sup|l_0|, gain norms, scales, heading k2."""
    refs = {"v0": spec.reference.v0_expr, "w0": spec.reference.w0_expr}
    declared = get_model(spec.model)
    out = {"k2": {i: _k2(heading[i]) for i in spec.formation.order}, "laws": []}
    for law in command_laws(spec.model):
        grads, scales = {}, {}
        for i in spec.formation.order:
            sub = {PAIR.gain(g): spec.gains.of(g, i) for g in declared.all_gains}
            grads[i] = _frac(rational_upper(law.gradient.xreplace(sub)))
            scales[i] = _frac(rational_upper(sp.Abs(law.scale.xreplace(sub))))
        out["laws"].append((law, _root_bound(law.leader, refs), grads, scales))
    return out


def _bounds_at(spec: Spec, static: dict, nominal, heading, om, nu, bv0, rho: Any) -> dict[str, dict[int, Any]]:
    rho = rho if isinstance(rho, flint.fmpq) else parse_q(rho)
    env = {e.robot: e for e in compose_envelopes(spec.formation.leaders, spec.formation.order, nominal, heading,
                                                 om, nu, bv0, q_str(rho))}
    rho_f = _frac(rho)
    out: dict[str, dict[int, Fraction | None]] = {}
    for law, q0, grads, scales in static["laws"]:
        acc: dict[int, Fraction | None] = {0: q0}
        res: dict[int, Fraction | None] = {}
        for i in spec.formation.order:
            L = spec.formation.leaders[i - 1]
            e = env[i]
            if law.part == "x1":
                S = _upper_float(e.x1_sup)
            elif law.part == "x2":
                S = static["k2"][i] * rho_f
            else:
                S = None if _upper_float(e.overshoot) is None else _upper_float(e.overshoot) * rho_f
            acc[i] = None if acc[L] is None or S is None else acc[L] + grads[i] * S
            res[i] = None if acc[i] is None else scales[i] * acc[i]
        out[law.key] = {i: res[i] for i in sorted(res)}
    return out


def _holds(bounds: Mapping[str, Mapping[int, Fraction | None]], limits: Mapping[str, Any]) -> bool:
    for key, per in bounds.items():
        if key in limits:
            lim = Fraction(str(limits[key]))
            if any(b is None or b > lim for b in per.values()):
                return False
    return True


def largest_ball(spec: Spec, nominal, heading, om, nu, bv0, limits: Mapping[str, Any]) -> flint.fmpq | None:
    """The largest rho found (bisection on log rho in :data:`~formation_verify.defaults.LIMITS_BALL_RANGE`) for
    which every bounded command stays within its limit, re-verified at the exact rational stated; None if none."""
    lo_e, hi_e = (math.log(x) for x in LIMITS_BALL_RANGE)
    static = _static(spec, heading)

    def ok(rho: flint.fmpq) -> bool:
        return _holds(_bounds_at(spec, static, nominal, heading, om, nu, bv0, rho), limits)

    def q(x: float) -> flint.fmpq:
        return rational_down(x, 15) if x >= 1e-12 else flint.fmpq(0)

    if not ok(q(math.exp(lo_e))):
        return None
    if ok(q(math.exp(hi_e))):
        return q(math.exp(hi_e))
    for _ in range(LIMITS_BISECTION_STEPS):
        mid = 0.5 * (lo_e + hi_e)
        if ok(q(math.exp(mid))):
            lo_e = mid
        else:
            hi_e = mid
    rho = q(math.exp(lo_e))
    return rho if rho > 0 and ok(rho) else None


def _text(b: Fraction | None) -> str:
    return "none" if b is None else (str(b.numerator) if b.denominator == 1 else f"{b.numerator}/{b.denominator}")


def _envelope_inputs(lyapunov: Mapping[str, Any], per_robot: Sequence[Any], composition: Mapping[str, Any]) -> tuple:
    """``(nominal, heading, om, nu, bv0)`` of :func:`command_bounds` from a certificate's checked data."""
    nominal = {r.robot: lyapunov[r.nominal] for r in per_robot}
    heading = {r.robot: lyapunov[r.heading] for r in per_robot}
    om = {int(k): parse_q(v) for k, v in composition["om"].items()}
    nu = {int(k): parse_q(v) for k, v in composition["nu"].items()}
    return nominal, heading, om, nu, parse_q(composition["bv0"])


def limits_hold_on_ball(spec: Spec, lyapunov: Mapping[str, Any], per_robot: Sequence[Any],
                        composition: Mapping[str, Any], rho: Any, limits: Mapping[str, Any]) -> bool:
    """Whether every bounded command stays within ``limits`` on the ball ``rho`` (one envelope, no search).

    What :func:`largest_ball` decides at each bisection step; :mod:`~formation_verify.certification.tuning`
    asks it first, since a candidate whose limits hold on the configured ball needs no bisection.
    """
    nominal, heading, om, nu, bv0 = _envelope_inputs(lyapunov, per_robot, composition)
    return _holds(command_bounds(spec, nominal, heading, om, nu, bv0, rho), limits)


def limits_section(spec: Spec, lyapunov: Mapping[str, Any], per_robot: Sequence[Any], composition: Mapping[str, Any],
                   ball_radius: Any, limits: Mapping[str, Any]) -> dict:
    """The ``limits`` section of a certificate from its (checked) data: pipeline and ``check``.

    ``limits`` names every input of the model (``"none"`` for an unlimited one), ``largest_ball``
    (exact text, or ``"none"``), ``holds_on_certified_ball`` and the per-robot command bounds at
    ``min(largest_ball, ball_radius)`` (rationals rounded up to floats).
    """
    nominal, heading, om, nu, bv0 = _envelope_inputs(lyapunov, per_robot, composition)
    rho_star = largest_ball(spec, nominal, heading, om, nu, bv0, limits)
    ball = parse_q(ball_radius)
    at = None if rho_star is None else min(rho_star, ball)
    bounds = {} if at is None else command_bounds(spec, nominal, heading, om, nu, bv0, at)
    return {"limits": {k: sp.sstr(sp.Rational(str(limits[k]))) if k in limits else "none" for k in limit_keys(spec.model)},
            "largest_ball": "none" if rho_star is None else q_str(rho_star),
            "holds_on_certified_ball": rho_star is not None and rho_star >= ball,
            "bounds_ball": "none" if at is None else q_str(at),
            "bounds": {k: {str(i): float(b) * (1 + 2.0 ** -50) if b is not None else "none" for i, b in per.items()}
                       for k, per in bounds.items()}}


def commands_along(spec: Spec, times: np.ndarray, errors: np.ndarray) -> dict[str, np.ndarray]:
    """The commands ``u_i(t)`` along a simulated error trajectory (falsification only): key -> (T, n) array."""
    declared = get_model(spec.model)
    states = tuple(declared.error_state)
    out = {}
    for law in command_laws(spec.model):
        sym, order = _ROOT[law.leader]
        ref = spec.reference.v0_expr if sym == PAIR.v0 else spec.reference.w0_expr
        ref = sp.diff(ref, T) if order else ref
        q0 = sp.lambdify(T, ref, "numpy")
        acc = {0: np.broadcast_to(np.asarray(q0(times), float), times.shape).copy()}
        vals = np.zeros((len(times), spec.robots))
        for i in spec.formation.order:
            L = spec.formation.leaders[i - 1]
            sub = {PAIR.gain(g): spec.gains.of(g, i) for g in declared.all_gains}
            r = sp.lambdify(states, law.r.xreplace(sub), "numpy")
            ri = np.broadcast_to(np.asarray(r(*[errors[:, i - 1, k] for k in range(len(states))]), float), times.shape)
            acc[i] = acc[L] + ri
            vals[:, i - 1] = float(law.scale.xreplace(sub)) * acc[i]
        out[law.key] = vals
    return out


def search_violation(spec: Spec, limits: Mapping[str, Any], rho: float, *, samples: int = LIMITS_SEARCH_SAMPLES,
                     t_end: float = LIMITS_SEARCH_T_END, dt: float = LIMITS_SEARCH_DT, seed: int = 0) -> dict:
    """Falsification beside :func:`largest_ball`: simulate from initial errors on the sphere ``max_j |e_j| = rho``
    (random directions, every robot at the radius) and report the largest command ratio ``|u| / limit`` seen.

    A simulation, not a proof; a ratio above 1 from the certified ball would be a bug of the bound.
    """
    rng = np.random.default_rng(seed)
    n, k = spec.robots, error_size(spec.model)
    worst = {key: 0.0 for key in limits}
    violations = 0
    for _ in range(samples):
        e0 = rng.normal(size=(n, k))
        e0 *= rho / np.linalg.norm(e0, axis=1, keepdims=True)
        times, E = simulate_errors(spec, e0, t_end, dt=dt)
        cmds = commands_along(spec, times, E)
        hit = False
        for key, lim in limits.items():
            ratio = float(np.max(np.abs(cmds[key]))) / float(Fraction(str(lim)))
            worst[key] = max(worst[key], ratio)
            hit |= ratio > 1
        violations += hit
    return {"samples": samples, "radius": float(rho), "t_end": t_end, "worst_ratio": worst, "violations": violations,
            "note": "simulation search for a violating initial error (falsification, not a proof)"}
