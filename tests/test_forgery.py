"""`check` against forged certificates: the forgeries of issue 8, and every field of real files perturbed.

A certificate file is user input.  `check` recomputes every field from the file's exact data
(tree, gains, reference, Lyapunov certificates) by the functions `certify` uses, and the
schema (``certificate.SCHEMA``) says, for every leaf, whether it is an input, checked proof data,
recomputed (with the direction in which a value is *stronger*), structural, or informational.
The automated test walks every leaf, list and id reference of real files and perturbs them.
"""
from __future__ import annotations

import copy
import json
import re
from fractions import Fraction

import pytest
import sympy as sp
from dataclasses import replace

from helpers import json_nodes
from formation_verify.certification import Certificate, CertifyOptions, certify, options_from_spec, recheck
from formation_verify.certification.certificate import (NO_USEFUL_TRANSIENT, SCHEMA, MalformedCertificate,
                                                        certificates_from_json, field_of, verdict_statements)
from formation_verify.cli import main
from formation_verify.errors import SpecError
from formation_verify.spec import paper_spec, spec_from_dict


def _kin(c2=5, w0="3", robots=2, v0="15"):
    return spec_from_dict({"model": "kinematic", "robots": robots, "gains": {"c1": 2, "c2": c2},
                           "reference": {"v0": v0, "w0": w0}})


@pytest.fixture(scope="module")
def files():
    """Real certificate files: both paper set-ups, a periodic reference (with the mu(T) curve), route (d).

    The periodic one is made on route (c)'s coarsest grid (N = 512; c2 = 4 keeps it out of the
    selection cache of other tests) so that re-checking its perturbations stays fast.
    """
    import formation_verify.certification.routes as routes
    import formation_verify.certification.routes.periodic as periodic

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(periodic, "PERIODIC_GRIDS", (512,))
        per = certify(_kin(c2=4, v0="1", w0="3*sin(t)"), pe_curve=True)
    assert len(per.lyapunov["nominal-1"].nodes) == 512
    # route (d) as the fallback it is without route (e): a torus file (49k node matrices, its check
    # ~15 s) is far too large to re-check once per perturbed field; tests/test_torus.py breaks it instead
    with routes.without("torus-step", "torus"):
        pe_bound = certify(_kin(v0="1", w0="sin(t) + sin(sqrt(2)*t)"))
    assert {c.route for c in pe_bound.lyapunov.values()} >= {"pe-bound"}
    one = _kin(robots=1)
    sampled = certify(one, replace(options_from_spec(one), sample_time=sp.Rational(1, 10)))
    assert sampled.sampled is not None and sampled.sampled.certificates
    # [certify] gain_tolerance and [limits] (issue 13): two robots with different gains, so two boxes
    tolerant = spec_from_dict({"model": "kinematic", "robots": 2, "gains": {"c1": [2, 3], "c2": 5},
                               "reference": {"v0": "15", "w0": "3"}, "limits": {"v_max": 20, "w_max": 6},
                               "certify": {"gain_tolerance": "1/10", "ball_radius": "1/1000"}})
    out = {"kinematic": certify(paper_spec("kinematic")), "dynamic": certify(paper_spec("dynamic")),
           "periodic": per, "pe-bound": pe_bound, "sampled": sampled, "tolerance": certify(tolerant)}
    for name, c in out.items():
        assert c.certified, (name, c.reason)
    return {name: json.loads(json.dumps(c.to_json())) for name, c in out.items()}


def outcome(data) -> str:
    """'valid', 'rejected' (exit 1) or 'bad-input' (exit 2); any other exception fails the test."""
    try:
        certs = certificates_from_json(data)
    except MalformedCertificate:
        return "rejected"
    except SpecError:
        return "bad-input"
    for c in certs:
        try:
            r = recheck(c)
        except SpecError:
            return "bad-input"
        if not r.ok:
            assert r.reason and "\n" not in r.reason
            return "rejected"
    return "valid"


def test_real_files_are_valid_and_have_no_null_or_inf(files):
    for name, data in files.items():
        text = json.dumps(data, allow_nan=False)  # raises on inf / nan
        assert "null" not in text, name
        assert outcome(data) == "valid", name


# -- the forgeries measured in issue 8 -----------------------------------------------------------------


