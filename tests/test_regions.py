"""Region certificates (issue 13 item 1): boxes of gains certified at once, against the eigenvalue formula.

Ground truth, independent of the certificates: for constant w0 the nominal subsystem (20) is
``A = [[-c2, w0], [-w0, 0]]`` (the paper's (20)), whose decay rate is ``-max Re`` of the roots of
``s^2 + c2 s + w0^2``; the heading subsystem (17b) is ``-c1``; the closed-loop rate the
envelope states is ``min(l1, l2, 0.95 max(l1, l2))``.
"""
from __future__ import annotations

import copy
import json
from fractions import Fraction

import numpy as np
import pytest
import sympy as sp
from scipy.optimize import brentq

from helpers import json_leaves
from formation_verify.certification import regions as R
from formation_verify.cli import main

W0, C1, TARGET = 3.0, 10.0, 2.0


def true_rate(c2: float, c1: float = C1, w0: float = W0) -> float:
    """The closed-loop rate from the eigenvalue formula (roots of s^2 + c2 s + w0^2), no solver."""
    disc = c2 * c2 - 4 * w0 * w0
    l1 = c2 / 2 if disc <= 0 else (c2 - np.sqrt(disc)) / 2
    return min(l1, c1, 0.95 * max(l1, c1))


def true_interval(target: float = TARGET) -> tuple[float, float]:
    """{c2 : true_rate(c2) >= target} = [a, b], from the formula by root finding on both sides of the peak."""
    peak = 2 * W0  # the rate c2/2 rises up to c2 = 2 w0, then (c2 - sqrt(c2^2 - 4 w0^2))/2 falls
    a = brentq(lambda c: true_rate(c) - target, 1e-6, peak)
    b = brentq(lambda c: true_rate(c) - target, peak, 100.0)
    return a, b


@pytest.fixture(scope="module")
def paper_regions():
    return R.cover("kinematic", {"v0": "15", "w0": "3"}, {"c1": 10}, {"c2": (1, 12)}, TARGET)


@pytest.fixture
def paper_data(paper_regions):
    """The regions file of ``paper_regions`` as read back from JSON text (a fresh dict per test: tests may edit it)."""
    return json.loads(json.dumps(paper_regions.to_json()))


def _f(text) -> float:
    return float(Fraction(text))


def test_boxes_inside_the_true_interval_and_cover_most_of_it(paper_regions):
    rs = paper_regions
    a, b = true_interval()
    assert abs(a - 4) < 1e-9 and abs(b - 6.5) < 1e-9  # the formula's own roots (c2 / 2 = 2; 52 = 8 c2)
    assert rs.boxes
    length = 0.0
    for box in rs.boxes:
        lo, hi = (Fraction(x) for x in box.gains["c2"])
        assert Fraction(4) <= lo < hi <= Fraction(13, 2), box.gains
        length += float(hi - lo)
        # every gain of the box, sampled: the true rate is at least the box's certified rate
        for c2 in np.linspace(float(lo), float(hi), 9):
            assert true_rate(c2) >= _f(box.rate) - 1e-12
        assert _f(box.rate) >= TARGET
    fraction = length / (b - a)
    print(f"covered fraction of the true feasible interval [{a:.4g}, {b:.4g}]: {fraction:.4f}")
    assert fraction >= 0.9
    # the stated covered fraction is of the domain [1, 12]
    assert abs(rs.covered_float - length / 11) < 1e-12
    assert R.recheck_regions(rs).holds


def test_regions_file_is_exact_text_and_every_leaf_is_declared(paper_data):
    data = paper_data
    assert data["format"] == R.FORMAT and data["model"] == "kinematic" and data["target_rate"] == "2"
    for box in data["boxes"]:
        for lo_hi in box["gains"].values():
            assert all(isinstance(x, str) and Fraction(x) == Fraction(x) for x in lo_hi)
        assert isinstance(box["rate"], str)

    undeclared = [p for p, _ in json_leaves(data) if R.field_of(p) is None]
    assert not undeclared


def _outcome(data) -> str:
    try:
        rs = R.regions_from_json(data)
    except R.MalformedCertificate:
        return "malformed"
    return "valid" if R.recheck_regions(rs).holds else "rejected"


