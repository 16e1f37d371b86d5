"""Certified separation: a lower bound on the distance between every pair of robots, for all t >= 0.

Statement
---------
For every initial error with ``max_j |e_j(t0)| <= rho`` and every phase p of the offset schedule
(phase 1: the formation's offsets (13) from t0; phase p > 1: the offsets of the p-th switch, from
its time ``T_p``), every pair of robots ``i != j`` satisfies, for every t of the phase,

    |(x_i, y_i)(t) - (x_j, y_j)(t)| >= min_distance_p,

and the set-up is *collision-free* on the ball when every phase's ``min_distance_p > 0``.
``collision_free_radius`` is the largest radius of the candidate grid ``rho (4/5)^k``
(:data:`~formation_verify.defaults.SEPARATION_RADII`) for which that holds (``"0"`` if none).

Soundness
---------
By (13) with zero heading offsets, ``(x_L, y_L) - (x_k, y_k) = d_k + p_k`` with ``d_k`` robot k's
offset and ``p_k = R(th_k)^T (e_kx, e_ky)`` (the rotation (2) preserves length), so summing
along the tree, ``(x_i, y_i) - (x_j, y_j) = D_ij + sum_{k in path(j)} p_k - sum_{k in path(i)} p_k``
over the symmetric difference of the two paths to R0 (the common part cancels), with
``D_ij = sum_{k in path(j) - path(i)} d_k - sum_{k in path(i) - path(j)} d_k``.  Hence

    |(x_i, y_i) - (x_j, y_j)| >= |D_ij| - sum_{k in path(i) xor path(j)} |p_k|,   |p_k| <= |x1_k| <= M_k,

``M_k`` the certified ``sup_t |x1_k(t)|`` of the envelope (:mod:`.envelope`) on the phase's
ball (``e_x``, ``e_y`` are components of x1: checked on the model declaration).  At a switch
the positions do not move, so ``p'_k = p_k + d_k - d'_k`` and the headings are unchanged:
``|e'_k(T_p)| <= |e_k(T_p)| + |d_k - d'_k| <= K_k e^{-lambda_k (T_p - T_{p-1})} rho_{p-1} + |d_k - d'_k|``
(the envelope of the previous phase), which is the next phase's ball radius ``rho_p``
(rounded up to a rational).  Every number is a ball (arb); distances are their lower ends.
The switch itself can be a jump of several metres (the paper's triangle -> line switch moves
R5's offset by 6 m), and then no ball is small enough: the radius is 0 and the reason is said.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Sequence

import flint
import sympy as sp

from formation_verify.arith import arb_eval, ball_bounds, grid_up, q_str
from formation_verify.certification.envelope import EnvelopeBound
from formation_verify.defaults import SEPARATION_MAX_ROBOTS, SEPARATION_RADII
from formation_verify.models import get_model
from formation_verify.symbolic.symbols import PAIR
from formation_verify.tree import path_to_root

__all__ = ["Phase", "PhaseSeparation", "Separation", "separation", "pair_offsets", "position_error_bounded"]


@dataclass(frozen=True)
class Phase:
    """One phase of the offset schedule: from ``start`` (exact, s) the offsets ``(dx, dy, dth)`` (exact) per robot."""

    start: sp.Expr
    offsets: tuple


@dataclass(frozen=True)
class PhaseSeparation:
    """A phase's ball radius (rational text), certified minimum distance (lower bound, m; 0: none certified), closest pair."""

    start: str
    offsets: tuple
    ball_radius: str
    min_distance: float
    closest_pair: tuple[int, int]


@dataclass(frozen=True)
class Separation:
    """Per-phase separation on the file's ball, whether it is collision-free, and the largest such radius."""

    phases: tuple[PhaseSeparation, ...]
    collision_free: bool
    collision_free_radius: str
    first_phase_radius: str
    note: str

    def to_json(self) -> dict:
        return {"phases": [{"start": p.start, "offsets": [list(r) for r in p.offsets], "ball_radius": p.ball_radius,
                            "min_distance": p.min_distance, "closest_pair": list(p.closest_pair)} for p in self.phases],
                "collision_free": self.collision_free, "collision_free_radius": self.collision_free_radius,
                "first_phase_radius": self.first_phase_radius, "note": self.note}