def test_repointed_nominal_at_heading_certificate_c2_20():
    """kinematic c2 = 20, w0 = 3: robot 2's nominal id pointed at the heading certificate (rate c1 = 2, valid on
    its own) gave rate 1.9 against a truth of 0.46."""
    cert = certify(_kin(c2=20))
    data = json.loads(json.dumps(cert.to_json()))
    assert cert.closed_loop_rate < 0.5
    bad = copy.deepcopy(data)
    for r in bad["per_robot"]:
        r["nominal"] = "heading-1"
        r["nominal_rate"] = r["closed_loop_rate"] = 1.9
    bad["nominal_rate"] = bad["closed_loop_rate"] = 1.9
    overshoot = None if bad["overshoot"] == NO_USEFUL_TRANSIENT else bad["overshoot"]
    bad["verdict"] = verdict_statements(1.9, overshoot, bad["ball_radius"])  # a consistent forgery
    Certificate.from_json(bad)  # reads (the forgery is not caught by its form)
    assert outcome(bad) == "rejected"
    r = recheck(Certificate.from_json(bad))
    assert "heading" in r.reason
    # re-pointing alone (the rates left as they were) is rejected as well
    bad = copy.deepcopy(data)
    bad["per_robot"][1]["nominal"] = "heading-1"
    assert outcome(bad) == "rejected"


def test_dynamic_paper_robot_1_repointed(files):
    """Robot 1 (c3 = 12) pointed at robot 2's nominal certificate (c3 = 17): 1.068 accepted before, truth 1.0."""
    data = files["dynamic"]
    assert data["per_robot"][0]["nominal"] == "nominal-1" and data["per_robot"][1]["nominal"] == "nominal-2"
    bad = copy.deepcopy(data)
    bad["per_robot"][0]["nominal"] = "nominal-2"
    assert outcome(bad) == "rejected"
    assert "other gains" in recheck(Certificate.from_json(bad)).reason
    bad = copy.deepcopy(data)
    bad["per_robot"][0]["heading"] = "nominal-1"
    assert outcome(bad) == "rejected"


def test_duplicated_per_robot_entry(files):
    data = files["kinematic"]
    bad = copy.deepcopy(data)
    bad["per_robot"].insert(3, copy.deepcopy(bad["per_robot"][3]))
    last = bad["per_robot"][-1]
    last.update(closed_loop_rate=50.0, nominal_rate=50.0, heading_rate=50.0, overshoot=1.0, log10_overshoot=0.0,
                x1_sup=1.0)
    assert outcome(bad) == "rejected"
    assert "robots 1..5" in recheck(Certificate.from_json(bad)).reason


@pytest.mark.parametrize("edit", [
    lambda d: d["per_robot"][0].__setitem__("robot", "one"),
    lambda d: d["per_robot"][0].__setitem__("robot", 7),
    lambda d: d["per_robot"][0].__setitem__("nominal", "nominal-9"),
    lambda d: d["lyapunov"].__setitem__("nominal-9", d["lyapunov"].pop("nominal-1")),
    lambda d: d["hypotheses"][0].__setitem__("name", "gains pozitive"),
    lambda d: d.__setitem__("per_robot", {"1": d["per_robot"][0]}),
    lambda d: d["per_robot"].__setitem__(0, "robot 1"),
    lambda d: d.__setitem__("lyapunov", []),
    lambda d: d.__setitem__("gains", {"c1": "2"}),
    lambda d: d["composition"].__setitem__("leaders", [0, 0, 1, 2, 3]),
    lambda d: d["composition"].__setitem__("leaders", [2, 1, 2, 3, 4]),
])
def test_relabelled_or_mistyped_entries_never_crash(files, edit, tmp_path, capsys):
    bad = copy.deepcopy(files["kinematic"])
    edit(bad)
    assert outcome(bad) == "rejected"
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(bad))
    capsys.readouterr()
    assert main(["check", str(path)]) == 1
    out = capsys.readouterr().out
    assert "REJECTED" in out and "Traceback" not in out


def test_robustness_bound_and_disturbance_size(files):
    data = files["kinematic"]
    assert data["robustness"]["ultimate_bounds"]["2"] > 0.1
    bad = copy.deepcopy(data)
    bad["robustness"]["ultimate_bounds"]["2"] = 0.001
    bad["per_robot"][1]["ultimate_bound"] = 0.001
    assert outcome(bad) == "rejected"
    bad = copy.deepcopy(data)
    bad["robustness"]["bound"] = 5.0
    assert outcome(bad) == "rejected"
    assert "ultimate" in recheck(Certificate.from_json(bad)).reason


