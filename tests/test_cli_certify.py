"""CLI: certify / check / sweep exit codes, JSON, tampered certificates."""
import json

import pytest

from formation_verify.cli import main


def write(tmp_path, text, name="cfg.toml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


KIN = 'model = "kinematic"\nrobots = 2\n[gains]\nc1 = 2\nc2 = 5\n'


def test_certify_paper_defaults_one_file_both_models(tmp_path, capsys):
    out = tmp_path / "c.json"
    assert main(["certify", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "CERTIFIED" in text and "PE (11)" in text and "robustness" in text
    assert f"wrote {out}: 2 certificate(s): kinematic (certified) and dynamic (certified)" in text
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.json"]
    raw = out.read_text()
    assert "null" not in raw and "Infinity" not in raw and "NaN" not in raw
    data = json.loads(raw)
    assert data["format"] == "formation-verify-certificate-set/1"
    assert [c["model"] for c in data["certificates"]] == ["kinematic", "dynamic"]
    for c in data["certificates"]:
        assert c["certified"] is True and c["pe"]["mu"] == "9"
    assert main(["check", str(out)]) == 0
    assert "VALID" in capsys.readouterr().out
    # one forged member rejects the whole file
    from formation_verify.certification.certificate import verdict_statements
    dyn = data["certificates"][1]
    dyn["closed_loop_rate"] *= 2
    dyn["verdict"] = verdict_statements(dyn["closed_loop_rate"], None, dyn["ball_radius"])
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    assert main(["check", str(bad)]) == 1
    out_text = capsys.readouterr().out
    assert "REJECTED" in out_text and "dynamic" in out_text and "VALID" not in out_text


def test_certify_config_and_check_roundtrip(tmp_path, capsys):
    cfg = write(tmp_path, KIN)
    out = tmp_path / "k.json"
    assert main(["certify", cfg, "--json", str(out)]) == 0
    assert main(["check", str(out)]) == 0
    assert "VALID" in capsys.readouterr().out


def test_check_rejects_tampering(tmp_path, capsys):
    cfg = write(tmp_path, KIN)
    out = tmp_path / "k.json"
    assert main(["certify", cfg, "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    # 1. a Lyapunov matrix entry altered
    bad = json.loads(json.dumps(data))
    P = bad["lyapunov"]["nominal-1"]["nodes"][0]
    P[0][0] = "1"
    (tmp_path / "b1.json").write_text(json.dumps(bad))
    assert main(["check", str(tmp_path / "b1.json")]) == 1
    # 2. a better rate claimed for a robot
    bad = json.loads(json.dumps(data))
    bad["per_robot"][1]["closed_loop_rate"] *= 1.5
    (tmp_path / "b2.json").write_text(json.dumps(bad))
    assert main(["check", str(tmp_path / "b2.json")]) == 1
    # 3. a smaller overshoot claimed
    bad = json.loads(json.dumps(data))
    bad["per_robot"][0]["log10_overshoot"] -= 1
    (tmp_path / "b3.json").write_text(json.dumps(bad))
    assert main(["check", str(tmp_path / "b3.json")]) == 1
    # 4. the certified rate of the subsystem increased
    bad = json.loads(json.dumps(data))
    bad["lyapunov"]["nominal-1"]["rate"] = "3"
    (tmp_path / "b4.json").write_text(json.dumps(bad))
    assert main(["check", str(tmp_path / "b4.json")]) == 1
    assert "REJECTED" in capsys.readouterr().out
    # 5. not a certificate -> bad input
    (tmp_path / "b5.json").write_text("{}")
    assert main(["check", str(tmp_path / "b5.json")]) == 2


@pytest.mark.parametrize("body,code,word", [
    ('model = "kinematic"\nrobots = 2\n[gains]\nc1 = -1\nc2 = 5\n', 1, "non-positive gain"),
    ('model = "kinematic"\nrobots = 2\n[reference]\nw0 = "exp(-t)"\n[gains]\nc1 = 2\nc2 = 5\n', 1, "not PE"),
    ('model = "kinematic"\nrobots = 2\n[reference]\nv0 = "t"\n[gains]\nc1 = 2\nc2 = 5\n', 1, "unbounded"),
])
def test_not_certified_exit_1(tmp_path, capsys, body, code, word):
    assert main(["certify", write(tmp_path, body)]) == code
    out = capsys.readouterr().out
    assert word in out
    assert "None" not in out, "a refused set-up must not print placeholders such as 'mu = None'"


def test_several_configs_each_certified_in_order_in_one_file(tmp_path, capsys):
    """certify A B: both set-ups, in the order given, each under its file's name; one not certified -> exit 1;
    every file is read before any work (a bad second file is exit 2, nothing written)."""
    a = write(tmp_path, KIN + "[certify]\nsearch = 0\n", "a.toml")
    b = write(tmp_path, KIN.replace("c2 = 5", "c2 = 9") + "[certify]\nsearch = 0\n", "b.toml")
    out_json = tmp_path / "ab.json"
    assert main(["certify", a, b, "--json", str(out_json)]) == 0
    text = capsys.readouterr().out
    assert text.index(f"# {a}") < text.index(f"# {b}") and text.count("CERTIFIED") == 2
    data = json.loads(out_json.read_text())
    assert [c["gains"]["c2"] for c in data["certificates"]] == [["5", "5"], ["9", "9"]]
    assert main(["check", str(out_json)]) == 0
    capsys.readouterr()
    notpe = write(tmp_path, 'model = "kinematic"\nrobots = 2\n[reference]\nw0 = "exp(-t)"\n[gains]\nc1 = 2\nc2 = 5\n',
                  "notpe.toml")
    assert main(["certify", a, notpe]) == 1
    assert "not PE" in capsys.readouterr().out
    bad = write(tmp_path, KIN + "[certify]\nball_radius = -2\n", "bad.toml")
    assert main(["certify", a, bad, "--json", str(tmp_path / "never.json")]) == 2
    assert "certify.ball_radius" in capsys.readouterr().err and not (tmp_path / "never.json").exists()
    assert main(["certify", a, "--model", "dynamic"]) == 2
    assert "--model" in capsys.readouterr().err


def test_bad_input_exit_2(tmp_path, capsys):
    assert main(["certify", write(tmp_path, KIN + "[certify]\nball_radius = -2\n")]) == 2
    assert "certify.ball_radius" in capsys.readouterr().err
    assert main(["certify", str(tmp_path / "missing.toml")]) == 2
    assert main(["check", str(tmp_path / "missing.json")]) == 2


def test_sweep_png(tmp_path, capsys):
    png = tmp_path / "s.png"
    assert main(["sweep", "--x", "c1=0.5:4:4", "--y", "c2=1:8:4", "--target", "1", "--png", str(png)]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert "max" in capsys.readouterr().out
    assert main(["sweep", "--x", "c9=1:2:3", "--png", str(png)]) == 2


def test_check_never_evaluates_expressions_from_a_certificate(tmp_path, capsys, monkeypatch):
    """A certificate is user input: an injected w0 is rejected by the whitelist (exit 2) and nothing runs."""
    cfg = write(tmp_path, KIN)
    out = tmp_path / "k.json"
    assert main(["certify", cfg, "--json", str(out)]) == 0
    marker = tmp_path / "PWNED"
    text = out.read_text()
    evil = json.dumps(f"__import__('os').system('touch {marker}')")
    tampered = tmp_path / "evil.json"
    tampered.write_text(text.replace('"w0": "3"', f'"w0": {evil}'))
    assert tampered.read_text() != text
    capsys.readouterr()
    assert main(["check", str(tampered)]) == 2
    err = capsys.readouterr().err
    assert "not an allowed name" in err and err.count("\n") == 1
    assert not marker.exists()


def test_certify_pe_curve_png_and_json(tmp_path, capsys):
    cfg = write(tmp_path, KIN + '[reference]\nv0 = "1"\nw0 = "3*sin(t)"\n')
    png, out = tmp_path / "mu.png", tmp_path / "k.json"
    assert main(["certify", cfg, "--pe-curve", str(png), "--json", str(out)]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    data = json.loads(out.read_text())
    assert data["pe"]["curve"] and {"T", "mu", "exact"} <= set(data["pe"]["curve"][0])
    assert "mu(T) curve" in capsys.readouterr().out


def test_certify_necessity_flag(tmp_path, capsys):
    body = 'model = "kinematic"\nrobots = 2\n[reference]\nw0 = "0"\n[gains]\nc1 = 2\nc2 = 5\n'
    out = tmp_path / "n.json"
    assert main(["certify", write(tmp_path, body), "--json", str(out)]) == 1
    assert "does NOT converge" in capsys.readouterr().out
    nec = json.loads(out.read_text())["necessity"]
    assert nec["e_y"] == [1.0, pytest.approx(1.0)] and nec["converged"] is False
    assert main(["certify", write(tmp_path, body), "--no-necessity", "--json", str(out)]) == 1
    assert "necessity" not in json.loads(out.read_text())  # no null in a file


def test_certify_route_d_json(tmp_path, monkeypatch):
    import formation_verify.certification.routes as routes

    monkeypatch.setattr(routes, "REGISTRY", tuple(r for r in routes.REGISTRY if r.name not in ("torus", "torus-step")))
    cfg = write(tmp_path, KIN + '[reference]\nv0 = "1"\nw0 = "sin(t) + sin(sqrt(2)*t)"\n')
    out = tmp_path / "d.json"
    assert main(["certify", cfg, "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["conservative"] is True and "pe-bound" in data["route"]
    assert main(["check", str(out)]) == 0


@pytest.mark.parametrize("argv_of", [
    lambda d: ["certify", "--json", str(d / "missing" / "c.json")],
    lambda d: ["certify", "--json", str(d)],
    lambda d: ["certify", "--pe-curve", str(d / "missing" / "mu.png")],
    lambda d: ["certify", "--model", "kinematic", "--pe-curve", str(d)],
    lambda d: ["sweep", "--png", str(d / "missing" / "s.png")],
    lambda d: ["sweep", "--png", str(d)],
    lambda d: ["certify", "--json", str(d / "ro" / "c.json")],
])
def test_output_paths_validated_before_any_computation(tmp_path, capsys, monkeypatch, argv_of):
    import os

    import formation_verify.certification as cert_pkg
    import formation_verify.certification.sweep as sweep_mod

    def forbidden(*a, **k):
        raise AssertionError("computed before validating the output path")

    monkeypatch.setattr(cert_pkg, "certify", forbidden)
    monkeypatch.setattr(sweep_mod, "sweep", forbidden)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        argv = argv_of(tmp_path)
        if str(ro) in " ".join(argv) and os.access(ro, os.W_OK):
            pytest.skip("running as a user who can write anywhere (root): no unwritable folder to test")
        capsys.readouterr()
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err
    finally:
        ro.chmod(0o700)


def test_check_reports_malformed_file_in_one_line(tmp_path, capsys):
    p = tmp_path / "x.json"
    p.write_text(json.dumps({"format": "formation-verify-certificate/2", "certified": True, "per_robot": "x"}))
    assert main(["check", str(p)]) == 1
    out = capsys.readouterr().out
    assert out.count("\n") == 1 and out.startswith("REJECTED")
    p.write_text("[1, 2")
    assert main(["check", str(p)]) == 2
