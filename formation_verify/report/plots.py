"""Every plot of the toolkit: computed results in, a matplotlib Figure out.

Nothing here computes: trajectories come from :mod:`formation_verify.simulation`, the
mu(T) curve from :func:`formation_verify.certification.reference.mu_curve`, the gain grid
from :func:`formation_verify.certification.sweep.sweep`.

Conventions (every function):

- ``ax=`` draws into the caller's Axes (a sequence of Axes for a multi-panel plot);
  without it the function makes its own :class:`matplotlib.figure.Figure`, **without
  pyplot**, so no global backend is selected or changed: in a notebook, inline figures
  keep working and the returned Figure displays itself.
- The Figure is returned; it is written only when ``path`` is given, in the format of
  the path's suffix (``.png``, ``.pdf``, ``.svg``; see :func:`save`).
- Axes carry units, legends name what is drawn, titles name the set-up (:func:`setup_title`).

Plots: simulated trajectories (:class:`~formation_verify.simulation.Trajectory`):
:func:`plot_errors`, :func:`plot_error_norms`, :func:`plot_paths`, :func:`plot_overview`,
:func:`plot_chain`, :func:`plot_pe`; the PE constant mu(T) of (11): :func:`plot_mu_curve`;
a certified-rate sweep over two gains: :func:`plot_sweep`; the certified separation and tubes
against simulated trajectories: :func:`plot_separation`.
"""
from __future__ import annotations

from fractions import Fraction
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

__all__ = ["COMPONENTS", "FORMATS", "save", "setup_title", "plot_errors", "plot_error_norms", "plot_paths",
           "plot_overview", "plot_chain", "plot_pe", "plot_mu_curve", "plot_sweep"]

#: Error components of :attr:`Trajectory.errors`, with axis labels.
COMPONENTS = {"x": (0, "$e_x$ [m]"), "y": (1, "$e_y$ [m]"), "th": (2, r"$e_\theta$ [rad]")}
#: File suffix -> matplotlib format of :func:`save`.
FORMATS = {".png": "png", ".pdf": "pdf", ".svg": "svg"}
#: Resolution of raster output [dots per inch].
DPI = 150
#: Length of the default transient / tail windows of the trajectory plots [s].
WINDOW = 10.0
#: Floor of log-scale error plots (an error of exactly 0 has no logarithm).
LOG_FLOOR = 1e-16


# --------------------------------------------------------------------------- helpers
def save(fig: Figure, path: str | Path) -> Path:
    """Write ``fig`` to ``path`` in the format its suffix names (.png, .pdf or .svg).

    Raises
    ------
    ValueError
        Another suffix (the message names the path and the accepted suffixes).
    """
    path = Path(path)
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise ValueError(f"{path}: unknown figure format {path.suffix or '(no suffix)'!r}; "
                         f"use one of {', '.join(FORMATS)}")
    # savefig on a pyplot-free Figure picks the canvas for the format, leaving the backend alone
    fig.savefig(path, format=fmt, dpi=DPI, bbox_inches="tight")
    return path


def _done(fig: Figure, path: str | Path | None) -> Figure:
    if path is not None:
        save(fig, path)
    return fig