@pytest.mark.parametrize("name", ["kinematic", "dynamic", "periodic"])
def test_tight_robustness_bound_edited(files, name):
    """The tight bound (impulse-l1 for a constant w0, lyapunov for the periodic one) is recomputed by `check`:
    1 % below it is rejected, 1 % above (weaker) accepted; the method, channel and an unaffected robot's 0 too."""
    data = files[name]
    rb = data["robustness"]
    q = str(rb["robot"])
    assert rb["method"][q] == ("lyapunov" if name == "periodic" else "impulse-l1")
    for factor, want in ((0.99, "rejected"), (1.01, "valid")):
        bad = copy.deepcopy(data)
        bad["robustness"]["ultimate_bounds"][q] = rb["ultimate_bounds"][q] * factor
        bad["per_robot"][int(q) - 1]["ultimate_bound"] = rb["ultimate_bounds"][q] * factor
        assert outcome(bad) == want, factor
    for path, value in ((("robustness", "method", q), "lyapunov" if name != "periodic" else "impulse-l1"),
                        (("robustness", "channel"), "angular velocity"),
                        (("robustness", "method", "1"), "impulse-l1")):
        bad = copy.deepcopy(data)
        _set(bad, path, value)
        assert outcome(bad) == "rejected", path
    if data["robots"] > 2:  # robot 1 is not a follower of q = 2: its ultimate bound is recomputed as 0
        assert rb["ultimate_bounds"]["1"] == 0.0


def test_weaker_statements_are_accepted(files):
    """No stronger than the recomputed value: a smaller rate or a larger K still holds."""
    data = files["kinematic"]
    ok = copy.deepcopy(data)
    ok["per_robot"][0]["closed_loop_rate"] = 1.0
    ok["per_robot"][0]["overshoot"] = data["per_robot"][0]["overshoot"] * 10
    ok["per_robot"][0]["log10_overshoot"] += 1
    assert outcome(ok) == "valid"
    ok = copy.deepcopy(data)
    del ok["per_robot"][0]["log10_overshoot"], ok["per_robot"][0]["x1_sup"]
    ok["per_robot"][0]["overshoot"] = NO_USEFUL_TRANSIENT
    assert outcome(ok) == "valid"


def test_not_useful_K_stated_as_a_number_is_rejected():
    # on a ball of radius 20 the far robots' K exceed TRANSIENT_K_MAX: the file says "no useful transient bound"
    cert = certify(paper_spec("dynamic"), CertifyOptions(ball_radius=sp.Integer(20)))
    data = json.loads(json.dumps(cert.to_json()))
    assert data["per_robot"][4]["overshoot"] == NO_USEFUL_TRANSIENT
    bad = copy.deepcopy(data)
    bad["per_robot"][4].update(overshoot=10.0, log10_overshoot=1.0, x1_sup=10.0)
    assert outcome(bad) == "rejected"


# -- the automated per-field perturbation ------------------------------------------------------------------


def _pattern(path):
    """The schema-like pattern of a concrete path (indices and map keys of id-keyed tables as *)."""
    out = []
    for k, p in enumerate(path):
        if isinstance(p, int) or (k > 0 and path[k - 1] in ("lyapunov", "om", "nu", "ultimate_bounds", "method")):
            out.append("*")
        else:
            out.append(str(p))
    return ".".join(out)


def _sample(data, per_pattern=2):
    """Concrete paths: every pattern at least once (first and last instance), long matrices sampled."""
    seen: dict[str, list] = {}
    for path, value in json_nodes(data):
        seen.setdefault(_pattern(path), []).append((path, value))
    for pat, items in seen.items():
        pick = [items[0]] + ([items[-1]] if len(items) > 1 and per_pattern > 1 else [])
        yield pat, pick


def _get(data, path):
    for p in path:
        data = data[p]
    return data


def _set(data, path, value):
    _get(data, path[:-1])[path[-1]] = value


def _number_text(v):
    try:
        return Fraction(v)
    except (ValueError, TypeError, ZeroDivisionError):
        return None


def _perturbations(value, fld):
    """(label, new value, must be rejected) for one leaf, from its schema field."""
    sense = fld.sense
    out = []
    if isinstance(value, bool):
        out.append(("flipped", not value, True))
    elif isinstance(value, (int, float)):
        stronger = {"<=": value * 1.5 + 1, ">=": value * 0.5 - 1, "=": value + 1}[sense]
        out.append(("stronger", type(value)(stronger) if isinstance(value, int) else stronger, True))
        if sense == "=":
            out.append(("different", -value - 2, True))
    elif isinstance(value, str):
        q = _number_text(value)
        if q is not None:
            stronger = {"<=": q * 2 + 1, ">=": q / 2 - 1, "=": q * 2 + 1}[sense]
            out.append(("stronger", str(stronger), True))
            if sense == "=":
                out.append(("negated", str(-q - 1), True))
        elif sense in ("<=", ">="):
            out.append(("stronger", f"2*({value}) + 1" if sense == "<=" else f"({value})/2 - 1", True))
        out.append(("relabelled", value + "x" if value else "x", True))
    return out


def _must_reject(fld, label):
    if fld.kind == "informational":
        return False
    if fld.kind == "input":  # a changed input is another set-up: rejected unless every field still holds
        return None
    return True


