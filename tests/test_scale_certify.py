"""certify / check at scale (issue 14): what was made linear must stay sound.

* ``arith.float_upper`` (the envelope's float upper bounds, now independent of the magnitude of
  the ball) is above the exact upper endpoint of every ball, and ``inf`` only past the floats;
* robots with equal exact gains share one certificate per subsystem, at any chain length;
* sharing opens no forgery hole: ``check`` tests that a certificate belongs to a robot once per
  (subsystem, id, exact gains), so a robot whose gains differ from the robots that already
  passed with that id is tested anew and rejected;
* ``field_of`` looks keys that no schema pattern names up as ``*``: the same answer as the full
  scan for every leaf of real files;
* the spec's memoized constant parser gives parse_constant's values and its keyed errors.
"""
from __future__ import annotations

import copy
import json
import math
import random
from fractions import Fraction

import flint
import pytest

from helpers import json_nodes
from formation_verify.arith import ball_bounds, float_upper
from formation_verify.certification import Certificate, certify, recheck
from formation_verify.certification import certificate as certmod
from formation_verify.certification.certificate import field_of
from formation_verify.errors import SpecError
from formation_verify.expr import parse_constant
from formation_verify.spec import chain_spec, spec_from_dict

CHAIN = 40


def _exact(q: flint.fmpq) -> Fraction:
    return Fraction(int(q.p), int(q.q))


def _kin_chain(n: int, c2=None) -> object:
    gains = {"c1": 2, "c2": 5 if c2 is None else c2}
    return spec_from_dict({"model": "kinematic", "robots": n, "gains": gains,
                           "reference": {"v0": "15", "w0": "3"}})


@pytest.fixture(scope="module")
def chains():
    """Certificate files (JSON) of chains: kinematic and dynamic (paper gains), and a kinematic chain
    whose last robot has c2 = 6 (so the file holds a second nominal certificate)."""
    last_differs = [5] * (CHAIN - 1) + [6]
    out = {"kinematic": certify(chain_spec(CHAIN, "kinematic")), "dynamic": certify(chain_spec(CHAIN, "dynamic")),
           "last-differs": certify(_kin_chain(CHAIN, c2=last_differs))}
    for name, c in out.items():
        assert c.certified, (name, c.reason)
    return {name: json.loads(json.dumps(c.to_json())) for name, c in out.items()}


def outcome(data) -> tuple[bool, str | None]:
    r = recheck(Certificate.from_json(data))
    return r.ok, r.reason


# -- float_upper ---------------------------------------------------------------------------------


def test_float_upper_is_above_the_exact_endpoint():
    rng = random.Random(14)
    for _ in range(2000):
        e = rng.randint(-1100, 1100)
        mid = flint.arb(rng.choice([-1, 1]) * rng.randint(1, 2**60)) * flint.arb(2) ** (e - 60)
        x = mid * flint.arb(1, rng.choice([0, 2.0**-60, 2.0**-20, 0.5]))  # relative radius 0 .. 1/2
        got = float_upper(x)
        hi = _exact(ball_bounds(x)[1])
        if math.isinf(got):
            assert got > 0 and hi >= Fraction(2) ** 1023, x  # inf only past (about) the largest float
            continue
        assert Fraction(got) >= hi, (x, got)
        # and tight: no more than a few floats above (a bound of inf or 1e308 would pass the line above)
        if Fraction(2) ** -1000 < abs(hi) < Fraction(2) ** 1000:
            assert abs(Fraction(got) - hi) <= abs(hi) * Fraction(2) ** -50, (x, got)


@pytest.mark.parametrize("x, want", [
    (flint.arb(3) ** 10**6, math.inf),                       # e^(10^6): no million-bit rational is formed
    (flint.arb(2) ** 1024, math.inf),
    (-(flint.arb(2) ** 2000), -1.7976931348623157e308),      # below every float: the most negative one is above
    (flint.arb(0), 0.0),
    (flint.arb("nan"), math.inf),
])
def test_float_upper_at_the_edges(x, want):
    assert float_upper(x) == want


def test_float_upper_of_a_tiny_positive_ball_is_positive():
    x = flint.arb(2) ** -3000
    assert 0 < float_upper(x) <= 2.0**-1021
    assert float_upper(-x) == 0.0


# -- sharing ---------------------------------------------------------------------------------------


def test_equal_gains_share_one_certificate_per_subsystem_at_any_length(chains):
    short = certify(chain_spec(3, "kinematic"))
    kin = chains["kinematic"]
    assert sorted(kin["lyapunov"]) == sorted(short.to_json()["lyapunov"]) == ["heading-1", "nominal-1"]
    assert kin["lyapunov"] == short.to_json()["lyapunov"]
    assert {(r["nominal"], r["heading"]) for r in kin["per_robot"]} == {("nominal-1", "heading-1")}
    dyn = chains["dynamic"]  # the paper's dynamic gains: c3 = 12 for robot 1, 17 for the others
    assert sorted(dyn["lyapunov"]) == ["heading-1", "nominal-1", "nominal-2"]
    assert [r["nominal"] for r in dyn["per_robot"]] == ["nominal-1"] + ["nominal-2"] * (CHAIN - 1)
    for name, data in chains.items():
        assert outcome(data) == (True, None), name


