"""Every PNG plot of the toolkit (matplotlib, Agg backend).

Each function takes computed results and a path, writes one PNG and returns the path;
nothing here computes: trajectories come from :mod:`formation_verify.simulation`, the
mu(T) curve from :func:`formation_verify.certification.reference.mu_curve`, the gain grid from
:func:`formation_verify.certification.sweep.sweep`.

- simulated trajectories (:class:`~formation_verify.simulation.Trajectory`):
  :func:`plot_errors`, :func:`plot_paths`, :func:`plot_overview`, :func:`plot_chain`, :func:`plot_pe`;
- the PE constant mu(T) of (11): :func:`plot_mu_curve`;
- a certified-rate sweep over two gains: :func:`plot_sweep`.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

__all__ = ["COMPONENTS", "plot_errors", "plot_paths", "plot_overview", "plot_chain", "plot_pe", "plot_mu_curve",
           "plot_sweep"]

#: Error components of :attr:`Trajectory.errors`, with axis labels.
COMPONENTS = {"x": (0, "$e_x$ [m]"), "y": (1, "$e_y$ [m]"), "th": (2, r"$e_\theta$ [rad]")}


def _pyplot():
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    _pyplot().close(fig)
    return path


def plot_errors(traj, component: str, path: str | Path, *, title: str = "",
                inset: tuple[float, float] | None = None, inset_ylim: tuple[float, float] | None = None) -> Path:
    """One error component of every robot against time, with an optional zoom inset.

    Parameters
    ----------
    component : {"x", "y", "th"}
    inset : (t0, t1), optional
        Time window of the zoom inset (y range: the data in the window, or ``inset_ylim``).
    """
    plt = _pyplot()
    k, label = COMPONENTS[component]
    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    for i in range(traj.n):
        ax.plot(traj.t, traj.errors[:, i, k], lw=0.9, label=f"R{i + 1}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(label)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(ncol=min(traj.n, 5), fontsize=7, loc="upper right")
    if inset is not None:
        sub = ax.inset_axes([0.42, 0.12, 0.33, 0.42])
        mask = (traj.t >= inset[0]) & (traj.t <= inset[1])
        for i in range(traj.n):
            sub.plot(traj.t[mask], traj.errors[mask, i, k], lw=0.8)
        if inset_ylim is not None:
            sub.set_ylim(*inset_ylim)
        sub.set_xlim(*inset)
        sub.tick_params(labelsize=6)
        sub.grid(alpha=0.3)
        ax.indicate_inset_zoom(sub, edgecolor="0.4")
    return _save(fig, path)


def plot_paths(traj, path: str | Path, *, split: float | None = None, title: str = "",
               windows: Sequence[tuple[float, float]] | None = None) -> Path:
    """Paths of R0..Rn in the plane, one panel per time window, the formation drawn at each window's end.

    Default windows: the whole run, or with ``split`` the times before and after it.
    """
    plt = _pyplot()
    if windows is None:
        windows = [(0.0, traj.t[-1])] if split is None else [(0.0, split), (split, traj.t[-1])]
    fig, axes = plt.subplots(1, len(windows), figsize=(5.2 * len(windows), 4.8), squeeze=False)
    for ax, (t0, t1) in zip(axes[0], windows):
        mask = (traj.t >= t0) & (traj.t <= t1)
        for i in range(traj.n + 1):
            xy = traj.states[mask, i, :2]
            ax.plot(xy[:, 0], xy[:, 1], lw=0.6 if i else 1.2, ls="--" if i == 0 else "-",
                    label="R0" if i == 0 else f"R{i}")
            ax.plot(*xy[-1], "o", ms=4, color=ax.lines[-1].get_color())
        end = traj.states[mask][-1]
        ax.plot(end[1:, 0], end[1:, 1], "k-", lw=0.8, alpha=0.6)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(f"{title} t in [{t0:g}, {t1:g}] s".strip())
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    return _save(fig, path)


def plot_overview(traj, path: str | Path, *, title: str = "") -> Path:
    """Errors e_x, e_y, e_th and commanded velocities v, w of every robot (the CLI's plot)."""
    plt = _pyplot()
    fig, axes = plt.subplots(5, 1, figsize=(8, 10), sharex=True)
    for ax, (name, (k, label)) in zip(axes[:3], COMPONENTS.items()):
        for i in range(traj.n):
            ax.plot(traj.t, traj.errors[:, i, k], lw=0.8, label=f"R{i + 1}" if traj.n <= 10 else None)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for ax, k, label in ((axes[3], 0, "v [m/s]"), (axes[4], 1, "w [rad/s]")):
        for i in range(traj.n):
            ax.plot(traj.t, traj.velocities[:, i, k], lw=0.8)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    if traj.n <= 10:
        axes[0].legend(ncol=5, fontsize=7)
    axes[0].set_title(title)
    axes[-1].set_xlabel("t [s]")
    return _save(fig, path)


def plot_chain(trajs: Mapping[int, object], path: str | Path, *, title: str = "") -> Path:
    """Peak errors and peak commanded velocities against the position in the chain, per chain length."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for n, traj in trajs.items():
        idx = np.arange(1, traj.n + 1)
        pos = np.max(np.hypot(traj.errors[..., 0], traj.errors[..., 1]), axis=0)
        axes[0].semilogy(idx, np.maximum(pos, 1e-16), lw=1, label=f"n = {n}")
        axes[1].plot(idx, np.max(np.abs(traj.velocities[..., 0]), axis=0), lw=1, label=f"n = {n}")
        axes[2].plot(idx, np.max(np.abs(traj.velocities[..., 1]), axis=0), lw=1, label=f"n = {n}")
    axes[0].set_ylabel(r"peak $\sqrt{e_x^2+e_y^2}$ [m]")
    axes[1].set_ylabel("peak |v| [m/s]")
    axes[2].set_ylabel("peak |w| [rad/s]")
    for ax in axes:
        ax.set_xscale("log")
        ax.set_xlabel("robot index i in the chain")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(title)
    return _save(fig, path)


def plot_pe(trajs: Sequence[tuple[str, object]], path: str | Path, *, title: str = "") -> Path:
    """|e_y| of every robot (log scale) for several references, e.g. w0 = 3 and w0 = 0."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(trajs), figsize=(6 * len(trajs), 3.8), squeeze=False, sharey=True)
    for ax, (label, traj) in zip(axes[0], trajs):
        for i in range(traj.n):
            ax.semilogy(traj.t, np.maximum(np.abs(traj.errors[:, i, 1]), 1e-16), lw=0.8, label=f"R{i + 1}")
        ax.set_title(label)
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("$|e_y|$ [m]")
    axes[0][0].legend(fontsize=7, ncol=5)
    fig.suptitle(title)
    return _save(fig, path)


def plot_mu_curve(curve: Sequence[Mapping[str, Any]], path: str | Path, *, title: str = "PE constant mu(T)") -> Path:
    """The PE constant mu(T) = inf_t int_t^{t+T} w0^2 of (11) against the window T.

    ``curve`` is :func:`formation_verify.certification.reference.mu_curve`'s list of ``{"T", "mu", "exact"}``;
    exact points are drawn filled, validated lower bounds hollow.
    """
    plt = _pyplot()
    path = Path(path)
    fig, ax = plt.subplots(figsize=(5, 3.2))
    Ts = [c["T"] for c in curve]
    ax.plot(Ts, [c["mu"] for c in curve], "-", color="0.6")
    ex = [c for c in curve if c["exact"]]
    lb = [c for c in curve if not c["exact"]]
    ax.plot([c["T"] for c in ex], [c["mu"] for c in ex], "o", label="exact")
    ax.plot([c["T"] for c in lb], [c["mu"] for c in lb], "o", mfc="none", label="validated lower bound")
    ax.set_xlabel("window T [s]")
    ax.set_ylabel("mu(T) = inf_t int w0^2")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_sweep(result: Any, path: str | Path) -> Path:
    """Heatmap of the certified closed-loop rate over a grid of two gains (target contour when set).

    ``result`` is a :class:`formation_verify.certification.sweep.SweepResult` (``xs``, ``ys``, ``rates``,
    ``target``, ``best``, ``xname``, ``yname``, ``model``).
    """
    plt = _pyplot()
    path = Path(path)
    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    mesh = ax.pcolormesh(result.xs, result.ys, result.rates, shading="nearest", cmap="viridis")
    fig.colorbar(mesh, ax=ax, label="certified closed-loop rate [1/s]")
    if result.target > 0 and result.rates.max() >= result.target > result.rates.min():
        ax.contour(result.xs, result.ys, result.rates, levels=[result.target], colors="w")
    bx, by, br = result.best
    ax.plot([bx], [by], "r*", ms=12, label=f"max {br:.3g}")
    ax.set_xlabel(result.xname)
    ax.set_ylabel(result.yname)
    ax.set_title(f"{result.model}: certified rate")
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