@pytest.mark.parametrize("name", ["kinematic", "dynamic", "periodic", "pe-bound", "sampled", "tolerance"])
def test_every_field_perturbed(files, name):
    data = files[name]
    undeclared, accepted = [], []
    checked = 0
    for pat, items in _sample(data):
        for path, value in items:
            if not path:
                continue
            fld = field_of(path)
            if isinstance(value, (dict, list)):
                if fld is not None and fld.kind == "informational":
                    continue
                variants = []
                if isinstance(value, list) and value:
                    variants += [("dropped last", value[:-1]), ("duplicated first", [value[0]] + value)]
                    if len(value) > 1 and value[::-1] != value:
                        variants.append(("reordered", value[::-1]))
                if isinstance(value, dict) and value:
                    k0 = next(iter(value))
                    sub = {k: v for k, v in value.items() if k != k0}
                    if not (field_of(path + (k0,)) is not None and field_of(path + (k0,)).kind == "informational"):
                        variants.append((f"dropped key {k0}", sub))
                    variants.append(("unknown key", {**value, "forged": 1}))
                for label, new in variants:
                    bad = copy.deepcopy(data)
                    _set(bad, path, new)
                    got = outcome(bad)
                    checked += 1
                    if got == "valid":
                        accepted.append(f"{'.'.join(map(str, path))}: {label}")
                continue
            if fld is None:
                undeclared.append(pat)
                continue
            for label, new, _ in _perturbations(value, fld):
                bad = copy.deepcopy(data)
                _set(bad, path, new)
                got = outcome(bad)
                checked += 1
                want = _must_reject(fld, label)
                if want is True and got == "valid":
                    accepted.append(f"{'.'.join(map(str, path))}: {label} {value!r:.30} -> {new!r:.30}")
                if want is False:
                    assert got == "valid", f"informational {path} changed: {got}"
    assert not undeclared, f"fields not declared in certificate.SCHEMA: {sorted(set(undeclared))}"
    assert not accepted, f"{name}: forged fields accepted by check:\n" + "\n".join(accepted)
    assert checked > 50


@pytest.mark.parametrize("name", ["kinematic", "dynamic"])
def test_every_id_reference_repointed(files, name):
    data = files[name]
    ids = list(data["lyapunov"])
    for i, r in enumerate(data["per_robot"]):
        for sub in ("nominal", "heading"):
            for other in ids:
                if other == r[sub]:
                    continue
                bad = copy.deepcopy(data)
                bad["per_robot"][i][sub] = other
                assert outcome(bad) == "rejected", (name, i, sub, other)


def test_invalid_inputs_rejected(files):
    data = files["kinematic"]
    for path, value, want in [(("gains", "c2", 0), "-5", "rejected"), (("gains", "c2", 0), "sqrt(2)", "rejected"),
                              (("ball_radius",), "-1", "rejected"), (("ball_radius",), "abc", "rejected"),
                              (("reference", "v0"), "t", "rejected"), (("reference", "w0"), "0", "rejected"),
                              (("robustness", "robot"), 9, "rejected"), (("robustness", "bound"), -1, "rejected"),
                              (("margins", "target_rate"), 3.0, "rejected"), (("model",), "unicycle", "rejected"),
                              (("reference", "w0"), "__import__('os')", "bad-input")]:
        bad = copy.deepcopy(data)
        _set(bad, path, value)
        assert outcome(bad) == want, (path, value)


def test_schema_patterns_are_well_formed():
    kinds = {"input", "checked", "recomputed", "structural", "informational"}
    for pat, fld in SCHEMA.items():
        assert fld.kind in kinds and fld.sense in ("=", "<=", ">="), pat
        assert re.fullmatch(r"[A-Za-z0-9_*]+(\.[A-Za-z0-9_*]+)*", pat), pat


def test_wrong_types_anywhere_never_crash(files):
    """Seeded: replace random nodes of a real file by values of the wrong type; never a traceback.

    (A number put into a rate or bound field may be a weaker, true statement: not asserted.)"""
    import random

    rng = random.Random(8)
    data = files["kinematic"]
    paths = [p for p, _ in json_nodes(data) if p]
    junk = [None, [], {}, "x", 1e308, -1, True, [1, 2], {"a": 1}, float("nan")]
    for _ in range(150):
        bad = copy.deepcopy(data)
        path = rng.choice(paths)
        new = rng.choice(junk)
        old = _get(data, path)
        if type(old) is type(new) and old == new:
            continue  # not a change (e.g. True put where True already was)
        _set(bad, path, new)
        got = outcome(json.loads(json.dumps(bad)))
        fld = field_of(path)
        weaker_number = fld is not None and fld.sense != "=" and isinstance(new, (int, float)) and new == new
        if fld is not None and fld.kind not in ("informational", "input") and not weaker_number:
            assert got != "valid", (path, new)