def _axes(ax: Axes | Sequence[Axes] | None, count: int, figsize: tuple[float, float], *,
          ncols: int | None = None, **kw: Any) -> tuple[Figure, list[Axes]]:
    """``count`` Axes: the caller's (``ax``), or a new pyplot-free Figure's."""
    if ax is None:
        fig = Figure(figsize=figsize, layout="constrained")
        cols = count if ncols is None else ncols
        grid = fig.subplots((count + cols - 1) // cols, cols, squeeze=False, **kw)
        return fig, list(grid.ravel()[:count])
    axes = [ax] if isinstance(ax, Axes) else list(ax)
    if len(axes) != count or not all(isinstance(a, Axes) for a in axes):
        raise ValueError(f"ax: this plot draws {count} panel(s); pass {'an Axes' if count == 1 else f'{count} Axes'}, "
                         f"got {len(axes)}")
    return axes[0].figure, axes


def setup_title(traj: Any) -> str:
    """Name the set-up of a trajectory: scenario, model, robots, reference, disturbance."""
    sc = traj.scenario
    ref = sc.spec.reference
    text = f"{sc.name}: {sc.model} model, {sc.n} robots, v0 = {ref.v0} m/s, w0 = {ref.w0} rad/s"
    if sc.disturbances:
        text += ", disturbed"
    return text


def _labels(n: int) -> list[str | None]:
    return [f"R{i + 1}" if n <= 10 else None for i in range(n)]


def _legend(ax: Axes, n: int, **kw: Any) -> None:
    if n <= 10:
        ax.legend(ncol=min(n, 5), fontsize=7, **kw)


def _mark_switches(ax: Axes, traj: Any) -> None:
    for k, s in enumerate(traj.scenario.switches):
        ax.axvline(s.time, color="0.5", ls=":", lw=0.8, label="offset switch" if k == 0 else None)


def _window_mask(t: np.ndarray, window: tuple[float, float]) -> np.ndarray:
    return (t >= window[0] - 1e-9) & (t <= window[1] + 1e-9)


# --------------------------------------------------------------------------- trajectories
def plot_errors(traj: Any, component: str, path: str | Path | None = None, *, ax: Axes | None = None,
                title: str | None = None, inset: tuple[float, float] | None = None,
                inset_ylim: tuple[float, float] | None = None, window: tuple[float, float] | None = None) -> Figure:
    """One error component of every robot against time, with an optional zoom inset.

    Parameters
    ----------
    component : {"x", "y", "th"}
    window : (t0, t1), optional
        Time range of the axes (default: the whole run).
    inset : (t0, t1), optional
        Time window of the zoom inset (y range: the data in the window, or ``inset_ylim``).
    """
    if component not in COMPONENTS:
        raise ValueError(f"component: expected one of {', '.join(COMPONENTS)}, got {component!r}")
    k, label = COMPONENTS[component]
    fig, (ax,) = _axes(ax, 1, (7.5, 3.6))
    for i, name in enumerate(_labels(traj.n)):
        ax.plot(traj.t, traj.errors[:, i, k], lw=0.9, label=name)
    _mark_switches(ax, traj)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(label)
    ax.set_title(setup_title(traj) if title is None else title, fontsize=9)
    if window is not None:
        ax.set_xlim(*window)
    ax.grid(alpha=0.3)
    _legend(ax, traj.n, loc="upper right")
    if inset is not None:
        sub = ax.inset_axes([0.42, 0.12, 0.33, 0.42])
        mask = _window_mask(traj.t, inset)
        for i in range(traj.n):
            sub.plot(traj.t[mask], traj.errors[mask, i, k], lw=0.8)
        if inset_ylim is not None:
            sub.set_ylim(*inset_ylim)
        sub.set_xlim(*inset)
        sub.tick_params(labelsize=6)
        sub.set_xlabel("t [s]", fontsize=6, labelpad=1)
        sub.grid(alpha=0.3)
        ax.indicate_inset_zoom(sub, edgecolor="0.4")
    return _done(fig, path)


def plot_error_norms(traj: Any, path: str | Path | None = None, *, ax: Axes | None = None,
                     title: str | None = None) -> Figure:
    """|e_i(t)| = sqrt(e_x^2 + e_y^2 + e_th^2) of every robot on a log scale (m and rad mixed).

    Exponential convergence shows as a straight line; the formation tolerance of the
    scenario is drawn for reference.
    """
    fig, (ax,) = _axes(ax, 1, (7.5, 3.6))
    norms = np.sqrt(np.sum(traj.errors ** 2, axis=-1))
    for i, name in enumerate(_labels(traj.n)):
        ax.semilogy(traj.t, np.maximum(norms[:, i], LOG_FLOOR), lw=0.9, label=name)
    ax.axhline(traj.scenario.formation_tolerance, color="k", ls="--", lw=0.7,
               label=f"formation tolerance {traj.scenario.formation_tolerance:g}")
    _mark_switches(ax, traj)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$|e_i|$ [m, rad]")
    ax.set_title(setup_title(traj) if title is None else title, fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(ncol=4, fontsize=7, loc="upper right")
    return _done(fig, path)


def _default_windows(traj: Any, split: float | None) -> list[tuple[float, float]]:
    """One panel per phase of the schedule: its first :data:`WINDOW` seconds (the transient)."""
    end = float(traj.t[-1])
    starts = [0.0] + ([float(split)] if split is not None else [s.time for s in traj.scenario.switches])
    starts = [s for s in starts if s < end]
    ends = starts[1:] + [end]
    return [(s, min(e, s + WINDOW)) for s, e in zip(starts, ends)]


def plot_paths(traj: Any, path: str | Path | None = None, *, ax: Axes | Sequence[Axes] | None = None,
               split: float | None = None, windows: Sequence[tuple[float, float]] | None = None,
               snapshots: Sequence[float] | None = None, tail: float | None = None,
               title: str | None = None) -> Figure:
    """Paths of R0..Rn in the plane, one panel per time window, with formation snapshots.

    Parameters
    ----------
    windows : sequence of (t0, t1), optional
        One panel each. Default: the first :data:`WINDOW` s of each phase of the schedule
        (phases split at ``split``, else at the scenario's switches), where the formation forms.
    snapshots : sequence of float, optional
        Times [s] at which the formation is drawn: each robot's pose (a marker pointing
        along its heading) and the links of the formation tree (leader - follower, R0
        included). Each panel draws the snapshots inside its window. Default: four
        times evenly spaced over each window, both ends included.
    tail : float, optional
        Draw each path only over the last ``tail`` seconds of its window (a long run of a
        turning reference otherwise draws a tangle of circles); snapshots are kept.
    """
    windows = list(windows) if windows is not None else _default_windows(traj, split)
    own = ax is None
    fig, axes = _axes(ax, len(windows), (5.4 * len(windows), 5.6))
    leaders = traj.scenario.spec.formation.leaders
    colors = ["k"] + [f"C{i % 10}" for i in range(traj.n)]
    for ax_, (t0, t1) in zip(axes, windows):
        lo = t0 if tail is None else max(t0, t1 - tail)
        mask = _window_mask(traj.t, (lo, t1))
        for i in range(traj.n + 1):
            xy = traj.states[mask, i, :2]
            ax_.plot(xy[:, 0], xy[:, 1], lw=0.9 if i == 0 else 0.6, ls="--" if i == 0 else "-",
                     color=colors[i], alpha=0.7 if i == 0 else 0.45, zorder=3 if i == 0 else 2,
                     label="R0 (reference)" if i == 0 else (f"R{i}" if traj.n <= 10 else None))
        times = ([float(s) for s in snapshots if t0 - 1e-9 <= s <= t1 + 1e-9] if snapshots is not None
                 else list(np.linspace(t0, t1, 4)))
        for k, ts in enumerate(times):
            j = int(np.argmin(np.abs(traj.t - ts)))
            pose = traj.states[j, :, :3]
            for i, lead in enumerate(leaders, start=1):
                ax_.plot([pose[lead, 0], pose[i, 0]], [pose[lead, 1], pose[i, 1]], "k-", lw=1.3, zorder=4,
                         label="formation links (leader - follower)" if k == 0 and i == 1 else None)
            for i in range(traj.n + 1):
                ax_.plot(pose[i, 0], pose[i, 1], marker=(3, 0, np.degrees(pose[i, 2]) - 90), ms=9 if i else 11,
                         color=colors[i], mec="k", mew=0.5, ls="none", zorder=5,
                         label="poses at the snapshot times (pointing along the heading)" if k == 0 and i == 0 else None)
            ax_.annotate(f"t = {traj.t[j]:.3g} s", (pose[0, 0], pose[0, 1]), textcoords="offset points",
                         xytext=(7, 7), fontsize=7, zorder=6,
                         bbox={"boxstyle": "round,pad=0.15", "fc": "w", "ec": "none", "alpha": 0.8})
        ax_.set_aspect("equal", adjustable="datalim")
        ax_.set_xlabel("x [m]")
        ax_.set_ylabel("y [m]")
        span = f"t in [{lo:g}, {t1:g}] s"
        ax_.set_title(span, fontsize=9)
        ax_.grid(alpha=0.3)
    if own:
        fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncol=4, fontsize=7)
    else:
        axes[0].legend(fontsize=7, loc="best")
    fig.suptitle(f"paths and formation snapshots - {setup_title(traj)}" if title is None else title, fontsize=10)
    return _done(fig, path)


def plot_overview(traj: Any, path: str | Path | None = None, *, ax: Sequence[Axes] | None = None,
                  title: str | None = None, window: float = WINDOW) -> Figure:
    """The CLI's error plot: log-scale error norms over the run, a transient and a tail window, velocities.

    Panels (``ax``: 9 Axes in this order): |e_i| on a log scale, whole run; e_x, e_y, e_th
    over the first ``window`` seconds (transient, left) and the last ``window`` seconds
    (tail, right: the steady state); v and w over the whole run.
    """
    if ax is None:
        fig = Figure(figsize=(10, 11.5), layout="constrained")
        grid = fig.add_gridspec(6, 2)
        axes = [fig.add_subplot(grid[0, :])]
        for r in range(3):
            axes += [fig.add_subplot(grid[r + 1, 0]), fig.add_subplot(grid[r + 1, 1])]
        axes += [fig.add_subplot(grid[4, :]), fig.add_subplot(grid[5, :])]
    else:
        fig, axes = _axes(ax, 9, (1, 1))
    plot_error_norms(traj, ax=axes[0], title="error norms, whole run (log scale)")
    end = float(traj.t[-1])
    head, tail = (0.0, min(end, window)), (max(0.0, end - window), end)
    for r, (name, (k, label)) in enumerate(COMPONENTS.items()):
        for side, (w, what) in enumerate(((head, "transient"), (tail, "tail"))):
            a = axes[1 + 2 * r + side]
            m = _window_mask(traj.t, w)
            for i, lab in enumerate(_labels(traj.n)):
                a.plot(traj.t[m], traj.errors[m, i, k], lw=0.8, label=lab)
            a.set_xlim(*w)
            a.set_ylabel(label)
            a.grid(alpha=0.3)
            if r == 0:
                a.set_title(f"{what}: t in [{w[0]:g}, {w[1]:g}] s", fontsize=9)
            if r == 2:
                a.set_xlabel("t [s]")
    for a, k, label in ((axes[7], 0, "v [m/s]"), (axes[8], 1, "w [rad/s]")):
        for i in range(traj.n):
            a.plot(traj.t, traj.velocities[:, i, k], lw=0.8)
        _mark_switches(a, traj)
        a.set_ylabel(label)
        a.grid(alpha=0.3)
    axes[7].set_title("velocities of R1..Rn, whole run", fontsize=9)
    axes[8].set_xlabel("t [s]")
    fig.suptitle(setup_title(traj) if title is None else title, fontsize=10)
    return _done(fig, path)


def plot_chain(trajs: Mapping[int, Any], path: str | Path | None = None, *, ax: Sequence[Axes] | None = None,
               title: str = "") -> Figure:
    """Peak errors and peak commanded velocities against the position in the chain, per chain length."""
    fig, axes = _axes(ax, 3, (13, 3.8))
    for n, traj in trajs.items():
        idx = np.arange(1, traj.n + 1)
        pos = np.max(np.hypot(traj.errors[..., 0], traj.errors[..., 1]), axis=0)
        axes[0].semilogy(idx, np.maximum(pos, LOG_FLOOR), lw=1, label=f"n = {n}")
        axes[1].plot(idx, np.max(np.abs(traj.velocities[..., 0]), axis=0), lw=1, label=f"n = {n}")
        axes[2].plot(idx, np.max(np.abs(traj.velocities[..., 1]), axis=0), lw=1, label=f"n = {n}")
    axes[0].set_ylabel(r"peak $\sqrt{e_x^2+e_y^2}$ [m]")
    axes[1].set_ylabel("peak |v| [m/s]")
    axes[2].set_ylabel("peak |w| [rad/s]")
    for a in axes:
        a.set_xscale("log")
        a.set_xlabel("robot index i in the chain")
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    return _done(fig, path)


def plot_pe(trajs: Sequence[tuple[str, Any]], path: str | Path | None = None, *,
            ax: Sequence[Axes] | None = None, title: str = "") -> Figure:
    """|e_y| of every robot (log scale) for several references, e.g. w0 = 3 and w0 = 0."""
    fig, axes = _axes(ax, len(trajs), (6 * len(trajs), 3.8), sharey=True)
    for a, (label, traj) in zip(axes, trajs):
        for i, name in enumerate(_labels(traj.n)):
            a.semilogy(traj.t, np.maximum(np.abs(traj.errors[:, i, 1]), LOG_FLOOR), lw=0.8, label=name)
        a.set_title(label, fontsize=9)
        a.set_xlabel("t [s]")
        a.grid(alpha=0.3)
    axes[0].set_ylabel("$|e_y|$ [m]")
    axes[0].legend(fontsize=7, ncol=5)
    fig.suptitle(title, fontsize=10)
    return _done(fig, path)


# --------------------------------------------------------------------------- certificates
def plot_mu_curve(curve: Sequence[Mapping[str, Any]], path: str | Path | None = None, *, ax: Axes | None = None,
                  title: str = "PE constant mu(T) of (11)") -> Figure:
    """The PE constant mu(T) = inf_t int_t^{t+T} w0^2 of (11) against the window T.

    ``curve`` is :func:`formation_verify.certification.reference.mu_curve`'s list of ``{"T", "mu", "exact"}``;
    exact points are drawn filled, validated lower bounds hollow.
    """
    fig, (ax,) = _axes(ax, 1, (5.5, 3.4))
    Ts = [c["T"] for c in curve]
    ax.plot(Ts, [c["mu"] for c in curve], "-", color="0.6")
    ex = [c for c in curve if c["exact"]]
    lb = [c for c in curve if not c["exact"]]
    ax.plot([c["T"] for c in ex], [c["mu"] for c in ex], "o", label="exact")
    ax.plot([c["T"] for c in lb], [c["mu"] for c in lb], "o", mfc="none", label="validated lower bound")
    ax.set_xlabel("window T [s]")
    ax.set_ylabel(r"$\mu(T) = \inf_t \int_t^{t+T} w_0^2$ [rad$^2$/s]")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _done(fig, path)


def _cell_edges(centres: np.ndarray) -> np.ndarray:
    c = np.asarray(centres, float)
    if c.size == 1:
        return np.array([c[0] - 0.5, c[0] + 0.5])
    mid = (c[1:] + c[:-1]) / 2
    return np.concatenate([[c[0] - (mid[0] - c[0])], mid, [c[-1] + (c[-1] - mid[-1])]])


def plot_sweep(result: Any, path: str | Path | None = None, *, ax: Axes | None = None,
               title: str | None = None) -> Figure:
    """Heatmap of the certified closed-loop rate over a grid of two gains, the target region outlined.

    ``result`` is a :class:`formation_verify.certification.sweep.SweepResult` (``xs``, ``ys``, ``rates``,
    ``target``, ``best``, ``xname``, ``yname``, ``model``). Each grid point is one cell (no
    interpolation between grid points): the outline of the target region follows cell
    edges, so it encloses exactly the certified grid points at or above the target.
    """
    fig, (ax,) = _axes(ax, 1, (6.2, 4.6))
    mesh = ax.pcolormesh(result.xs, result.ys, result.rates, shading="nearest", cmap="viridis")
    fig.colorbar(mesh, ax=ax, label="certified closed-loop rate [1/s]")
    xe, ye = _cell_edges(result.xs), _cell_edges(result.ys)
    if result.target > 0:
        ok = np.asarray(result.rates) >= result.target
        segs = []
        ny, nx = ok.shape
        pad = np.zeros((ny + 2, nx + 2), bool)
        pad[1:-1, 1:-1] = ok
        for iy in range(ny + 1):      # horizontal edges between rows iy-1 and iy
            for ix in range(nx):
                if pad[iy, ix + 1] != pad[iy + 1, ix + 1]:
                    segs.append(((xe[ix], ye[iy]), (xe[ix + 1], ye[iy])))
        for ix in range(nx + 1):      # vertical edges between columns ix-1 and ix
            for iy in range(ny):
                if pad[iy + 1, ix] != pad[iy + 1, ix + 1]:
                    segs.append(((xe[ix], ye[iy]), (xe[ix], ye[iy + 1])))
        label = f"rate >= target {result.target:g} 1/s ({int(ok.sum())} of {ok.size} grid points)"
        for k, (a, b) in enumerate(segs):
            ax.plot([a[0], b[0]], [a[1], b[1]], color="w", lw=1.8, label=label if k == 0 else None)
        if segs:  # label the outline on its top edge
            (xa, ya), (xb, _) = max(segs, key=lambda sg: (sg[0][1] == sg[1][1], sg[0][1]))
            ax.annotate(f"rate >= {result.target:g} 1/s", ((xa + xb) / 2, ya), textcoords="offset points",
                        xytext=(0, 3), ha="center", va="bottom", fontsize=7, color="w")
        else:
            ax.plot([], [], color="w", lw=1.8, label=label)
    bx, by, br = result.best
    ax.plot([bx], [by], "r*", ms=12, ls="none", label=f"best: {br:.4g} 1/s at {result.xname} = {bx:.3g}, "
                                                       f"{result.yname} = {by:.3g}")
    ax.set_xlabel(result.x.label if hasattr(result, "x") else f"gain {result.xname}")
    ax.set_ylabel(result.y.label if hasattr(result, "y") else f"gain {result.yname}")
    ax.set_title(f"certified closed-loop rate, {result.model} model" if title is None else title, fontsize=9)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.15), fontsize=7, framealpha=0.9)
    return _done(fig, path)


