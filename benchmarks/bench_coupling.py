"""Measurement: how much of a leader's velocity transient reaches its follower, truly and through norms.

Run with ``python benchmarks/bench_coupling.py [--samples 3000] [--seed 1]``.  Nothing here proves
anything; it explains why the cascade envelope (``certification/envelope.py``) still grows
geometrically with the depth of the tree on the paper's ball (radius 1), and why no comparison
system built from norms can do much better.

Set-up: the paper's kinematic pair R0 -> R1 -> R2 (c1 = 2, c2 = 5, v0 = 15, w0 = 3).  Robot 2 is
forced by ``v_L h(e_th,2)`` with ``v_L = v_0 + y_1``, ``y_1 = c2 e_x,1`` (15), and rotated by
``delta_2 = w_2 - w_0``.  For random initial errors on the ball boundary (heading errors 0.5 .. 1 rad)
it integrates, by RK4 with step 0.002 s over 8 s, the HAND-WRITTEN error dynamics (25a)-(25c) with
(15) -- a second, hand-typed copy of the equations for this measurement only, like the baseline of
``bench_simulate.py`` -- twice: coupled, and with robot 1's influence removed (v_L = v_0,
w_1 = w_0).  It prints:

* the true effect of the coupling on robot 2's peak ``sup_t |x1_2(t)|`` (coupled minus uncoupled);
* the best any norm-based comparison can say about it *even when given robot 1's exact trajectory*:
  ``sup_tau |e^{A tau}| int_0^8 |y_1(u)| |h(e_th,2(u))| du`` (A the nominal matrix (20); the
  comparison only ever sees ``|y_1|`` and ``|h|``, not their directions and signs).

A comparison system along a chain then has ``M_i >= M_1 + kappa sum_{j<i} M_j`` with ``kappa`` at
least the second figure divided by robot 1's peak, so it grows like ``(1 + kappa)^depth``.
"""
from __future__ import annotations

import argparse

import numpy as np
from scipy.linalg import expm

C1, C2, V0, W0 = 2.0, 5.0, 15.0, 3.0


def rhs(E: np.ndarray, coupled: bool) -> np.ndarray:
    """Error dynamics (25a)-(25c) with (15) for a batch ``E[b, i, (e_x, e_y, e_th)]`` of a chain (hand-written)."""
    ex, ey, th = E[..., 0], E[..., 1], E[..., 2]
    if coupled:
        v = V0 + np.cumsum(C2 * ex, axis=1)
        w = W0 + np.cumsum(C1 * th, axis=1)
        vL = np.concatenate([np.full((E.shape[0], 1), V0), v[:, :-1]], axis=1)
    else:
        vL = np.full_like(ex, V0)
        v, w = vL + C2 * ex, W0 + C1 * th
    return np.stack([w * ey - v + vL * np.cos(th), -w * ex + vL * np.sin(th), -C1 * th], axis=-1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    S = args.samples
    e = rng.normal(size=(S, 2, 3))
    e[:, :, 2] = np.sign(e[:, :, 2]) * rng.uniform(0.5, 1, size=(S, 2))
    e[:, :, :2] *= np.sqrt(1 - e[:, :, 2:] ** 2) / np.linalg.norm(e[:, :, :2], axis=2, keepdims=True)
    A = np.array([[-C2, W0], [-W0, 0.0]])
    kA = max(np.linalg.norm(expm(A * t), 2) for t in np.linspace(0, 5, 501))
    h = 0.002

    def run(coupled: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        E = e.copy()
        peak1, peak2 = np.linalg.norm(E[:, 0, :2], axis=1), np.linalg.norm(E[:, 1, :2], axis=1)
        integral = np.zeros(S)
        for _ in range(int(8 / h)):
            integral += h * np.abs(C2 * E[:, 0, 0]) * np.abs(2 * np.sin(E[:, 1, 2] / 2))
            k1 = rhs(E, coupled)
            k2 = rhs(E + h / 2 * k1, coupled)
            k3 = rhs(E + h / 2 * k2, coupled)
            k4 = rhs(E + h * k3, coupled)
            E = E + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            peak1 = np.maximum(peak1, np.linalg.norm(E[:, 0, :2], axis=1))
            peak2 = np.maximum(peak2, np.linalg.norm(E[:, 1, :2], axis=1))
        return peak1, peak2, integral

    p1, coupled, integral = run(True)
    _, uncoupled, _ = run(False)
    norm_view = kA * integral
    print(f"{S} initial errors on the ball boundary, seed {args.seed}; sup_tau |e^(A tau)| = {kA:.3f}")
    print(f"robot 1 peak sup|x1_1|: max {p1.max():.2f}")
    print(f"robot 2 peak sup|x1_2|: coupled max {coupled.max():.2f}, uncoupled max {uncoupled.max():.2f}")
    print(f"true effect of the coupling on robot 2's peak: max {(coupled - uncoupled).max():.3f}")
    print(f"norm-based view of it, from the exact trajectories: max {norm_view.max():.3f}, median "
          f"{np.median(norm_view):.3f}; kappa >= {norm_view.max() / p1.max():.2f} "
          f"(true effect / robot 1 peak: {(coupled - uncoupled).max() / p1.max():.2f})")


if __name__ == "__main__":
    main()