def test_every_checked_leaf_perturbed_is_rejected(paper_data):
    data = paper_data
    accepted, tried = [], 0

    seen = set()
    for path, value in json_leaves(data):
        fld = R.field_of(path)
        pattern = ".".join("*" if isinstance(p, int) else str(p) for p in path)
        if fld.kind == "input" or (pattern, path[1] if len(path) > 1 else None) in seen:
            continue
        seen.add((pattern, path[1] if len(path) > 1 else None))
        q = Fraction(value) if isinstance(value, str) and value.lstrip("-").replace("/", "").isdigit() else None
        if q is None:
            news = [value + "x"]
        else:
            news = [str({"<=": 2 * q + 1, ">=": q / 2 - 1, "=": 2 * q + 1}[fld.sense])]
        for new in news:
            bad = copy.deepcopy(data)
            ref = bad
            for p in path[:-1]:
                ref = ref[p]
            ref[path[-1]] = new
            tried += 1
            if _outcome(bad) == "valid":
                accepted.append(f"{path}: {value!r:.30} -> {new!r:.30}")
    assert tried > 20
    assert not accepted, "forged leaves accepted:\n" + "\n".join(accepted)


def _lowest(data):
    return min(range(len(data["boxes"])), key=lambda k: Fraction(data["boxes"][k]["gains"]["c2"][0]))


def test_widened_box_rejected(paper_data):
    data = paper_data
    k = _lowest(data)
    box = data["boxes"][k]
    rate = Fraction(box["rate"])
    # far outside the feasible interval: true rate at c2 = 3.5 is 1.75 < target <= stated rate
    wide = copy.deepcopy(data)
    wide["boxes"][k]["gains"]["c2"][0] = "7/2"
    assert _outcome(wide) == "rejected"
    # just outside what is true: at c2 = 2 rate - 1/100 the true rate c2 / 2 is below the stated rate
    just = copy.deepcopy(data)
    just["boxes"][k]["gains"]["c2"][0] = str(2 * rate - Fraction(1, 100))
    assert Fraction(just["boxes"][k]["gains"]["c2"][0]) < Fraction(box["gains"]["c2"][0])
    assert _outcome(just) == "rejected"
    # the upper side of the highest box, past 6.5
    top = max(range(len(data["boxes"])), key=lambda j: Fraction(data["boxes"][j]["gains"]["c2"][1]))
    high = copy.deepcopy(data)
    high["boxes"][top]["gains"]["c2"][1] = "27/4"
    assert _outcome(high) == "rejected"
    # a narrower box is a weaker statement: accepted
    narrow = copy.deepcopy(data)
    lo, hi = (Fraction(x) for x in box["gains"]["c2"])
    narrow["boxes"][k]["gains"]["c2"] = [str(lo + (hi - lo) / 4), str(hi)]
    narrow["covered"] = "0"
    assert _outcome(narrow) == "valid"


def test_other_forgeries_rejected(paper_data):
    data = paper_data
    k = _lowest(data)

    def edited(fn):
        bad = copy.deepcopy(data)
        fn(bad)
        return _outcome(bad)

    # the box's rate raised above what its P certify
    assert edited(lambda d: d["boxes"][k].__setitem__("rate", str(Fraction(d["boxes"][k]["rate"]) + Fraction(1, 10)))) \
        == "rejected"
    # a subsystem rate raised
    assert edited(lambda d: d["boxes"][k]["nominal"].__setitem__("rate", "5/2")) == "rejected"
    # the target raised above the boxes' rates
    assert edited(lambda d: d.__setitem__("target_rate", "3")) == "rejected"
    # the covered fraction overstated
    assert edited(lambda d: d.__setitem__("covered", "1/2")) == "rejected"
    # a duplicated box (overlap) and a box outside the domain
    assert edited(lambda d: d["boxes"].append(copy.deepcopy(d["boxes"][k]))) == "rejected"
    assert edited(lambda d: d["domain"].__setitem__("c2", ["9/2", "12"])) == "rejected"
    # another fixed heading gain (c1 = 1: heading rate 1 < target) or another reference (w0 = 1)
    assert edited(lambda d: d["fixed"].__setitem__("c1", "1")) == "rejected"
    assert edited(lambda d: d["reference"].__setitem__("w0", "1")) == "rejected"
    # nominal and heading swapped, a missing key, a float where exact text is required
    assert edited(lambda d: d["boxes"][k].update(nominal=d["boxes"][k]["heading"], heading=d["boxes"][k]["nominal"])) \
        == "rejected"
    assert edited(lambda d: d["boxes"][k].pop("heading")) == "malformed"
    assert edited(lambda d: d["boxes"][k].__setitem__("rate", 2.5)) == "malformed"
    # an unchanged file is valid
    assert edited(lambda d: None) == "valid"


