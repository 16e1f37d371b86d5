"""``formation-verify certify [CONFIG ...] [--json PATH] [--workers N | --scheduler ADDRESS]``: certify gain sets
(default: the paper's two), one after the other or one per task on a Dask cluster."""
from __future__ import annotations

import argparse
import json
import sys

from formation_verify.commands._common import (add_backend_arguments, add_config_arguments, check_output_path,
                                               specs_from_args)

HELP = ("Certify exponential stability of the closed loop (PE constants, exact LMI certificates, cascade "
        "envelope, robustness); exit 0 certified, 1 not certified (with the reason), 2 bad input.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser, many=True)
    add_backend_arguments(parser, "certify the set-ups (several CONFIGs, or --model all) one per task")
    parser.add_argument("--json", metavar="PATH", default=None,
                        help="write the certificate as JSON to PATH ('-' for stdout); with several set-ups (models "
                             "or CONFIGs), one file holding all of them (`check PATH` checks each)")
    parser.add_argument("--necessity", action=argparse.BooleanOptionalAction, default=None,
                        help="simulate the paper's 'only if' (robot 1 from e_y = 1) and report it; default: only "
                             "when refusing because the reference is not PE")
    parser.add_argument("--pe-curve", metavar="PNG", default=None,
                        help="write the mu(T) curve of the reference as a PNG (and its data into the JSON); with "
                             "several models PNG-<model>.png (several CONFIGs of one model: PNG-<k>-<model>.png)")
    parser.add_argument("--separation-png", metavar="PNG", default=None,
                        help="write the certified tubes and separation against simulations from the ball boundary "
                             "as a PNG; with several models PNG-<model>.png (several CONFIGs of one model: "
                             "PNG-<k>-<model>.png)")
    parser.add_argument("--sample-time", metavar="H", default=None,
                        help="also certify the sampled-data loop: every robot evaluates its controller at t_k = k H "
                             "[s] and holds the command (zero-order hold); reports the rate at H and "
                             "max_sample_time; overrides [certify] sample_time; constant reference only")
    parser.add_argument("--search", metavar="SECONDS", default=None,
                        help="seconds of the falsification search run beside a certified result (simulations "
                             "trying to exceed the certified K_i and ultimate bounds; seeded; 0: off); default: "
                             "[certify].search of the config, else a few seconds. A found violation is printed "
                             "loudly and exits 1")
    parser.add_argument("--report", metavar="HTML", default=None,
                        help="write one self-contained HTML page (set-up, hypotheses, rates, robustness, mu(T) "
                             "and envelope figures, how to re-check) for every model certified; no external "
                             "resources")


def _curve_paths(base: str, models: list[str]) -> list[str]:
    from pathlib import Path

    if len(models) == 1:
        return [base]
    b = Path(base)
    if len(set(models)) < len(models):  # several CONFIGs of one model: numbered in the order given
        return [str(b.with_name(f"{b.stem}-{k}-{m}{b.suffix or '.png'}")) for k, m in enumerate(models, start=1)]
    return [str(b.with_name(f"{b.stem}-{m}{b.suffix or '.png'}")) for m in models]


def run(args: argparse.Namespace) -> int:
    from formation_verify.certification import certify_many, options_from_spec, render, save_certificates
    from formation_verify.parallel import Backend

    backend = Backend(workers=args.workers, scheduler=args.scheduler)  # validated (exit 2) before any work
    # every output path first: nothing is computed for an unwritable destination
    check_output_path(args.json, "--json")
    check_output_path(args.report, "--report")
    specs = specs_from_args(args)
    pngs = _curve_paths(args.pe_curve, [s.model for s in specs]) if args.pe_curve else []
    for png in pngs:
        check_output_path(png, "--pe-curve")
    seps = _curve_paths(args.separation_png, [s.model for s in specs]) if args.separation_png else []
    for png in seps:
        check_output_path(png, "--separation-png")
    opts = [options_from_spec(s) for s in specs]  # validate every [certify] before any work
    if args.sample_time is not None:
        from dataclasses import replace

        from formation_verify.certification.pipeline import sample_time_option
        H = sample_time_option(args.sample_time, "--sample-time")
        opts = [replace(o, sample_time=H) for o in opts]
    seconds = _search_seconds(args.search)
    want_curve = args.pe_curve is not None or args.report is not None
    searches = [seconds if seconds is not None else (o.search if o.search is not None else _default_search())
                for o in opts]
    certs = certify_many(specs, opts, necessity=args.necessity, pe_curve=want_curve, search=searches, backend=backend,
                         progress=False if backend.serial else None)
    out = sys.stdout if args.json != "-" else sys.stderr
    configs = args.config if len(args.config or ()) > 1 else None
    for k, c in enumerate(certs):
        if configs:  # several CONFIGs: say which file each certificate is of
            out.write(f"# {configs[k]}\n")
        out.write(render(c))
    violations = [(c.model, v) for c in certs for v in (c.search or {}).get("violations", ())]
    for model, v in violations:
        sys.stderr.write(f"!!! FALSIFIED ({model}): {v}\n!!! a certified bound was exceeded by a simulation: this is "
                         "a bug, please report it\n")
    if pngs:
        from formation_verify.report.plots import plot_mu_curve
        for c, png in zip(certs, pngs):
            if not c.pe.get("curve"):
                sys.stderr.write(f"--pe-curve: {c.pe.get('curve_note')}\n")
                continue
            plot_mu_curve(c.pe["curve"], png, title=f"mu(T), w0 = {c.reference['w0']}")
            out.write(f"wrote {png}: mu(T) curve of the {c.model} set-up\n")
    for s, c, png in zip(specs, certs, seps):
        if not c.certified or not c.separation:
            sys.stderr.write(f"--separation-png: no certified separation for the {c.model} set-up\n")
            continue
        _separation_png(s, c, png)
        out.write(f"wrote {png}: certified tubes and separation of the {c.model} set-up against simulations\n")
    if args.report:
        from formation_verify.report.html import render_html, write_html
        figs = {i: _report_figures(s, c) for i, (s, c) in enumerate(zip(specs, certs))}
        write_html(args.report, render_html(certs, figs, json_name=args.json if args.json not in (None, "-")
                                            else "cert.json"))
        out.write(f"wrote {args.report}: HTML report of {len(certs)} certificate(s)\n")
    if args.json == "-":
        data = [c.to_json() for c in certs]
        json.dump(data[0] if len(data) == 1 else {"format": _set_format(), "certificates": data}, sys.stdout,
                  indent=1)
        sys.stdout.write("\n")
    elif args.json:
        path = save_certificates(certs, args.json)
        what = " and ".join(f"{c.model} ({'certified' if c.certified else 'NOT certified'})" for c in certs)
        out.write(f"wrote {path}: {len(certs)} certificate(s): {what}\n")
    return 0 if all(c.certified for c in certs) and not violations else 1


def _search_seconds(text: str | None) -> float | None:
    """``--search SECONDS``: a non-negative number of seconds (exit 2 otherwise, before any work)."""
    import math

    from formation_verify.errors import SpecError

    if text is None:
        return None
    try:
        value = float(text)
    except ValueError:
        raise SpecError("--search", f"expected a number of seconds, got {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise SpecError("--search", f"expected a non-negative number of seconds, got {text!r}")
    return value


def _default_search() -> float:
    from formation_verify.defaults import SEARCH_SECONDS

    return SEARCH_SECONDS


def _report_figures(spec, cert) -> list[tuple[str, bytes]]:
    """The figures of ``--report``: the mu(T) curve, and (certified) the certified rate beside a simulated error."""
    import numpy as np

    from formation_verify.report.html import figure_png
    from formation_verify.report.plots import plot_mu_curve

    figs = []
    if cert.pe.get("curve"):
        figs.append((f"mu(T) curve of the reference, w0 = {cert.reference['w0']}",
                     figure_png(plot_mu_curve(cert.pe["curve"], title=f"mu(T), w0 = {cert.reference['w0']}"))))
    if cert.certified and cert.closed_loop_rate:
        from matplotlib.figure import Figure

        from formation_verify.certification.falsify import error_size, simulate_errors

        lam, r0 = cert.closed_loop_rate, float(_fraction(cert.ball_radius))
        e0 = np.full((cert.robots, error_size(cert.model)), r0 / np.sqrt(error_size(cert.model)) * 0.9)
        t_end = min(ENVELOPE_T_END, 12.0 / lam)
        times, errs = simulate_errors(spec, e0, t_end)
        norms = np.linalg.norm(errs, axis=2)
        fig = Figure(figsize=(6.5, 3.6), layout="constrained")
        ax = fig.subplots()
        for i in range(cert.robots):
            ax.semilogy(times, np.maximum(norms[:, i], 1e-300), lw=1, label=f"|e_{i + 1}(t)| simulated")
        n0 = float(np.max(norms[0]))
        ax.semilogy(times, n0 * np.exp(-lam * times), "k--",
                    label=f"|e(0)| exp(-{lam:.4g} t): certified rate (slope only)")
        ks = [(r.robot, r.overshoot) for r in cert.per_robot if r.overshoot is not None]
        for rob, k in ks[:3]:
            ax.semilogy(times, k * float(norms[0, rob - 1]) * np.exp(-lam * times), ":",
                        label=f"K_{rob} |e_{rob}(0)| exp(-lambda t), K = {k:.4g}")
        ax.set_ylim(max(float(np.min(norms[norms > 0])) if np.any(norms > 0) else 1e-12, 1e-12) / 10,
                    max([n0] + [k * n0 for _, k in ks[:3]]) * 10)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("error norm [m, rad]")
        ax.set_title(f"{cert.model}, {cert.robots} robots: simulated errors vs the certified rate", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        figs.append(("error norms of a simulation (floating point, an illustration) from e_i(0) inside the "
                     f"certified ball, beside the certified decay exp(-{lam:.6g} t)", figure_png(fig)))
    return figs


def _separation_png(spec, cert, png: str) -> None:
    """Simulate a few runs from the ball boundary (seeded) through the schedule and plot them with the tubes."""
    import numpy as np

    from formation_verify.certification.pipeline import schedule_phases
    from formation_verify.defaults import SEPARATION_PNG_AFTER, SEPARATION_PNG_RUNS
    from formation_verify.expr import T
    from formation_verify.numeric.model_view import numeric_model
    from formation_verify.report.plots import plot_separation
    from formation_verify.scenarios import Scenario, Switch, poses_with_errors
    from formation_verify.simulation.run import simulate

    rho = float(_fraction(cert.ball_radius))
    phases = schedule_phases(spec)
    switches = tuple(Switch(float(p.start), tuple(tuple(float(v) for v in row) for row in p.offsets))
                     for p in phases[1:])
    t_end = (float(phases[-1].start) if len(phases) > 1 else 0.0) + SEPARATION_PNG_AFTER
    rng = np.random.default_rng(0)
    ns = 3  # (e_x, e_y, e_th): the pose part of the error; velocity errors (if any) start at 0
    vel = numeric_model(spec.model).velocity_states
    ref = {"v": spec.reference.v0_expr, "w": spec.reference.w0_expr}
    v_init = [tuple(float(ref[str(s)].subs(T, 0)) for s in vel)] * spec.robots if vel else None
    trajs = []
    for _ in range(SEPARATION_PNG_RUNS):
        e = rng.normal(size=(spec.robots, ns))
        e = rho * e / np.linalg.norm(e, axis=1, keepdims=True)
        sc = Scenario(spec, poses_with_errors(spec.formation, e), switches=switches, duration=t_end, step=0.01,
                      output_step=0.01, initial_velocities=v_init)
        trajs.append(simulate(sc))
    tubes = [r.x1_sup for r in cert.per_robot]
    plot_separation(cert.separation, tubes, trajs, png,
                    title=f"{cert.model}, {cert.robots} robots, ball {cert.ball_radius}: tubes (first phase)")


def _fraction(text: str):
    from fractions import Fraction

    return Fraction(str(text))


#: Simulated horizon of the envelope figure of ``--report`` (at most; 12 time constants otherwise).
ENVELOPE_T_END = 20.0


def _set_format() -> str:
    from formation_verify.certification.certificate import SET_FORMAT

    return SET_FORMAT
