"""Reproduction of the paper's Section 4: Figures 3-13, the PE and chain figures, and a comparison.

:func:`reproduce` simulates the four runs of Section 4 (kinematic / dynamic, with and
without the disturbance), writes the figures as PNGs (Figures from :mod:`formation_verify.report.plots`) and compares every outcome the
paper reports with numbers computed from the simulation (:func:`compare`).  Nothing
is tuned to match the paper: the settings are the documented defaults of
:mod:`formation_verify.scenarios`.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from formation_verify.defaults import FIXED_STEP
from formation_verify.models import DYNAMIC, KINEMATIC
from formation_verify.report import plots
from formation_verify.scenarios import Scenario, chain, paper
from formation_verify.simulation import Trajectory, simulate, summarize
from formation_verify.spec import Reference, Spec

__all__ = ["Outcome", "PAPER_MODELS", "PAPER_STEADY_STATE", "paper_run_scenario", "paper_runs", "compare", "reproduce",
           "format_outcomes"]

#: The models simulated in Section 4, in the paper's order (Figs 3-8, then 9-13).
PAPER_MODELS = (KINEMATIC.name, DYNAMIC.name)
#: The model of the PE-necessity and chain figures (not in the paper).
_DEMO_MODEL = KINEMATIC.name
#: Steady-state position error under the disturbance reported by the paper [m] (Figs 7-8, 12-13).
PAPER_STEADY_STATE = {KINEMATIC.name: 0.01, DYNAMIC.name: 0.02}


@dataclass(frozen=True)
class Outcome:
    """One reported outcome of Section 4 held against the simulation."""

    claim: str
    paper: str
    simulation: str
    agrees: bool
    note: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {"claim": self.claim, "paper": self.paper, "simulation": self.simulation, "agrees": self.agrees,
                "note": self.note}


def paper_run_scenario(model: str, disturbance: bool = False) -> Scenario:
    """The scenario of one run of Section 4 as :func:`compare` needs it.

    The disturbed run is :func:`~formation_verify.scenarios.paper`'s (fixed DOP853 step 0.01 s); the
    undisturbed one is the same fixed-step method at 0.05 s, not the adaptive default: :func:`compare`
    checks "R1's response does not change" and "the headings are unaffected" as differences of the two
    runs below 1e-9, which must then be the disturbance's, not two integrators' (the adaptive run at
    rtol 1e-8 differs from the fixed-step one by about 1e-7).
    """
    sc = paper(model, disturbance=disturbance)
    return sc if disturbance else sc.with_options(method="dop853", step=FIXED_STEP)


def paper_runs(progress: bool | None = False) -> dict[str, Trajectory]:
    """The four runs of Section 4: ``kinematic``, ``kinematic+d``, ``dynamic``, ``dynamic+d``."""
    out = {}
    for model in PAPER_MODELS:
        for disturbance in (False, True):
            out[model + ("+d" if disturbance else "")] = simulate(paper_run_scenario(model, disturbance),
                                                                 estimate_error=True, progress=progress)
    return out


def _steady_position(traj: Trajectory) -> float:
    s = summarize(traj)
    return max(max(r["steady_state_error"][k]["x"], r["steady_state_error"][k]["y"])
               for r in s["robots"] for k in range(len(s["phases"])))


def _pe_scenario(w0: str, duration: float) -> Scenario:
    base = paper(_DEMO_MODEL)
    spec = base.spec
    spec = Spec(spec.model, spec.robots, Reference("15", w0), spec.gains, spec.formation, source=f"w0={w0}")
    return base.with_options(spec=spec, switches=(), duration=duration, name=f"pe-w0={w0}")


def compare(runs: dict[str, Trajectory], pe: dict[str, Trajectory] | None = None,
            sensitivity: dict[str, float] | None = None) -> list[Outcome]:
    """Each outcome the paper reports, against the simulated ``runs`` (see :func:`paper_runs`)."""
    out = []
    for model in PAPER_MODELS:
        s = summarize(runs[model])
        tol = runs[model].scenario.formation_tolerance
        t_tri, t_line = (p["formation_time"] for p in s["phases"])
        fmt = lambda v: "not reached" if v is None else f"{v:.2f} s"  # noqa: E731
        out.append(Outcome(f"{model}: the triangle forms in under 10 s", "< 10 s",
                           f"{fmt(t_tri)} (all errors <= {tol:g} m/rad from then on)",
                           t_tri is not None and t_tri < 10))
        out.append(Outcome(f"{model}: the line forms within 10 s of the switch at 70 s", "< 10 s",
                           f"{fmt(t_line)} after the switch", t_line is not None and t_line < 10))
    for model in PAPER_MODELS:
        d, clean = runs[model + "+d"], runs[model]
        ss = _steady_position(d)
        paper_v = PAPER_STEADY_STATE[model]
        sc = d.scenario
        dist = sc.disturbances[0]
        note = (f"our disturbance: N(0, {dist.std:.3g}^2) clipped to +-{dist.bound:g}, held {sc.disturbance_sample_time:g} s "
                f"(the paper gives neither the variance nor the sample time; the steady-state error scales "
                f"roughly with std * sqrt(sample time))")
        if sensitivity and model in sensitivity:
            note += f"; with a 0.001 s sample time the same run gives {sensitivity[model]:.4f} m"
        out.append(Outcome(f"{model}: steady-state position errors under the disturbance",
                           f"about +-{paper_v:g} m", f"max |e_x|, |e_y| over the last 10 s of each phase: "
                           f"{ss:.4f} m", ss <= 1.5 * paper_v, note))
        dth = float(np.max(np.abs(d.errors[..., 2] - clean.errors[..., 2])))
        out.append(Outcome(f"{model}: the heading errors are unaffected by the disturbance", "unaffected",
                           f"max |e_th(disturbed) - e_th(undisturbed)| = {dth:.1e} rad", dth <= 1e-9,
                           "th_i' = w_i does not involve v_i, and w_i depends on headings only (15b)/(26b)"))
        d1 = float(np.max(np.abs(d.errors[:, 0] - clean.errors[:, 0])))
        out.append(Outcome(f"{model}: R1's response does not change", "unchanged",
                           f"max |e_1(disturbed) - e_1(undisturbed)| = {d1:.1e}", d1 <= 1e-9,
                           "R1 only sees R0; information flows down the tree only"))
        bound = float(np.max(np.abs(d.disturbance)))
        out.append(Outcome(f"{model}: the disturbance takes values in [-0.5, 0.5]", "|delta_v| <= 0.5",
                           f"max |delta_v| = {bound:.3f}", bound <= 0.5 + 1e-12))
    if pe is not None:
        good, bad = pe["3"], pe["0"]
        fy_good = float(np.max(np.abs(good.errors[-1, :, 1])))
        fy_bad = float(np.max(np.abs(bad.errors[-1, :, 1])))
        fx_bad = float(np.max(np.abs(bad.errors[-1, :, 0])))
        out.append(Outcome("necessity of PE: with w0 = 0, e_y does not converge", "e_y does not converge",
                           f"max |e_y(T)| = {fy_bad:.3f} m with w0 = 0 (|e_x(T)| = {fx_bad:.1e}) vs {fy_good:.1e} m "
                           f"with w0 = 3, T = {bad.t[-1]:g} s", fy_bad > 1e-3 and fy_good < 1e-6,
                           "Proposition 3.1: UGES iff w0 is persistently exciting"))
    return out


def format_outcomes(outcomes: list[Outcome], runs: dict[str, Trajectory]) -> str:
    """A plain-text comparison table, with the integration accuracy of each run."""
    lines = ["Section 4 of Dasdemir & Loria (2014): reported outcome vs this simulation", ""]
    for o in outcomes:
        lines.append(f"[{'agrees' if o.agrees else 'DIFFERS'}] {o.claim}")
        lines.append(f"    paper: {o.paper}")
        lines.append(f"    simulation: {o.simulation}")
        if o.note:
            lines.append(f"    note: {o.note}")
    lines += ["", "integration (DOP853 fixed step; error estimate from a half-step run, Richardson):"]
    for name, tr in runs.items():
        i = tr.integrator
        est = i.get("error_estimate_errors")
        lines.append(f"    {name:12s} step {i['step']:g} s, estimated max error of e: "
                     + (f"{est:.1e}" if est is not None else "n/a"))
    lines += ["", "defaults where the paper is silent: R0 starts at (0, 0, 0); dynamic robots start at rest; "
                  "m_i = j_i = 1; formation reached = all errors <= 0.05 (m, rad) until the phase ends."]
    return "\n".join(lines) + "\n"


def reproduce(out_dir: str | Path, *, quick: bool = False, progress: bool | None = False,
              fmt: str = "png") -> tuple[str, list[Path]]:
    """Write Figures 3-13, ``pe_necessity``, ``chain`` (as ``fmt``: png, pdf or svg), ``comparison.txt``/``.json`` into ``out_dir``.

    ``quick`` shortens the PE run and uses chains of 5, 20 and 50 robots over 10 s
    (instead of 5, 50, 500 over 30 s) and skips the sample-time sensitivity run.

    Returns
    -------
    (str, list of Path)
        The comparison text and the files written.
    """
    if "." + fmt not in plots.FORMATS:
        raise ValueError(f"fmt: expected one of {', '.join(f[1:] for f in plots.FORMATS)}, got {fmt!r}")
    out = Path(out_dir)
    runs = paper_runs(progress)
    files: list[Path] = []
    first = KINEMATIC.name
    files.append(plots.save(plots.plot_paths(runs[first], windows=[(0.0, 10.0), (70.0, 80.0)],
                                         title=f"Fig. 3: {plots.setup_title(runs[first])}"), out / f"fig03_paths.{fmt}"))
    spec = []
    number = 4
    for model in PAPER_MODELS:  # Figs 4-8 (first model), 9-13 (second): e_x, e_y, e_th; e_x, e_y disturbed
        for key, tag, components in ((model, "", ("x", "y", "th")), (model + "+d", "_disturbed", ("x", "y"))):
            for comp in components:
                spec.append((f"fig{number:02d}_{model}{tag}_e{comp}", runs[key], comp))
                number += 1
    for name, traj, comp in spec:
        disturbed = bool(traj.scenario.disturbances)
        number = int(name[3:5])
        title = f"Fig. {number}: e_{comp}, {plots.setup_title(traj)}"
        if disturbed:
            lim = 1.2 * float(np.max(np.abs(traj.errors[(traj.t >= 60) & (traj.t < 70), :, :2])))
            files.append(plots.save(plots.plot_errors(traj, comp, title=title + " (inset: 60-70 s)",
                                                  inset=(60.0, 70.0), inset_ylim=(-lim, lim)), out / f"{name}.{fmt}"))
        else:
            files.append(plots.save(plots.plot_errors(traj, comp, title=title + " (inset: 0-10 s)", inset=(0.0, 10.0)),
                                out / f"{name}.{fmt}"))
    pe_duration = 40.0 if quick else 120.0
    pe = {w: simulate(_pe_scenario(w, pe_duration), progress=progress) for w in ("3", "0")}
    files.append(plots.save(plots.plot_pe([("w0 = 3 rad/s (PE)", pe["3"]), ("w0 = 0 (not PE)", pe["0"])],
                                      title=f"Necessity of persistent excitation ({_DEMO_MODEL} model, 5 robots, "
                                            f"v0 = 15 m/s, {pe_duration:g} s)"), out / f"pe_necessity.{fmt}"))
    sizes, duration = ((5, 20, 50), 10.0) if quick else ((5, 50, 500), 30.0)
    chains = {n: simulate(chain(n, _DEMO_MODEL, duration=duration).with_options(step=0.01, output_step=0.05), progress=progress)
              for n in sizes}
    files.append(plots.save(plots.plot_chain(chains, title=f"Chains R0 -> R1 -> ... -> Rn ({_DEMO_MODEL} model, "
                                                       f"{duration:g} s, seeded initial poses)"), out / f"chain.{fmt}"))
    sensitivity = None
    if not quick:
        sensitivity = {}
        for model in PAPER_MODELS:
            sc = paper(model, disturbance=True).with_options(step=0.001, disturbance_sample_time=0.001)
            sensitivity[model] = _steady_position(simulate(sc, progress=progress))
    outcomes = compare(runs, pe, sensitivity)
    chain_lines = ["", "chain behaviour (peak over the run, robot with the largest value):"]
    for n, tr in chains.items():
        v = np.max(np.abs(tr.velocities[..., 0]), axis=0)
        e = np.max(np.hypot(tr.errors[..., 0], tr.errors[..., 1]), axis=0)
        chain_lines.append(f"    n = {n:4d}: peak |v| {v.max():7.2f} m/s (R{v.argmax() + 1}), "
                           f"peak position error {e.max():.3f} m (R{e.argmax() + 1})")
    text = format_outcomes(outcomes, runs) + "\n".join(chain_lines) + "\n"
    (out / "comparison.txt").write_text(text)
    (out / "comparison.json").write_text(json.dumps([o.as_dict() for o in outcomes], indent=2) + "\n")
    files += [out / "comparison.txt", out / "comparison.json"]
    return text, files
