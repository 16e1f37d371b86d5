"""``certify --report FILE.html``: one self-contained page, the certificate's numbers, escaping, a real render."""
import html
import re
import shutil
import subprocess
from html.parser import HTMLParser

import pytest

from formation_verify.certification.certificate import NO_USEFUL_TRANSIENT, Hypothesis, load_certificates
from formation_verify.certification.text import search_lines, separation_lines
from formation_verify.cli import main
from formation_verify.report.html import render_html

_REMOTE = re.compile(r"^\s*(?:[a-z][a-z0-9+.-]*:(?!data:)|//)", re.IGNORECASE)  # a scheme or //host (data: is inline)
_CSS_FETCH = re.compile(r"@import|url\(\s*[\"']?\s*(?!data:)", re.IGNORECASE)


class _Resources(HTMLParser):
    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.found: list[str] = []
        self._in_style = False

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "script" and "src" in a or tag == "link":
            self.found.append(f"<{tag} {a}>")
        for k in ("src", "href", "srcset", "poster", "data"):
            v = a.get(k)
            if v and _REMOTE.match(v) and not v.lower().startswith("data:"):
                self.found.append(f"{tag} {k}={v}")
        if _CSS_FETCH.search(a.get("style") or ""):
            self.found.append(f"{tag} style")
        self._in_style = tag == "style"

    def handle_endtag(self, tag):
        self._in_style = False

    def handle_data(self, data):
        if self._in_style and _CSS_FETCH.search(data):
            self.found.append("<style> fetch")


def external_resources(page: str) -> list[str]:
    """Every tag of the page that fetches something outside it (script/stylesheet/image/font by URL)."""
    p = _Resources()
    p.feed(page)
    p.close()
    return p.found


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """The default run (both models) with --report and --json into an otherwise empty folder."""
    d = tmp_path_factory.mktemp("report")
    page, js = d / "report.html", d / "cert.json"
    assert main(["certify", "--report", str(page), "--json", str(js)]) == 0
    return d, page, page.read_text(encoding="utf-8"), load_certificates(js)


def test_one_file_with_both_models_and_the_certificate_numbers(report):
    d, page, text, certs = report
    assert sorted(p.name for p in d.iterdir()) == ["cert.json", "report.html"]  # no figure files beside it
    assert len(certs) == 2 and all(c.certified for c in certs)
    for c in certs:
        assert f"{c.model} model, {c.robots} robot(s)" in text
        assert f"closed loop <b>{c.closed_loop_rate:.6g}</b>" in text
        assert f"nominal {c.nominal_rate:.6g}, heading {c.heading_rate:.6g}" in text
        for r in c.per_robot:  # the per-robot row: rates and K or "no useful transient bound", as printed
            k = NO_USEFUL_TRANSIENT if r.overshoot is None else f"K = {r.overshoot:.4g}"
            assert (f"<tr><td>{r.robot}</td><td>{r.nominal_rate:.6g}</td><td>{r.heading_rate:.6g}</td>"
                    f"<td>{r.closed_loop_rate:.6g}</td><td>{k}</td>") in text
        for h in c.hypotheses:
            assert f">{h.verdict}</span>" in text
        assert f"|delta| &lt;= {c.robustness['bound']} on robot {c.robustness['robot']}" in text
        assert html.escape(c.verdict()["transient"], quote=True) in text
        # the sections the text report prints, with its numbers: separation and the falsification search
        lines = separation_lines(c) + search_lines(c.search)
        assert len(lines) >= 3 and any("worst found" in line for line in lines)
        for line in lines:
            assert html.escape(line.strip(), quote=True) in text, line
    assert text.count("<h3>Separation</h3>") == text.count("<h3>Falsification search (simulation, not a proof)</h3>") == 2
    assert "VIOLATION" not in text
    assert text.count("data:image/png;base64,") == 4  # mu(T) and envelope, per model
    js = d / "cert.json"
    assert f"formation-verify certify --json {js}\nformation-verify check {js}" in text


def test_no_external_resources(report):
    text = report[2]
    assert external_resources(text) == []
    assert "http://" not in text and "https://" not in text
    assert "<script" not in text.lower()


@pytest.mark.parametrize("bad", [
    '<img src="https://example.org/x.png">',
    "<script src='a.js'></script>",
    '<link rel="stylesheet" href="http://cdn.example/s.css">',
    "<style>@import 'x.css';</style>",
    '<a href="//evil.example/">x</a>',
    '<div style="background:url(http://x.example/a.png)">x</div>',
    '<img src="file:///etc/hosts">',
])
def test_the_external_resource_detector_rejects_a_broken_page(bad):
    assert external_resources("<html><body>" + bad + "</body></html>")


def test_hostile_text_is_escaped(report):
    cert = report[3][0]
    evil = '<script>alert("x")</script><img src=https://evil.example/a.png>'
    h0 = cert.hypotheses[0]
    hostile = cert.with_(certified=False, reason=evil, model=evil,
                         hypotheses=(Hypothesis(h0.id, evil, evil, evil, evil),) + cert.hypotheses[1:],
                         reference={"v0": evil, "w0": "3"})
    page = render_html([hostile])
    assert "<script" not in page and "<img src=https" not in page
    assert external_resources(page) == []
    assert "&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt;" in page
    assert "NOT CERTIFIED" in page


def test_report_path_validated_before_any_computation(tmp_path, capsys, monkeypatch):
    import formation_verify.certification as cert_pkg

    def forbidden(*a, **k):
        raise AssertionError("computed before validating the report path")

    monkeypatch.setattr(cert_pkg, "certify", forbidden)
    for target in (tmp_path / "missing" / "r.html", tmp_path):
        capsys.readouterr()
        assert main(["certify", "--report", str(target)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--report" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def _browser():
    return next((b for b in (shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome")) if b), None)


def test_renders_in_headless_chromium(report, tmp_path):
    browser = _browser()
    if browser is None:
        pytest.skip("no headless browser installed: apt-get install chromium")
    shot = tmp_path / "shot.png"
    proc = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", f"--screenshot={shot}",
                           "--window-size=1200,2000", report[1].resolve().as_uri()],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert shot.exists() and shot.stat().st_size > 0, proc.stderr[-2000:]
    import numpy as np
    from matplotlib.image import imread

    img = imread(str(shot))
    assert img.shape[0] == 2000 and img.shape[1] == 1200
    rgb = img[..., :3]
    assert len(np.unique(rgb.reshape(-1, 3), axis=0)) > 50  # text, tables and figures, not a blank page
    assert (rgb < 0.5).any(axis=-1).mean() > 0.01  # some dark ink (text) on the page


def test_a_refused_set_up_gets_a_page_that_says_so(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('model = "kinematic"\nrobots = 2\n[reference]\nw0 = "exp(-t)"\n[gains]\nc1 = 2\nc2 = 5\n')
    page = tmp_path / "r.html"
    assert main(["certify", str(cfg), "--report", str(page), "--no-necessity"]) == 1
    text = page.read_text(encoding="utf-8")
    reason = capsys.readouterr().out.strip().splitlines()[-2]
    assert reason.startswith("NOT CERTIFIED: ")
    assert "NOT CERTIFIED</span>: " in text and "not PE" in text
    assert "<h3>Rates</h3>" not in text and "simulated errors" not in text  # nothing certified, no envelope
    assert external_resources(text) == []