def position_error_bounded(model: str) -> bool:
    """Whether ``e_x`` and ``e_y`` are components of the model's x1 (then ``|p_k| <= |x1_k|``)."""
    x1 = get_model(model).x1
    return PAIR.e_x in x1 and PAIR.e_y in x1


def _lower(x: flint.arb) -> float:
    lo = ball_bounds(x)[0]
    return float(lo) * (1 + 2.0**-50) if lo < 0 else float(lo) * (1 - 2.0**-50)


def pair_offsets(leaders: tuple[int, ...], offsets: Sequence) -> dict[tuple[int, int], tuple[flint.arb, tuple[int, ...]]]:
    """``(i, j) -> (|D_ij| as a ball, symmetric difference of the paths)`` for every pair ``i < j``."""
    n = len(leaders)
    paths = {i: set(path_to_root(leaders, i)) for i in range(1, n + 1)}
    d = {k: (arb_eval(sp.sympify(offsets[k - 1][0]), flint.arb(0)), arb_eval(sp.sympify(offsets[k - 1][1]), flint.arb(0)))
         for k in range(1, n + 1)}
    out = {}
    for i in range(1, n + 1):
        for j in range(i + 1, n + 1):
            only_j, only_i = paths[j] - paths[i], paths[i] - paths[j]
            dx = sum((d[k][0] for k in only_j), flint.arb(0)) - sum((d[k][0] for k in only_i), flint.arb(0))
            dy = sum((d[k][1] for k in only_j), flint.arb(0)) - sum((d[k][1] for k in only_i), flint.arb(0))
            out[(i, j)] = ((dx * dx + dy * dy).sqrt(), tuple(sorted(only_i | only_j)))
    return out


def _phase_distance(leaders, offsets, env: Sequence[EnvelopeBound]) -> tuple[float, tuple[int, int]]:
    M = {e.robot: flint.arb(e.x1_sup) for e in env}
    best = None
    for pair, (dist, diff) in pair_offsets(leaders, offsets).items():
        low = _lower(dist - sum((M[k] for k in diff), flint.arb(0)))
        if best is None or low < best[0]:
            best = (low, pair)
    return best


def _jump(old: Sequence, new: Sequence, k: int) -> flint.arb:
    dx = arb_eval(sp.sympify(old[k - 1][0]) - sp.sympify(new[k - 1][0]), flint.arb(0))
    dy = arb_eval(sp.sympify(old[k - 1][1]) - sp.sympify(new[k - 1][1]), flint.arb(0))
    return (dx * dx + dy * dy).sqrt()


def _evaluate(leaders, phases: Sequence[Phase], rho: flint.fmpq,
              compose: Callable[[str], Sequence[EnvelopeBound]]) -> list[PhaseSeparation] | None:
    """The separation of every phase for the ball ``rho`` of phase 1 (None if an envelope is not finite)."""
    out = []
    radius = rho
    for p, ph in enumerate(phases):
        env = compose(q_str(radius))
        if any(not (e.x1_sup < float("inf") and e.overshoot < float("inf")) for e in env):
            return None
        low, pair = _phase_distance(leaders, ph.offsets, env)
        low = max(low, 0.0)  # a distance is >= 0 anyway: 0 states that no separation is certified
        out.append(PhaseSeparation(sp.sstr(ph.start), tuple(tuple(sp.sstr(sp.sympify(v)) for v in row)
                                                             for row in ph.offsets), q_str(radius), low, pair))
        if p + 1 < len(phases):
            nxt = phases[p + 1]
            dt = arb_eval(sp.sympify(nxt.start) - sp.sympify(ph.start), flint.arb(0))
            r = flint.arb(0)
            for e in env:
                k = e.robot
                res = flint.arb(e.overshoot) * (-flint.arb(flint.fmpq(*_pq(e.closed_loop_rate))) * dt).exp() \
                    * flint.arb(radius)
                r = r.max(res + _jump(ph.offsets, nxt.offsets, k))
            radius = grid_up(ball_bounds(r)[1])
    return out


def _pq(text: str) -> tuple[int, int]:
    q = sp.Rational(text)
    return int(q.p), int(q.q)


