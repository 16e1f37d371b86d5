"""``tune`` (issue 13 item 4): gains for the best certified rate, within 5 % of the bound |w0|, limits respected.

The bound is computed here independently: the nominal rate of (20) for constant w0 is -max Re of the
roots of s^2 + c2 s + w0^2, whose product is w0^2, so it never exceeds |w0| (attained at c2 = 2 |w0|);
the closed-loop rate of the envelope is at most the nominal one.
"""
from __future__ import annotations

import json
from fractions import Fraction

import numpy as np
import pytest

from formation_verify.certification import certify
from formation_verify.cli import main
from formation_verify.spec import load_spec


def nominal_bound(w0: float = 3.0) -> float:
    c2 = np.linspace(0.01, 40, 40001)
    disc = c2 ** 2 - 4 * w0 ** 2
    rate = np.where(disc <= 0, c2 / 2, (c2 - np.sqrt(np.abs(disc))) / 2)
    return float(rate.max())


def test_paper_kinematic_reaches_the_bound_and_the_written_config_certifies(tmp_path, capsys):
    bound = nominal_bound()
    assert abs(bound - 3.0) < 1e-3
    out = tmp_path / "tuned.toml"
    assert main(["tune", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "wrote" in text
    cert = certify(load_spec(out))  # the written config, certified afresh
    assert cert.certified
    print(f"tuned kinematic rate {cert.closed_loop_rate:.6g} = {100 * cert.closed_loop_rate / bound:.2f} % of |w0| = 3")
    assert cert.closed_loop_rate >= 0.95 * bound
    assert cert.closed_loop_rate <= bound + 1e-9  # never above what is true
    saved = json.loads((tmp_path / "tuned.cert.json").read_text())
    assert saved["closed_loop_rate"] == pytest.approx(cert.closed_loop_rate)
    assert main(["check", str(tmp_path / "tuned.cert.json")]) == 0


def test_limits_are_respected(tmp_path, capsys):
    cfg = tmp_path / "k.toml"
    cfg.write_text('model = "kinematic"\nrobots = 2\n[reference]\nv0 = "15"\nw0 = "3"\n[gains]\nc1 = 2\nc2 = 5\n'
                   '[certify]\nball_radius = "1/1000"\n')
    out = tmp_path / "t.toml"
    assert main(["tune", str(cfg), "--limits", "v_max=20,w_max=6", "--out", str(out)]) == 0
    spec = load_spec(out)
    assert spec.extra["limits"] == {"v_max": "20", "w_max": "6"}  # the limits are part of the written config
    cert = certify(spec)
    assert cert.certified and cert.limits["holds_on_certified_ball"]
    assert Fraction(cert.limits["largest_ball"]) >= Fraction(1, 1000)
    for key, lim in (("v_max", 20), ("w_max", 6)):
        assert all(b <= lim for b in cert.limits["bounds"][key].values())
    assert cert.limits["search"]["violations"] == 0
    assert main(["check", str(tmp_path / "t.cert.json")]) == 0
    # tighter limits that no gain meets on that ball (v0 = 15 alone needs v_max >= 15): nothing written
    out2 = tmp_path / "none.toml"
    assert main(["tune", str(cfg), "--limits", "v_max=14", "--out", str(out2)]) == 1
    assert not out2.exists()


@pytest.mark.parametrize("argv", [
    lambda d: ["tune", "--out", str(d / "missing" / "t.toml")],
    lambda d: ["tune", "--out", str(d)],
    lambda d: ["tune", "--out", str(d / "t.toml"), "--cert", str(d / "missing" / "c.json")],
    lambda d: ["tune", "--out", str(d / "t.toml"), "--limits", "v_max"],
    lambda d: ["tune", "--out", str(d / "t.toml"), "--limits", "u1_max=3"],
    lambda d: ["tune", "--out", str(d / "t.toml"), "--limits", "v_max=-3"],
    lambda d: ["tune", "--out", str(d / "t.toml"), "--objective", "ball"],
    lambda d: ["tune", "--out", str(d / "t.toml"), "--objective", "speed"],
])
def test_bad_input_is_exit_2_before_any_work(tmp_path, capsys, monkeypatch, argv):
    import formation_verify.certification.tuning as tuning

    monkeypatch.setattr(tuning, "tune", lambda *a, **k: pytest.fail("computed before validating the input"))
    assert main(argv(tmp_path)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error" in err
    assert not (tmp_path / "t.toml").exists()


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_written_config_reloads_to_the_same_set_up(tmp_path, model):
    from formation_verify.spec import paper_spec, spec_from_dict
    from formation_verify.spec_toml import spec_to_toml

    base = paper_spec(model)
    extra = {"certify": {"ball_radius": "1/1000", "gain_tolerance": 0.1},
             "disturbance": {"seed": 3, "signals": [{"robot": 2, "channel": "v", "kind": "constant", "value": 0.5}]},
             "limits": {"v_max": "20"} if model == "kinematic" else {"u1_max": 50}}
    spec = spec_from_dict({"model": model, "robots": base.robots, "reference": base.reference.as_dict(),
                           "gains": {k: [str(v) for v in base.gains[k]] for k in base.gains.names},
                           "formation": {"leaders": list(base.formation.leaders),
                                         "offsets": [[str(x) for x in row] for row in base.formation.offsets]},
                           **extra})
    path = tmp_path / "s.toml"
    path.write_text(spec_to_toml(spec, "a header\nof two lines"))
    back = load_spec(path)
    assert (back.model, back.robots, back.reference, back.gains, back.formation) == \
           (spec.model, spec.robots, spec.reference, spec.gains, spec.formation)
    assert back.extra == spec.extra