def test_a_robot_with_other_gains_cannot_reuse_an_id_that_earlier_robots_passed_with(chains):
    """The hole sharing could open: robots 1..39 pass with nominal-1 (c2 = 5); robot 40 (c2 = 6) pointed at
    nominal-1 as well must be rejected, although (nominal, nominal-1) was already accepted 39 times."""
    data = chains["last-differs"]
    assert data["per_robot"][-1]["nominal"] == "nominal-2" and data["gains"]["c2"][-1] == "6"
    bad = copy.deepcopy(data)
    bad["per_robot"][-1]["nominal"] = "nominal-1"
    del bad["lyapunov"]["nominal-2"]
    ok, reason = outcome(bad)
    assert not ok and f"robot {CHAIN}" in reason and "other gains" in reason, reason
    # the same with nominal-2 kept in the file (then also: a certificate used by no robot)
    bad = copy.deepcopy(data)
    bad["per_robot"][-1]["nominal"] = "nominal-1"
    ok, reason = outcome(bad)
    assert not ok and f"robot {CHAIN}" in reason, reason


@pytest.mark.parametrize("robot", [2, CHAIN // 2, CHAIN])
def test_changing_one_robots_gain_in_a_shared_file_is_rejected_at_that_robot(chains, robot):
    bad = copy.deepcopy(chains["kinematic"])
    bad["gains"]["c2"][robot - 1] = "6"  # nominal-1 is a certificate for c2 = 5
    ok, reason = outcome(bad)
    assert not ok and f"robot {robot}:" in reason and "other gains" in reason, reason
    bad = copy.deepcopy(chains["dynamic"])
    bad["per_robot"][robot - 1]["nominal"] = "nominal-1"  # robot 1's (c3 = 12) certificate
    ok, reason = outcome(bad)
    assert not ok and f"robot {robot}:" in reason, reason


def test_repointing_late_robots_of_a_shared_file_is_rejected(chains):
    for sub, other in (("nominal", "heading-1"), ("heading", "nominal-1")):
        bad = copy.deepcopy(chains["kinematic"])
        bad["per_robot"][-1][sub] = other
        ok, reason = outcome(bad)
        assert not ok and f"robot {CHAIN}" in reason, reason


# -- schema lookups ---------------------------------------------------------------------------------


def test_field_of_equals_the_full_scan_on_every_leaf(chains):
    paths = {p for data in chains.values() for p, _ in json_nodes(data) if p}
    paths |= {("per_robot", 7, "forged"), ("lyapunov", "nominal-1", "forged"), ("composition", "om", "*"),
              ("gains", "c1", "nominal"), ("robustness", "ultimate_bounds", "robot"), ("necessity", 3, "x")}
    for path in paths:
        assert field_of(path) == certmod._field_of(tuple(map(str, path))), path


# -- the memoized constant parser of the spec ---------------------------------------------------------


def test_memoized_gains_parse_like_parse_constant_and_errors_keep_their_key():
    values = [0.5, "3/2", 2, 0.1, "0.1", 1e-3]
    spec = spec_from_dict({"model": "kinematic", "robots": len(values) * 2,
                           "gains": {"c1": values * 2, "c2": 5}})
    assert list(spec.gains["c1"]) == [parse_constant(v, key="x") for v in values * 2]
    for bad, why in (("sqrt(2)", "exact rational"), (float("nan"), "finite"), (True, "boolean")):
        row = values * 2
        row[7] = bad
        with pytest.raises(SpecError) as err:
            spec_from_dict({"model": "kinematic", "robots": len(row), "gains": {"c1": row, "c2": 5}})
        assert err.value.key == "gains.c1[7]" and why in str(err.value), err.value


def test_robots_without_a_useful_transient_bound_are_named_as_runs(chains):
    """The envelope hypothesis names them as runs ("2-40"), exactly the robots whose file entry says so."""
    from formation_verify.certification.certificate import NO_USEFUL_TRANSIENT

    for name, data in chains.items():
        want = {r["robot"] for r in data["per_robot"] if r.get("overshoot") == NO_USEFUL_TRANSIENT}
        env = next(h for h in data["hypotheses"] if h["name"] == "cascade envelope")
        if not want:
            assert "for robot(s)" not in env["evidence"], name
            continue
        text = env["evidence"].split("for robot(s) ", 1)[1]
        got = set()
        for part in text.split(", "):
            a, _, b = part.partition("-")
            got |= set(range(int(a), int(b or a) + 1))
        assert got == want, name
        assert len(text) < 40, (name, text)  # runs, not one number per robot
