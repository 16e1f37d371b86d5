"""The readable certificate printed by ``formation-verify certify`` (text only; no logic)."""
from __future__ import annotations

from fractions import Fraction

from formation_verify.certification.certificate import NO_USEFUL_TRANSIENT, Certificate
from formation_verify.defaults import TRANSIENT_K_MAX

__all__ = ["render", "sampled_lines", "search_lines", "separation_lines", "tightness_lines"]


def _q(text: str) -> Fraction:
    return Fraction(text)


def render(cert: Certificate) -> str:
    """The readable certificate printed by ``formation-verify certify``."""
    lines = [f"== {cert.model} model, {cert.robots} robot(s), v0 = {cert.reference['v0']}, "
             f"w0 = {cert.reference['w0']} ==", "hypotheses:"]
    for h in cert.hypotheses:
        lines.append(f"  [{h.verdict:>12}] {h.name} {h.equations}: {h.evidence}")
    if cert.bounds:
        lines.append("bounds (19): " + ", ".join(f"sup|{k}| <= {v}" if v is not None else f"sup|{k}| not bounded"
                                                 for k, v in cert.bounds.items()))
    if cert.pe and cert.pe.get("mu") is not None:
        lines.append(f"PE (11): mu = {cert.pe.get('mu')}, T = {cert.pe.get('T')} "
                     f"({'exact' if cert.pe.get('exact') else 'lower bound'}, {cert.pe.get('method')})")
    elif cert.pe:  # no constants were established (e.g. a refused reference): say so, never "mu = None"
        lines.append("PE (11): no constants (mu, T) established"
                     + (f" ({cert.pe['method']})" if cert.pe.get("method") else " (see the PE hypothesis above)"))
    if cert.closed_loop_rate is not None:
        lines.append(f"rates: nominal {cert.nominal_rate:.6g}, heading {cert.heading_rate:.6g}, "
                     f"closed loop {cert.closed_loop_rate:.6g} (route {cert.route})")
        if cert.conservative:
            lines.append("CONSERVATIVE: route pe-bound (d) -- an explicit bound from the PE constants (mu, T) and "
                         "(19), valid but typically orders of magnitude below the true rate")
        lines += tightness_lines(cert)
        if cert.certified:
            v = cert.verdict()
            lines.append(f"stability: {v['stability']}")
            lines.append(f"transient: {v['transient']}" + ("" if cert.overshoot is not None else
                         f" (some K_i > {TRANSIENT_K_MAX:g}, the usefulness threshold; the rate above stands)"))
        if len(cert.per_robot) <= 10:
            for r in cert.per_robot:
                kk = NO_USEFUL_TRANSIENT if r.overshoot is None else f"K = {r.overshoot:.4g} (certified)"
                lines.append(f"  robot {r.robot}: nominal {r.nominal_rate:.6g}, heading {r.heading_rate:.6g}, "
                             f"closed loop {r.closed_loop_rate:.6g} (certified); {kk}")
        rb = cert.robustness
        if rb.get("robot"):
            ub = {k: v for k, v in rb.get("ultimate_bounds", {}).items() if v}
            lines.append(f"robustness: |delta| <= {rb['bound']} on robot {rb['robot']}'s velocity: ultimate bound "
                         + ", ".join(f"R{k} {v:.4g} m" for k, v in ub.items()) + " (others 0)")
        m = cert.margins
        lines.append(f"margins: closed-loop rate - target = {m.get('rate_margin', 0):.6g}")
        lines += separation_lines(cert)
    lines += sampled_lines(cert)
    lines += search_lines(cert.search)
    nec = cert.necessity
    if nec:
        if "error" in nec:
            lines.append(f"necessity (numeric): {nec['error']}")
        else:
            verdict = "converges" if nec["converged"] else "does NOT converge"
            lines.append(f"necessity (simulation, not a proof): w0 = {nec['w0']}, robot 1 from e_y = 1: "
                         f"e_y(0) = {nec['e_y'][0]:.4g}, e_y({nec['t_end']:g}) = {nec['e_y'][1]:.4g}, "
                         f"|e_1| {nec['norm'][0]:.4g} -> {nec['norm'][1]:.4g}: {verdict}")
    if cert.pe and cert.pe.get("curve"):
        pts = ", ".join(f"mu({c['T']:.3g}) {'=' if c['exact'] else '>='} {c['mu']:.4g}" for c in cert.pe["curve"][:6])
        lines.append(f"mu(T) curve ({len(cert.pe['curve'])} points): {pts}, ...")
    lines.append("CERTIFIED" if cert.certified else f"NOT CERTIFIED: {cert.reason}")
    return "\n".join(lines) + "\n"


