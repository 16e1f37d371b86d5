"""Gain tolerances (issue 13 item 2): the paper's gains certified within +-10 %, both models.

Falsification beside the bound: gains drawn inside the +-10 % boxes (corners and random points,
every robot on its own) must have a true closed-loop rate -- from the eigenvalues of the paper's
matrices (20)/(32), (17b)/(30) typed here independently -- at least the certified tolerant rate.
"""
from __future__ import annotations

import copy
import itertools
import json
from fractions import Fraction

import numpy as np
import pytest

from formation_verify.certification import Certificate, recheck
from formation_verify.cli import main

PAPER = {
    "kinematic": 'model = "kinematic"\nrobots = 5\n[reference]\nv0 = "15"\nw0 = "3"\n[gains]\nc1 = 2\nc2 = 5\n',
    "dynamic": 'model = "dynamic"\nrobots = 5\n[reference]\nv0 = "15"\nw0 = "3"\n'
               '[gains]\nc3 = [12, 17, 17, 17, 17]\nc4 = 5\nc5 = 10\nc6 = 10\n',
}


def _rate(A):
    return float(-np.max(np.linalg.eigvals(np.asarray(A, float)).real))


def true_rate(model, g, w0=3.0):
    if model == "kinematic":
        l1, l2 = _rate([[-g["c2"], w0], [-w0, 0]]), g["c1"]
    else:
        l1 = _rate([[0, -1, w0], [g["c3"], -g["c4"], 0], [-w0, 0, 0]])
        l2 = _rate([[0, -1], [g["c5"], -g["c6"]]])
    return min(l1, l2, 0.95 * max(l1, l2))


@pytest.fixture(scope="module", params=["kinematic", "dynamic"])
def tolerant(request, tmp_path_factory):
    d = tmp_path_factory.mktemp(request.param)
    cfg = d / "cfg.toml"
    cfg.write_text(PAPER[request.param] + "[certify]\ngain_tolerance = 0.1\n")
    out = d / "cert.json"
    assert main(["certify", str(cfg), "--json", str(out)]) == 0
    return request.param, json.loads(out.read_text()), out


def test_certified_and_checked(tolerant, capsys):
    model, data, path = tolerant
    tol = data["tolerance"]
    assert tol["gain_tolerance"] == "1/10"
    assert data["hypotheses"][-1]["name"] == "gain tolerance" and data["hypotheses"][-1]["verdict"] == "verified"
    assert Fraction(tol["closed_loop_rate"]) > 0
    assert main(["check", str(path)]) == 0
    assert "VALID" in capsys.readouterr().out
    print(f"{model}: nominal closed-loop rate {data['closed_loop_rate']:.6g}, "
          f"+-10 % tolerant rate {float(Fraction(tol['closed_loop_rate'])):.6g}")


def test_no_gain_in_the_boxes_beats_the_certified_rate(tolerant):
    model, data, _ = tolerant
    tol = data["tolerance"]
    rng = np.random.default_rng(0)
    for i, box_id in enumerate(tol["per_robot"]):
        box = {k: (float(Fraction(lo)), float(Fraction(hi))) for k, (lo, hi) in tol["boxes"][box_id]["gains"].items()}
        # the box is exactly +-10 % of robot i's configured gains
        for k, (lo, hi) in box.items():
            g = float(Fraction(data["gains"][k][i]))
            assert abs(lo - 0.9 * g) < 1e-12 and abs(hi - 1.1 * g) < 1e-12
        names = sorted(box)
        points = [dict(zip(names, c)) for c in itertools.product(*[box[n] for n in names])]
        points += [{n: rng.uniform(*box[n]) for n in names} for _ in range(200)]
        worst = min(true_rate(model, p) for p in points)
        assert worst >= float(Fraction(tol["boxes"][box_id]["rate"])) - 1e-12
        assert worst >= float(Fraction(tol["closed_loop_rate"])) - 1e-12


def _check(data):
    return recheck(Certificate.from_json(data))


def test_forged_tolerance_rejected(tolerant):
    model, data, _ = tolerant
    tol = data["tolerance"]
    box = next(iter(tol["boxes"]))

    def forged(fn):
        bad = copy.deepcopy(data)
        fn(bad["tolerance"])
        return _check(bad)

    assert forged(lambda t: None).ok
    # a larger tolerance than the boxes certify: the recomputed boxes differ
    assert not forged(lambda t: t.__setitem__("gain_tolerance", "1/5")).ok
    # the rate edited up (formation and box), a P entry changed, a subsystem rate raised
    assert not forged(lambda t: t.__setitem__("closed_loop_rate", str(Fraction(t["closed_loop_rate"]) * 2))).ok
    assert not forged(lambda t: t["boxes"][box].__setitem__("rate", str(Fraction(t["boxes"][box]["rate"]) + 1))).ok
    assert not forged(lambda t: t["boxes"][box]["nominal"]["P"][0].__setitem__(0, "1/1000")).ok
    assert not forged(lambda t: t["boxes"][box]["heading"].__setitem__("rate", "50")).ok
    # a widened box
    name = next(iter(t for t in tol["boxes"][box]["gains"]))
    assert not forged(lambda t: t["boxes"][box]["gains"][name].__setitem__(0, "1/2")).ok
    # the tolerance section dropped while the hypothesis stays
    bad = copy.deepcopy(data)
    del bad["tolerance"]
    assert not _check(bad).ok
    if len(tol["boxes"]) > 1:  # dynamic: robot 1 (c3 = 12) re-pointed at the box of c3 = 17
        assert not forged(lambda t: t["per_robot"].__setitem__(0, "box-2")).ok


@pytest.mark.parametrize("value", ["1.5", "0", "-0.1", '"abc"', "true"])
def test_bad_tolerance_is_exit_2(tmp_path, capsys, value):
    cfg = tmp_path / "c.toml"
    cfg.write_text(PAPER["kinematic"] + f"[certify]\ngain_tolerance = {value}\n")
    assert main(["certify", str(cfg), "--json", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err
    assert "certify.gain_tolerance" in err and err.count("\n") == 1
    assert not (tmp_path / "x.json").exists()


def test_tolerance_without_interval_enclosure_is_not_certified(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('model = "kinematic"\nrobots = 1\n[reference]\nv0 = "1"\nw0 = "3*sin(t)"\n[gains]\nc1 = 2\nc2 = 4\n'
                   "[certify]\ngain_tolerance = 0.1\n")
    assert main(["certify", str(cfg)]) == 1
    assert "gain tolerance" in capsys.readouterr().out