def separation(model: str, leaders: tuple[int, ...], phases: Sequence[Phase], rho: Any,
               compose: Callable[[str], Sequence[EnvelopeBound]]) -> Separation | None:
    """The certified separation of the module docstring; ``compose(rho_text)`` gives the envelope on a ball.

    None when it is not stated (fewer than two robots or more than
    :data:`~formation_verify.defaults.SEPARATION_MAX_ROBOTS`, x1 without the position errors, or an
    envelope that is not finite).
    """
    if not 2 <= len(leaders) <= SEPARATION_MAX_ROBOTS or not position_error_bounded(model) or not phases:
        return None
    rho_q = flint.fmpq(*_pq(str(rho)))
    at_file = _evaluate(leaders, phases, rho_q, compose)
    if at_file is None:
        return None
    ok = all(p.min_distance > 0 for p in at_file)
    coincide = [(k, pair) for k, ph in enumerate(phases) for pair, (dist, _) in pair_offsets(leaders, ph.offsets).items()
                if _upper_float(dist) <= 0]
    if coincide:  # two robots with the same desired position: no tube separates them, whatever rho
        k, (i, j) = coincide[0]
        return Separation(tuple(at_file), False, "0", "0",
                          f"not collision-free for any ball: R{i} and R{j} have the same desired position in phase "
                          f"{k + 1} (offsets (13))")
    first = _largest(leaders, phases[:1], rho_q, compose)
    radius, note = ("0", "")
    if ok:
        radius = q_str(rho_q)
        note = f"collision-free on the ball of radius {q_str(rho_q)} (every phase)"
    else:
        # a later phase starts from at least the offset jump of its switch, whatever rho is
        worst = None
        for p in range(1, len(phases)):
            jump = max(_upper_float(_jump(phases[p - 1].offsets, phases[p].offsets, k)) for k in range(1, len(leaders) + 1))
            worst = max(worst or 0.0, jump)
        k_lo, k_hi, found = 1, SEPARATION_RADII, None
        floor_ok = True
        if worst:
            tail = _evaluate(leaders, phases, rho_q * flint.fmpq(4, 5) ** SEPARATION_RADII, compose)
            floor_ok = tail is not None and all(p.min_distance > 0 for p in tail)
        if floor_ok:
            while k_lo <= k_hi:  # least k with separation at rho (4/5)^k (monotone in rho; each answer verified)
                mid = (k_lo + k_hi) // 2
                got = _evaluate(leaders, phases, rho_q * flint.fmpq(4, 5) ** mid, compose)
                if got is not None and all(p.min_distance > 0 for p in got):
                    found, k_hi = mid, mid - 1
                else:
                    k_lo = mid + 1
        if found is not None:
            radius = q_str(rho_q * flint.fmpq(4, 5) ** found)
            note = f"collision-free for initial errors up to {radius} (every phase); not on the file's ball {q_str(rho_q)}"
        elif worst and not floor_ok:
            note = (f"not certified collision-free for any ball: a schedule switch moves an offset by "
                    f"{worst:.4g} m, and the tubes of the phase after it overlap")
        else:
            note = f"not certified collision-free for initial errors down to {q_str(rho_q * flint.fmpq(4, 5) ** SEPARATION_RADII)}"
    return Separation(tuple(at_file), ok, radius, first, note)


def _largest(leaders, phases: Sequence[Phase], rho_q: flint.fmpq, compose) -> str:
    """Largest ``rho (4/5)^k`` (k = 0..SEPARATION_RADII) at which ``phases`` are collision-free ("0" if none)."""
    def holds(k: int) -> bool:
        got = _evaluate(leaders, phases, rho_q * flint.fmpq(4, 5) ** k, compose)
        return got is not None and all(p.min_distance > 0 for p in got)

    if holds(0):
        return q_str(rho_q)
    if not holds(SEPARATION_RADII):
        return "0"
    lo, hi = 0, SEPARATION_RADII  # holds(hi), not holds(lo)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if holds(mid) else (mid, hi)
    return q_str(rho_q * flint.fmpq(4, 5) ** hi)


def _upper_float(x: flint.arb) -> float:
    return float(ball_bounds(x)[1])