def plot_regions(regions: Any, path: str | Path | None = None, *, sweep: Any = None, curve: Any = None,
                 ax: Axes | None = None, title: str | None = None) -> Figure:
    """Certified gain boxes of a regions file drawn over the sweep's heatmap (two gains) or rate curve (one).

    ``regions`` is a :class:`formation_verify.certification.regions.RegionSet`.  Two gains: ``sweep``
    (a ``SweepResult`` over the same two gains) is drawn by :func:`plot_sweep` and every box is a
    white rectangle.  One gain: ``curve = (gains, certified point rates)`` is drawn as a line and every
    box as a shaded span with its certified rate as a horizontal bar.
    """
    names = list(regions.domain)
    target = float(Fraction(regions.target_rate))
    boxes = [{k: (float(Fraction(lo)), float(Fraction(hi))) for k, (lo, hi) in b.gains.items()} for b in regions.boxes]
    rates = [float(Fraction(b.rate)) for b in regions.boxes]
    cover = float(Fraction(regions.covered))
    if len(names) == 2 and sweep is not None:
        fig = plot_sweep(sweep, None, ax=ax, title=title)
        ax = fig.axes[0]
        xn, yn = sweep.xname, sweep.yname
        for k, b in enumerate(boxes):
            (x0, x1), (y0, y1) = b[xn], b[yn]
            ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="w", lw=0.9, ls="--",
                                   label=f"{len(boxes)} certified boxes (rate >= {target:g}), {100 * cover:.1f} % "
                                         "of the domain" if k == 0 else None))
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.15), fontsize=7, framealpha=0.9)
        return _done(fig, path)
    fig, (ax,) = _axes(ax, 1, (6.2, 4.0))
    (name,) = names[:1]
    if curve is not None:
        xs, ys = curve
        ax.plot(xs, ys, "k.-", lw=1, ms=4, label="certified rate at grid points")
    for k, (b, r) in enumerate(zip(boxes, rates)):
        lo, hi = b[name]
        ax.axvspan(lo, hi, color="tab:green", alpha=0.25, lw=0,
                   label=f"{len(boxes)} certified boxes, {100 * cover:.1f} % of the domain" if k == 0 else None)
        ax.plot([lo, hi], [r, r], color="tab:green", lw=2.5, label="box rate (every gain of the box)" if k == 0 else None)
    ax.axhline(target, color="tab:red", ls=":", lw=1, label=f"target {target:g} 1/s")
    ax.set_xlabel(f"gain {name}")
    ax.set_ylabel("certified closed-loop rate [1/s]")
    ax.set_title(f"region certificates, {regions.model} model" if title is None else title, fontsize=9)
    ax.legend(loc="best", fontsize=7, framealpha=0.9)
    return _done(fig, path)


