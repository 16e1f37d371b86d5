"""formation_verify.report.plots: Figures out, ``ax=`` in, files only on request (PNG/PDF/SVG by suffix),
formation snapshots, log-scale norms, cell-exact target outline, units and set-up titles."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from matplotlib.figure import Figure

from formation_verify.report import plots
from formation_verify.scenarios import paper
from formation_verify.simulation import simulate

MAGIC = {".png": b"\x89PNG", ".pdf": b"%PDF"}


@pytest.fixture(scope="module")
def traj():
    return simulate(paper("kinematic").with_options(duration=12.0, switches=()))


def test_plots_return_figures_and_write_nothing_without_a_path(traj, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a stray default file name would land here
    figs = [plots.plot_errors(traj, "x"), plots.plot_error_norms(traj), plots.plot_paths(traj),
            plots.plot_overview(traj), plots.plot_pe([("w0 = 3", traj)]), plots.plot_chain({5: traj}),
            plots.plot_mu_curve([{"T": 1.0, "mu": 9.0, "exact": True}, {"T": 2.0, "mu": 17.0, "exact": False}])]
    assert all(isinstance(f, Figure) and f.axes for f in figs)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("suffix", [".png", ".pdf", ".svg"])
def test_the_suffix_picks_the_format(traj, tmp_path, suffix):
    path = tmp_path / f"e{suffix}"
    plots.plot_errors(traj, "y", path)
    head = path.read_bytes()[:200]
    assert head.startswith(MAGIC[suffix]) if suffix in MAGIC else b"<svg" in head


def test_an_unknown_suffix_is_refused_naming_the_path(traj, tmp_path):
    with pytest.raises(ValueError, match=r"e\.jpg.*\.png, \.pdf, \.svg"):
        plots.plot_errors(traj, "y", tmp_path / "e.jpg")
    assert list(tmp_path.iterdir()) == []


def test_plots_draw_into_the_callers_axes(traj):
    fig = Figure()
    ax, ax2 = fig.subplots(1, 2)
    assert plots.plot_errors(traj, "th", ax=ax) is fig and len(ax.lines) >= traj.n
    assert plots.plot_error_norms(traj, ax=ax2) is fig and ax2.get_yscale() == "log"
    assert len(fig.axes) == 2
    with pytest.raises(ValueError, match="2 Axes"):
        plots.plot_paths(traj, ax=ax, windows=[(0, 5), (5, 10)])
    with pytest.raises(ValueError, match="component"):
        plots.plot_errors(traj, "z")


def test_paths_draw_the_formation_links_at_the_snapshot_times(traj):
    fig = plots.plot_paths(traj, windows=[(0.0, 10.0)], snapshots=[0.0, 5.0, 10.0, 50.0])
    ax = fig.axes[0]
    links = [ln for ln in ax.lines if ln.get_color() == "k" and ln.get_linestyle() == "-" and len(ln.get_xdata()) == 2]
    assert len(links) == traj.n * 3  # 50 s is outside the window
    leaders = traj.scenario.spec.formation.leaders
    j = int(np.argmin(np.abs(traj.t - 5.0)))
    for i, lead in enumerate(leaders, start=1):  # the links at t = 5: leader -> follower positions
        xy = ((traj.states[j, lead, 0], traj.states[j, i, 0]), (traj.states[j, lead, 1], traj.states[j, i, 1]))
        assert any(np.allclose(ln.get_xdata(), xy[0]) and np.allclose(ln.get_ydata(), xy[1]) for ln in links)
    texts = [t.get_text() for t in ax.texts]
    assert texts == ["t = 0 s", "t = 5 s", "t = 10 s"]


def test_paths_tail_draws_only_the_last_seconds(traj):
    fig = plots.plot_paths(traj, windows=[(0.0, 12.0)], tail=2.0, snapshots=[])
    r0 = next(ln for ln in fig.axes[0].lines if ln.get_label() == "R0 (reference)")
    assert len(r0.get_xdata()) == int(round(2.0 / traj.scenario.output_step)) + 1


def test_default_paths_show_the_transient_of_each_phase():
    tr = simulate(paper("kinematic").with_options(duration=80.0))
    fig = plots.plot_paths(tr)
    assert [a.get_title() for a in fig.axes] == ["t in [0, 10] s", "t in [70, 80] s"]


def test_axes_carry_units_and_the_title_names_the_set_up(traj):
    fig = plots.plot_overview(traj)
    labels = [a.get_ylabel() for a in fig.axes] + [a.get_xlabel() for a in fig.axes if a.get_xlabel()]
    assert labels and all("[" in s and "]" in s for s in labels)
    title = fig._suptitle.get_text()
    for part in ("kinematic model", "5 robots", "v0 = 15 m/s", "w0 = 3 rad/s", traj.scenario.name):
        assert part in title
    assert fig.axes[0].get_yscale() == "log"


def _sweep(rates, target):
    rates = np.asarray(rates, float)
    ys, xs = np.arange(rates.shape[0], dtype=float), np.arange(rates.shape[1], dtype=float)
    iy, ix = np.unravel_index(int(np.argmax(rates)), rates.shape)
    return SimpleNamespace(xs=xs, ys=ys, rates=rates, target=target, best=(xs[ix], ys[iy], rates[iy, ix]),
                           xname="c1", yname="c2", model="kinematic")


def _outline(fig):
    return [ln for ln in fig.axes[0].lines if ln.get_color() == "w" and len(ln.get_xdata()) == 2]


def test_sweep_outline_follows_cell_edges_of_exactly_the_cells_at_target():
    one = plots.plot_sweep(_sweep([[0, 0, 0], [0, 2, 0], [0, 0, 0]], 1.0))
    edges = _outline(one)
    assert len(edges) == 4
    xs = sorted({x for ln in edges for x in ln.get_xdata()})
    ys = sorted({y for ln in edges for y in ln.get_ydata()})
    assert xs == [0.5, 1.5] and ys == [0.5, 1.5]  # the cell of grid point (1, 1), not an interpolated curve
    two = plots.plot_sweep(_sweep([[0, 0, 0], [0, 2, 2], [0, 0, 0]], 1.0))
    assert len(_outline(two)) == 6  # the shared edge of two certified neighbours is not drawn
    assert any("rate >= 1" in t.get_text() for t in two.axes[0].texts)
    none = plots.plot_sweep(_sweep([[0, 0], [0, 0.5]], 1.0))
    assert _outline(none) == [] and "0 of 4 grid points" in " ".join(
        t.get_text() for t in none.axes[0].get_legend().get_texts())
    assert "1/s" in one.axes[-1].get_ylabel()  # the colorbar's unit