def tightness_lines(cert: Certificate) -> list[str]:
    """Measured tightness of each subsystem certificate (informational: a numeric estimate, not a proof); shown
    beside the rates, so nothing without a closed-loop rate."""
    if cert.closed_loop_rate is None:
        return []
    tight = cert.tightness or {}
    lines = []
    for cid, e in dict(tight.get("subsystems", {})).items():
        if "fraction" not in e:
            continue
        label = "CONSERVATIVE (measured)" if e["conservative"] else "tightness (measured)"
        lines.append(f"{label}: {cid} route {e['route']} certifies {e['rate']:.6g} = {e['fraction']:.3g} of the "
                     f"numeric estimate {e['estimate']:.6g} ({e['method']}; conservative below "
                     f"{tight['threshold']:g}; not a proof)")
    return lines


def separation_lines(cert: Certificate) -> list[str]:
    """The certified separation per phase and the collision-free radius (issue 8, item 6); nothing without a
    closed-loop rate."""
    sep = cert.separation
    if not sep or cert.closed_loop_rate is None:
        return []
    lines = []
    for k, ph in enumerate(sep["phases"]):
        i, j = ph["closest_pair"]
        head = f"separation phase {k + 1} (from t = {ph['start']} s, ball {float(_q(ph['ball_radius'])):.4g}): "
        d = ph["min_distance"]
        lines.append(head + (f"every pair >= {d:.4g} m (certified; closest pair R{i}, R{j})" if d > 0 else
                             f"no separation certified (the tubes of R{i}, R{j} overlap)"))
    lines.append(f"collision-free: {'yes' if sep['collision_free'] else 'no'} on the file's ball; largest "
                 f"certified collision-free radius {float(_q(sep['collision_free_radius'])):.4g}, first phase "
                 f"alone {float(_q(sep['first_phase_radius'])):.4g} ({sep['note']})")
    return lines


def sampled_lines(cert: Certificate) -> list[str]:
    """The sampled-data (zero-order hold) certificate: rate at H and max_sample_time (issue 9, item 5)."""
    sm = cert.sampled
    if sm is None:
        return []
    H = float(Fraction(sm.sample_time))
    at = (f"rate {sm.rate:.6g} (nominal {sm.nominal_rate:.6g}, heading {sm.heading_rate:.6g})"
          if sm.certificates else "NOT certified")
    lim = (f"max_sample_time {sm.max_sample_time_float:.6g} s (rate {sm.limit_rate:.6g} there)"
           if sm.limit else "no sample time certified")
    return [f"sampled-data loop (zero-order hold, H = {H:.6g} s): {at}; {lim}; linearized loop "
            "(local), intersample included"]


def search_lines(search) -> list[str]:
    """The falsification search beside the certified values: "certified <= X, worst found Y"."""
    if not search:
        return []
    if search.get("skipped"):
        return [f"search: skipped: {search['skipped']}"]
    lines = [f"search (simulation, not a proof; {search['seconds']:g} s, seed {search['seed']}, "
             f"{search['simulator']}):"]
    tr = search.get("transient")
    if tr:
        parts = []
        for i, r in tr["robots"].items():
            k = r.get("certified_K")
            parts.append(f"R{i} certified K <= {k:.4g}, worst found {r['worst_ratio']:.4g}" if k is not None else
                         f"R{i} {NO_USEFUL_TRANSIENT}, worst found {r['worst_ratio']:.4g}")
        lines.append(f"  transient ratio max_t |e_i(t)| e^(lambda_i t) / |e_i(0)| ({tr['simulations']} simulations): "
                     + "; ".join(parts))
    dist = search.get("disturbance")
    if dist:
        parts = [f"R{i} certified <= {r['certified_ultimate_bound']:.4g} m, worst found {r['worst_response']:.4g} m"
                 for i, r in dist["robots"].items()]
        lines.append(f"  disturbance response max_t |x1_i(t)| from e(0) = 0 ({dist['simulations']} simulations): "
                     + "; ".join(parts))
    held = search.get("sampled")
    if held:
        for part, label in (("certificates", "at H"), ("limit", "at max_sample_time")):
            subs = held["subsystems"].get(part)
            if not subs:
                continue
            parts = [f"{cid} certified K <= {r['certified_K']:.4g}, worst found {r['worst_ratio']:.4g}; rate certified "
                     f"{r['certified_rate']:.6g}, simulated {r['simulated_rate']:.6g}" for cid, r in subs.items()]
            lp = held["loop"][part]
            lines.append(f"  sampled loop {label} (held pair loop, every initial direction, {held['substeps']} RK4 "
                         f"steps per sample): " + "; ".join(parts)
                         + f"; loop rate certified {lp['certified_rate']:.6g}, simulated {lp['simulated_rate']:.6g}")
    for v in search.get("violations", ()):
        lines.append(f"  !!! VIOLATION (a bug): {v}")
    return lines
