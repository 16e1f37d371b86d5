"""``certify --report FILE.html``: one self-contained HTML page from certificates and figures.

Pure rendering: the page is built from :class:`~formation_verify.certification.certificate.Certificate`
records and already-drawn figures (PNG bytes, embedded as ``data:`` URIs).  No script, no
stylesheet or image fetched from anywhere: the CSS is inline and every figure is base64.
Every text that comes from a certificate (names, evidence, reasons, gains) is HTML-escaped.
The numbers shown are the ones the text report (:mod:`formation_verify.certification.text`)
prints, in the same formats (tightness, separation, sampled-data and search sections are its own lines).
"""
from __future__ import annotations

import base64
import html
import io
from typing import Any, Mapping, Sequence

from formation_verify.certification.certificate import NO_USEFUL_TRANSIENT, Certificate
from formation_verify.certification.text import sampled_lines, search_lines, separation_lines, tightness_lines
from formation_verify.claims import Verdict
from formation_verify.defaults import TRANSIENT_K_MAX
from formation_verify.files import write_text_atomic

__all__ = ["figure_png", "render_html", "write_html"]

_CSS = """
body{font-family:sans-serif;max-width:1100px;margin:1em auto;padding:0 1em;color:#222;background:#fff}
h1{font-size:1.5em}h2{border-bottom:2px solid #446;padding-bottom:.2em;margin-top:2em}h3{margin-top:1.4em}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #bbb;padding:.25em .6em;text-align:left;
vertical-align:top;font-size:.92em}th{background:#e8eaf2}
.ok{color:#0a6b1f;font-weight:bold}.bad{color:#b00020;font-weight:bold}.cond{color:#8a5a00;font-weight:bold}
.verdict{font-size:1.15em;padding:.5em;border-radius:4px}.vok{background:#e3f4e6}.vbad{background:#fbe4e7}
code,pre{background:#f3f3f3;padding:.1em .3em}pre{padding:.6em}img{max-width:100%;border:1px solid #ddd}
.ev{font-family:monospace;font-size:.85em;white-space:pre-wrap;word-break:break-word}
"""