__all__ += ["plot_regions"]
def plot_separation(separation: Mapping[str, Any], tubes: Sequence[float], trajs: Sequence[Any],
                    path: str | Path | None = None, *, ax: Sequence[Axes] | None = None,
                    title: str = "certified separation and tubes") -> Figure:
    """Certified tubes and separation (certification/separation.py) against simulated trajectories.

    Left: every robot's position error ``|p_k(t)| = |(e_kx, e_ky)|`` of the simulations ``trajs``
    against its certified tube ``M_k`` (``tubes``, first phase; None: no useful transient bound, not drawn).  Right: the smallest distance
    between any two robots against the certified lower bound of each phase (drawn only where
    positive: a non-positive bound certifies nothing).
    """
    fig, (a1, a2) = _axes(ax, 2, (10.0, 3.6))
    phases = list(separation["phases"])
    starts = [float(Fraction(p["start"])) for p in phases]
    for r, traj in enumerate(trajs):
        t = traj.t
        err = np.linalg.norm(traj.errors[:, :, :2], axis=2)
        for k in range(err.shape[1]):
            a1.semilogy(t, np.maximum(err[:, k], 1e-12), lw=0.8, color=f"C{k}",
                        label=f"|p_{k + 1}(t)| simulated" if r == 0 else None)
        pos = traj.states[:, 1:, :2]
        n = pos.shape[1]
        dmin = np.min([np.linalg.norm(pos[:, i] - pos[:, j], axis=1) for i in range(n) for j in range(i + 1, n)], axis=0)
        a2.plot(t, dmin, lw=0.8, color="0.3", label="min pair distance, simulated" if r == 0 else None)
    t_end = max(float(tr.t[-1]) for tr in trajs) if trajs else (starts[-1] + 10.0)
    for k, m in enumerate(tubes):
        if m is not None and np.isfinite(m):  # no useful transient bound: no tube is drawn
            a1.axhline(m, color=f"C{k}", ls="--", lw=1, label=f"tube M_{k + 1} = {m:.3g} m (certified)")
    for p, (ph, s0) in enumerate(zip(phases, starts)):
        s1 = starts[p + 1] if p + 1 < len(starts) else t_end
        d = ph["min_distance"]
        if d > 0:
            a2.hlines(d, s0, s1, colors="C3", lw=2, label=f"certified >= {d:.3g} m (phase {p + 1})")
        else:
            a2.axvspan(s0, s1, color="C3", alpha=0.08, label=f"phase {p + 1}: no separation certified")
    a1.set_xlabel("t [s]")
    a1.set_ylabel("position error [m]")
    a1.grid(alpha=0.3)
    a1.legend(fontsize=6)
    a2.set_xlabel("t [s]")
    a2.set_ylabel("distance [m]")
    a2.set_ylim(bottom=0)
    a2.grid(alpha=0.3)
    a2.legend(fontsize=7)
    a1.set_title(title, fontsize=9)
    a2.set_title(f"collision-free radius {float(Fraction(separation['collision_free_radius'])):.3g}, "
                 f"first phase alone {float(Fraction(separation['first_phase_radius'])):.3g}", fontsize=9)
    return _done(fig, path)