def test_multi_affinity_check_rejects_a_quadratic_gain_dependence(monkeypatch):
    c2 = sp.Symbol("c2")
    quad = (sp.Matrix([[-c2 ** 2, 0], [0, 0]]), sp.Matrix([[0, 1], [-1, 0]]), {"c2": c2})
    monkeypatch.setattr(R, "gain_dependence", lambda model, subsystem: quad)
    R.multi_affine.cache_clear()
    try:
        chk = R.multi_affine("kinematic", "nominal")
        assert not chk.holds and "not multi-affine" in chk.evidence
    finally:
        monkeypatch.undo()
        R.multi_affine.cache_clear()
    assert R.multi_affine("kinematic", "nominal").holds


def test_dynamic_two_gain_box_certified_and_checked():
    box = {"c3": (sp.Rational(11), sp.Rational(13)), "c4": (sp.Rational(9, 2), sp.Rational(11, 2))}
    fixed = {"c5": 10, "c6": 10}
    got = R.certify_box("dynamic", {k: (R.q_of(a), R.q_of(b)) for k, (a, b) in box.items()},
                        {k: str(v) for k, v in fixed.items()}, sp.Integer(3), (R.q_of(3), R.q_of(3)), 0.5)
    assert got is not None and _f(got.rate) >= 0.5
    # the true nominal rate at the four corners bounds the box's nominal rate
    for c3 in (11, 13):
        for c4 in (4.5, 5.5):
            A = np.array([[0, -1, 3], [c3, -c4, 0], [-3, 0, 0]], float)
            assert -np.max(np.linalg.eigvals(A).real) >= _f(got.nominal.rate)


def test_cli_sweep_regions_and_check(tmp_path, capsys):
    cfg = tmp_path / "k.toml"
    cfg.write_text('model = "kinematic"\nrobots = 3\n[reference]\nv0 = "15"\nw0 = "3"\n[gains]\nc1 = 10\nc2 = 5\n')
    out = tmp_path / "out"
    rc = main(["sweep", str(cfg), "--x", "c2=1:12:12", "--target", "2", "--regions", "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert (out / "regions.json").is_file() and (out / "regions.png").stat().st_size > 0
    assert main(["check", str(out / "regions.json")]) == 0
    assert "VALID" in capsys.readouterr().out
    data = json.loads((out / "regions.json").read_text())
    data["boxes"][_lowest(data)]["gains"]["c2"][0] = "7/2"
    bad = tmp_path / "wide.json"
    bad.write_text(json.dumps(data))
    assert main(["check", str(bad)]) == 1
    assert "REJECTED" in capsys.readouterr().out
    data["boxes"][0]["rate"] = 7
    bad.write_text(json.dumps(data))
    assert main(["check", str(bad)]) == 1
    data["reference"]["w0"] = "__import__('os')"
    bad.write_text(json.dumps(data))
    assert main(["check", str(bad)]) in (1, 2)


@pytest.mark.parametrize("argv", [
    lambda d: ["sweep", "--x", "c2=1:12:4", "--target", "2", "--regions"],                      # no --out
    lambda d: ["sweep", "--x", "c2=1:12:4", "--target", "2", "--regions", "--out", str(d / "f.txt")],  # a file
    lambda d: ["sweep", "--x", "c2=1:12:4", "--target", "2", "--regions", "--out", str(d / "no" / "x")],
    lambda d: ["sweep", "--x", "c2=1:12:4", "--target", "0", "--regions", "--out", str(d / "o")],
    lambda d: ["sweep", "--x", "c9=1:12:4", "--target", "2", "--regions", "--out", str(d / "o")],
    lambda d: ["sweep", "--target", "2", "--regions", "--out", str(d / "o")],                    # no --x
])
def test_bad_input_is_exit_2_before_any_work(tmp_path, capsys, monkeypatch, argv):
    (tmp_path / "f.txt").write_text("x")
    monkeypatch.setattr(R, "cover", lambda *a, **k: pytest.fail("computed before validating the input"))
    assert main(argv(tmp_path)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error" in err
    assert not (tmp_path / "o").exists()


def test_reference_without_enclosure_is_refused(tmp_path, capsys):
    cfg = tmp_path / "p.toml"
    cfg.write_text('model = "kinematic"\nrobots = 1\n[reference]\nv0 = "1"\nw0 = "3*sin(t)"\n[gains]\nc1 = 10\nc2 = 5\n')
    rc = main(["sweep", str(cfg), "--x", "c2=1:12:4", "--target", "1", "--regions", "--out", str(tmp_path / "o")])
    assert rc == 1
    assert "no exact interval enclosure" in capsys.readouterr().out
    assert not (tmp_path / "o").exists()