def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def figure_png(fig: Any, dpi: int = 110) -> bytes:
    """A matplotlib Figure as PNG bytes (in memory; nothing is written)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def _img(png: bytes, alt: str) -> str:
    return (f'<figure><img alt="{_e(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode("ascii")}">'
            f"<figcaption>{_e(alt)}</figcaption></figure>")


def _verdict_class(v: str) -> str:
    v = str(getattr(v, "value", v))
    return {Verdict.VERIFIED.value: "ok", Verdict.REFUTED.value: "bad"}.get(v, "cond")


def _table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """``rows`` are already-escaped cells."""
    out = ["<table><tr>" + "".join(f"<th>{_e(h)}</th>" for h in head) + "</tr>"]
    out += ["<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows]
    return "".join(out) + "</table>"


def _section(cert: Certificate, figures: Sequence[tuple[str, bytes]]) -> str:
    p: list[str] = [f'<h2 id="{_e(cert.model)}">{_e(cert.model)} model, {cert.robots} robot(s)</h2>']
    ok = cert.certified
    p.append(f'<p class="verdict {"vok" if ok else "vbad"}"><span class="{"ok" if ok else "bad"}">'
             + ("CERTIFIED" if ok else "NOT CERTIFIED") + "</span>"
             + ("" if ok else f": {_e(cert.reason)}") + "</p>")
    if ok:
        v = cert.verdict()
        p.append(f"<p><b>stability:</b> {_e(v['stability'])}<br><b>transient:</b> {_e(v['transient'])}"
                 + ("" if cert.overshoot is not None else
                    f" (some K_i &gt; {TRANSIENT_K_MAX:g}, the usefulness threshold; the rate stands)") + "</p>")

    p.append("<h3>Set-up</h3>")
    rows = [["model", _e(cert.model)], ["robots", _e(cert.robots)]]
    rows += [[_e(k), f"<code>{_e(v)}</code>"] for k, v in cert.reference.items()]
    rows.append(["ball radius (max_j |e_j(t0)|)", _e(cert.ball_radius)])
    p.append(_table(["", "value"], rows))
    if cert.gains:
        names = list(cert.gains)
        n = max(len(v) for v in cert.gains.values())
        grows = [[_e(i + 1)] + [_e(cert.gains[g][i]) if i < len(cert.gains[g]) else "" for g in names]
                 for i in range(n)]
        p.append("<p>Gains per robot:</p>" + _table(["robot"] + names, grows))

    p.append("<h3>Hypotheses</h3>")
    p.append(_table(["hypothesis", "equations", "verdict", "evidence"],
                    [[_e(h.name), _e(h.equations),
                      f'<span class="{_verdict_class(h.verdict)}">{_e(getattr(h.verdict, "value", h.verdict))}</span>',
                      f'<span class="ev">{_e(h.evidence)}</span>'] for h in cert.hypotheses]))
    if cert.bounds:
        p.append("<p><b>bounds (19):</b> " + _e(", ".join(f"sup|{k}| <= {v}" for k, v in cert.bounds.items()))
                 + "</p>")
    if cert.pe:
        p.append(f"<p><b>PE (11):</b> mu = {_e(cert.pe.get('mu'))}, T = {_e(cert.pe.get('T'))} "
                 f"({'exact' if cert.pe.get('exact') else 'lower bound'}, {_e(cert.pe.get('method'))})</p>")

    if cert.closed_loop_rate is not None:
        p.append("<h3>Rates</h3>")
        p.append(f"<p>nominal {cert.nominal_rate:.6g}, heading {cert.heading_rate:.6g}, closed loop "
                 f"<b>{cert.closed_loop_rate:.6g}</b> (route {_e(cert.route)})</p>")
        if cert.conservative:
            p.append("<p class='cond'>CONSERVATIVE: route pe-bound (d), an explicit bound from the PE constants "
                     "(mu, T) and (19), valid but typically orders of magnitude below the true rate</p>")
        p.append(_table(["robot", "nominal rate", "heading rate", "closed-loop rate", "transient K",
                         "ultimate bound |x1|"],
                        [[_e(r.robot), f"{r.nominal_rate:.6g}", f"{r.heading_rate:.6g}", f"{r.closed_loop_rate:.6g}",
                          NO_USEFUL_TRANSIENT if r.overshoot is None else f"K = {r.overshoot:.4g}",
                          "" if r.ultimate_bound is None else f"{r.ultimate_bound:.4g} m"] for r in cert.per_robot]))
        rb = cert.robustness
        if rb.get("robot"):
            ub = {k: v for k, v in rb.get("ultimate_bounds", {}).items() if v}
            p.append("<h3>Robustness</h3>")
            p.append(f"<p>|delta| &lt;= {_e(rb['bound'])} on robot {_e(rb['robot'])}'s velocity: ultimate bound "
                     + _e(", ".join(f"R{k} {v:.4g} m" for k, v in ub.items())) + " (others 0)"
                     + (f"<br><small>{_e(rb['note'])}</small>" if rb.get("note") else "") + "</p>")
        m = cert.margins
        p.append(f"<p><b>margins:</b> closed-loop rate - target = {m.get('rate_margin', 0):.6g}</p>")
    for title, lines in (("Tightness (measured, not a proof)", tightness_lines(cert)),
                         ("Separation", separation_lines(cert)),
                         ("Sampled-data loop", sampled_lines(cert)),
                         ("Falsification search (simulation, not a proof)", search_lines(cert.search))):
        if lines:  # the text report's own lines (one definition of each number's format), escaped
            p.append(f"<h3>{_e(title)}</h3>")
            p += [("<p class='bad'>" if "VIOLATION" in line else "<p>") + _e(line.strip()) + "</p>" for line in lines]
    nec = cert.necessity
    if nec:
        p.append("<h3>Necessity (simulation, not a proof)</h3>")
        if "error" in nec:
            p.append(f"<p>{_e(nec['error'])}</p>")
        else:
            p.append(f"<p>w0 = {_e(nec['w0'])}, robot 1 from e_y = 1: e_y(0) = {nec['e_y'][0]:.4g}, "
                     f"e_y({nec['t_end']:g}) = {nec['e_y'][1]:.4g}, |e_1| {nec['norm'][0]:.4g} -&gt; "
                     f"{nec['norm'][1]:.4g}: {'converges' if nec['converged'] else 'does NOT converge'}</p>")
    if cert.pe and cert.pe.get("curve_note") and not cert.pe.get("curve"):
        p.append(f"<p>mu(T) curve: {_e(cert.pe['curve_note'])}</p>")
    if figures:
        p.append("<h3>Figures</h3>")
        p += [_img(png, caption) for caption, png in figures]
    return "\n".join(p)


def render_html(certs: Sequence[Certificate], figures: Mapping[int, Sequence[tuple[str, bytes]]] | None = None,
                *, json_name: str = "cert.json") -> str:
    """The page: one section per certificate (``figures[i]``: ``(caption, png)`` pairs of ``certs[i]``)."""
    figures = figures or {}
    title = "formation-verify certificate: " + ", ".join(
        f"{c.model} ({'certified' if c.certified else 'NOT certified'})" for c in certs)
    out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
           f"<title>{_e(title)}</title><style>{_CSS}</style></head><body>", f"<h1>{_e(title)}</h1>"]
    out.append("<p>Summary: " + ", ".join(
        f'<a href="#{_e(c.model)}">{_e(c.model)}</a>: '
        + (f'<span class="ok">certified</span>, rate {c.closed_loop_rate:.6g}' if c.certified
           else '<span class="bad">NOT certified</span>') for c in certs) + "</p>")
    for i, c in enumerate(certs):
        out.append(_section(c, figures.get(i, ())))
    js = _e(json_name)
    out.append("<h2>How to re-check</h2><p>This page is a readable view; the certificate itself is the JSON file. "
               "Write it and re-check every number from its exact data (the solver is replaced by the file's "
               "own Lyapunov certificates; exit 0 = every claim re-verified):</p>"
               f"<pre>formation-verify certify --json {js}\nformation-verify check {js}</pre>"
               "<p>Figures are illustrations (floating point), not part of the certificate.</p>")
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def write_html(path: str, page: str) -> None:
    """Write the page atomically (a temporary file in the same folder, then renamed)."""
    write_text_atomic(path, page)
