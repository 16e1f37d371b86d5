"""Tests of the spec layer (formation_verify.spec)."""
from __future__ import annotations

import textwrap

import numpy as np
import pytest
import sympy

from formation_verify.errors import ExpressionError, SpecError
from formation_verify.expr import T
from formation_verify.spec import (
    OPTIONAL_SECTIONS,
    PAPER_LINE_OFFSETS,
    PAPER_TRIANGLE_OFFSETS,
    Formation,
    Gains,
    Reference,
    Spec,
    chain_spec,
    load_spec,
    paper_spec,
    spec_from_dict,
)

GOOD = """
model = "kinematic"
robots = 5
[reference]
v0 = "15"
w0 = "3*sin(t)"
[gains]
c1 = 2
c2 = [5, 5, 5, 5, 6]
[formation]
leaders = [0, 1, 2, 3, 4]
offsets = [[0, 0, 0], [0.866, 0.5, 0], [0, -1, 0], [0.866, -0.5, 0], [0, 2, 0]]
"""


def write(tmp_path, text: str, name: str = "config.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def error_of(func, *args, **kwargs) -> SpecError:
    with pytest.raises(SpecError) as info:
        func(*args, **kwargs)
    assert "\n" not in str(info.value)
    return info.value


def file_error(tmp_path, text: str) -> str:
    return str(error_of(load_spec, write(tmp_path, text)))


# -- TOML files ----------------------------------------------------------------------
def test_load_good_file(tmp_path):
    path = write(tmp_path, GOOD)
    spec = load_spec(path)
    assert spec.source == str(path)
    assert spec.model == "kinematic" and spec.robots == 5
    assert spec.reference.w0 == "3*sin(t)"
    assert spec.reference.w0_expr == 3 * sympy.sin(T)
    assert spec.reference.v0_expr == 15
    assert spec.gains["c1"] == (2,) * 5
    assert spec.gains["c2"] == (5, 5, 5, 5, 6)
    assert spec.formation.offset(2) == (sympy.Rational(433, 500), sympy.Rational(1, 2), 0)
    assert spec.extra == {}


def test_defaults_from_minimal_file(tmp_path):
    spec = load_spec(write(tmp_path, "[gains]\nc1 = 2\nc2 = 5\n"))
    assert spec.model == "kinematic" and spec.robots == 5
    assert spec.reference.as_dict() == {"v0": "15", "w0": "3"}
    assert spec.formation == Formation.chain(5)
    assert spec.formation.offsets_float.tolist() == [[0.0, 0.0, 0.0]] * 5


def test_numbers_accepted_as_reference(tmp_path):
    spec = load_spec(write(tmp_path, "[reference]\nv0 = 15\nw0 = 0.5\n[gains]\nc1 = 2\nc2 = 5\n"))
    assert spec.reference.v0_expr == 15
    assert spec.reference.w0_expr == sympy.Rational(1, 2)


def test_optional_sections_are_kept(tmp_path):
    spec = load_spec(write(tmp_path, GOOD + "\n[simulation]\nt_final = 120\n[certify]\nmethod = 'lmi'\n"))
    assert spec.extra == {"simulation": {"t_final": 120}, "certify": {"method": "lmi"}}
    assert set(OPTIONAL_SECTIONS) == {"simulation", "disturbance", "certify", "schedule", "limits"}


def test_dynamic_file_fills_mass_and_inertia(tmp_path):
    spec = load_spec(write(tmp_path, 'model = "dynamic"\nrobots = 2\n[gains]\nc3 = [12, 17]\nc4 = 5\nc5 = 10\nc6 = 10\nj = 2\n'))
    assert spec.gains["c3"] == (12, 17)
    assert spec.gains["m"] == (1, 1) and spec.gains["j"] == (2, 2)


@pytest.mark.parametrize(
    ("text", "key", "fragment"),
    [
        ("foo = 1\n" + GOOD, "foo", "unknown top-level key"),
        (GOOD.replace("c1 = 2", "c1 = 2\nc7 = 1"), "gains.c7", "unknown gain; expected one of c1, c2"),
        (GOOD.replace("c2 = [5, 5, 5, 5, 6]", "c2 = [5, 5]"), "gains.c2", "expected 5 values (one per robot), got 2"),
        (GOOD.replace("c1 = 2", "c1 = nan"), "gains.c1", "finite"),
        (GOOD.replace("c1 = 2", "c1 = inf"), "gains.c1", "finite"),
        (GOOD.replace("c1 = 2", "c1 = -inf"), "gains.c1", "finite"),
        (GOOD.replace("c2 = [5, 5, 5, 5, 6]", "c2 = [5, 5, nan, 5, 6]"), "gains.c2[2]", "finite"),
        (GOOD.replace("c1 = 2", "c1 = true"), "gains.c1", "boolean"),
        (GOOD.replace("c1 = 2", 'c1 = "fast"'), "gains.c1", "'fast' is not an allowed name"),
        (GOOD.replace("c1 = 2\n", ""), "gains.c1", "missing; the kinematic model needs c1, c2"),
        (GOOD.replace("leaders = [0, 1, 2, 3, 4]", "leaders = [0, 1, 3, 3, 4]"), "formation.leaders[2]",
         "robot 3 names itself as its leader"),
        (GOOD.replace("leaders = [0, 1, 2, 3, 4]", "leaders = [0, 1, 2, 3, 5]"), "formation.leaders[4]",
         "robot 5 names itself"),
        (GOOD.replace("leaders = [0, 1, 2, 3, 4]", "leaders = [0, 3, 2, 2, 4]"), "formation.leaders",
         "robots 2, 3 form a cycle and never reach R0"),
        (GOOD.replace("leaders = [0, 1, 2, 3, 4]", "leaders = [0, 1, 2, 9, 4]"), "formation.leaders[3]",
         "robot 4 names leader 9, but there are only 5 robots"),
        (GOOD.replace("leaders = [0, 1, 2, 3, 4]", "leaders = [0, 1, 2, -1, 4]"), "formation.leaders[3]",
         "robot 4 names leader -1"),
        (GOOD.replace("leaders = [0, 1, 2, 3, 4]", 'leaders = [0, 1, "2", 3, 4]'), "formation.leaders[2]",
         "expected an integer leader index, got '2'"),
        (GOOD.replace("[0, 2, 0]]", "[0, 2]]"), "formation.offsets[4]", "expected [dx, dy, dth], got 2 values"),
        (GOOD.replace("[0, 2, 0]]", "[0, nan, 0]]"), "formation.offsets[4][1]", "finite"),
        (GOOD.replace(", [0, 2, 0]]", "]"), "robots", "robots = 5 but formation.offsets lists 4 robots"),
        (GOOD.replace("robots = 5", "robots = 4"), "robots", "robots = 4 but formation.leaders lists 5 robots"),
        (GOOD.replace("robots = 5", 'robots = "five"'), "robots", "expected a positive integer, got 'five'"),
        (GOOD.replace("robots = 5", "robots = 0"), "robots", "expected a positive integer, got 0"),
        (GOOD.replace('model = "kinematic"', 'model = "kinetic"'), "model", "expected 'kinematic' or 'dynamic'"),
        (GOOD.replace('w0 = "3*sin(t)"', "w0 = \"__import__('os').system('echo hi')\""), "reference.w0",
         "'__import__' is not an allowed name"),
        (GOOD.replace('w0 = "3*sin(t)"', 'w0 = "1/0"'), "reference.w0", "not finite"),
        (GOOD.replace('w0 = "3*sin(t)"', 'w0 = "3*sin(t)"\nw1 = "2"'), "reference.w1", "unknown key"),
        (GOOD.replace("leaders =", "leader ="), "formation.leader", "unknown key; expected one of leaders, offsets"),
        ("reference = 3\n[gains]\nc1 = 2\nc2 = 5\n", "reference", "expected a table with v0 and w0, got 3"),
        ("[gains]\nc1 = 2\nc2 = 5\nsimulation = 3\n", "gains.simulation", "unknown gain"),
        ("simulation = 3\n[gains]\nc1 = 2\nc2 = 5\n", "simulation", "expected a table, got 3"),
        ("robots = 3\n", "gains", "missing; the kinematic model needs c1, c2"),
        ('model = "dynamic"\n[gains]\nc1 = 2\nc2 = 5\n', "gains.c1", "unknown gain; expected one of c3, c4, c5, c6, m, j"),
        ('model = "dynamic"\n[gains]\nc3 = 2\nc4 = 5\nc5 = 1\n', "gains.c6", "missing; the dynamic model needs"),
    ],
)
def test_file_errors_name_the_key(tmp_path, text, key, fragment):
    message = file_error(tmp_path, text)
    assert message.startswith(f"{key}: "), message
    assert fragment in message


def test_broken_toml(tmp_path):
    path = write(tmp_path, 'model = "kinematic"\nrobots 5\n')
    message = str(error_of(load_spec, path))
    assert message.startswith(f"{path}: invalid TOML: ")
    assert "(line 2, column" in message


def test_missing_file_and_directory(tmp_path):
    missing = tmp_path / "nope.toml"
    err = error_of(load_spec, missing)
    assert err.key == str(missing) and "no such file" in str(err)
    err = error_of(load_spec, tmp_path)
    assert err.key == str(tmp_path) and "directory" in str(err)


def test_non_utf8_file(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_bytes(b"model = '\xff'\n")
    assert "not UTF-8" in str(error_of(load_spec, path))


def test_spec_from_dict_rejects_non_table():
    assert str(error_of(spec_from_dict, [1, 2], source="x.toml")).startswith("x.toml: expected a table")


# -- formation tree ------------------------------------------------------------------
def test_tree_with_two_followers():
    # R0 -> 1; 1 -> 2, 3; 3 -> 4
    f = Formation.from_lists([0, 1, 1, 3], [[0, 0, 0], [0, 1, 0], [0, -1, 0], [1, 0, 0.5]])
    assert f.n == 4
    assert f.leader(2) == 1 and f.leader(4) == 3
    assert f.followers(0) == (1,)
    assert f.followers(1) == (2, 3)
    assert f.followers(2) == ()
    assert f.path_to_root(4) == (1, 3, 4)
    assert f.path_to_root(2) == (1, 2)
    assert f.path_to_root(0) == ()
    assert [f.depth(i) for i in range(5)] == [0, 1, 2, 2, 3]
    assert f.order == (1, 2, 3, 4)
    assert f.offset(4) == (1, 0, sympy.Rational(1, 2))
    assert f.has_heading_offsets


def test_order_puts_leaders_first():
    f = Formation.from_lists([3, 0, 2, 1], [[0, 0, 0]] * 4)
    order = f.order
    assert sorted(order) == [1, 2, 3, 4]
    for i in range(1, 5):
        if f.leader(i):
            assert order.index(f.leader(i)) < order.index(i)
    assert order == (2, 3, 1, 4)
    assert f.path_to_root(4) == (2, 3, 1, 4)


def test_two_roots_from_reference_are_allowed():
    f = Formation.from_lists([0, 0], [[0, 0, 0], [0, 1, 0]])
    assert f.followers(0) == (1, 2) and f.order == (1, 2)


def test_chain():
    f = Formation.chain(4)
    assert f.leaders == (0, 1, 2, 3)
    assert f.path_to_root(3) == (1, 2, 3)
    assert f.order == (1, 2, 3, 4)
    assert not f.has_heading_offsets
    assert f.offsets_float.shape == (4, 3)


@pytest.mark.parametrize(
    ("leaders", "key", "fragment"),
    [
        ([0, 3, 2, 2], "formation.leaders", "robots 2, 3 form a cycle"),
        ([2, 1], "formation.leaders", "robots 1, 2 form a cycle"),
        ([0, 1, 1, 5, 4], "formation.leaders", "robots 4, 5 form a cycle"),
        ([1], "formation.leaders[0]", "robot 1 names itself"),
        ([0, 7], "formation.leaders[1]", "robot 2 names leader 7, but there are only 2 robots"),
        ([0, True], "formation.leaders[1]", "expected an integer leader index"),
        ([], "formation.leaders", "at least one robot"),
    ],
)
def test_bad_trees(leaders, key, fragment):
    err = error_of(Formation.from_lists, leaders, [[0, 0, 0]] * len(leaders))
    assert err.key == key and fragment in str(err)


def test_from_lists_uses_given_key():
    err = error_of(Formation.from_lists, [0, 9], [[0, 0, 0]] * 2, key="schedule.formation")
    assert str(err).startswith("schedule.formation.leaders[1]: ")


def test_formation_rejects_offset_mismatch_and_bad_indices():
    err = error_of(Formation, (0, 1), ((0, 0, 0),))
    assert err.key == "formation.offsets" and "expected 2 rows" in str(err)
    f = Formation.chain(2)
    with pytest.raises(ValueError):
        f.leader(0)
    with pytest.raises(ValueError):
        f.offset(3)


# -- gains ---------------------------------------------------------------------------
def test_gains_access():
    g = Gains.from_user({"c1": "3/2", "c2": [1, 2.5, -3]}, 3, "kinematic")
    assert g.names == ("c1", "c2")
    assert g["c1"] == (sympy.Rational(3, 2),) * 3
    assert g.of("c2", 2) == sympy.Rational(5, 2)
    np.testing.assert_allclose(g.floats("c2"), [1.0, 2.5, -3.0])
    assert g.positive("c1") and not g.positive("c2")
    assert "c1" in g and "c3" not in g
    with pytest.raises(KeyError):
        g["c3"]


def test_non_positive_gains_are_kept():
    spec = spec_from_dict({"robots": 2, "gains": {"c1": 0, "c2": -1}})
    assert spec.gains["c1"] == (0, 0) and not spec.gains.positive("c1")


def test_gains_errors():
    assert str(error_of(Gains.from_user, [1], 2, "kinematic")).startswith("gains: expected a table")
    assert "gains.c1[1]: " in str(error_of(Gains.from_user, {"c1": [1, "x"], "c2": 1}, 2, "kinematic"))
    assert str(error_of(Gains.from_user, {"c1": {}, "c2": 1}, 2, "kinematic")).startswith("gains.c1: ")
    assert str(error_of(Gains.from_user, {"c1": 1, "c2": 1}, 2, "hybrid")).startswith("model: ")


def test_spec_checks_model_gains_and_sizes():
    kin = Gains.from_user({"c1": 2, "c2": 5}, 3, "kinematic")
    ref = Reference("15", "3")
    err = error_of(Spec, "dynamic", 3, ref, kin, Formation.chain(3))
    assert err.key == "gains.c1"
    err = error_of(Spec, "kinematic", 4, ref, kin, Formation.chain(4))
    assert err.key == "gains" and "robots = 4" in str(err)
    err = error_of(Spec, "kinematic", 3, ref, kin, Formation.chain(4))
    assert err.key == "robots" and "formation" in str(err)
    err = error_of(Spec, "kinematic", 3, ref, kin, Formation.chain(3), extra={"plots": {}})
    assert err.key == "plots" and "unknown top-level key" in str(err)
    dyn = Gains({"c3": (1,), "c4": (1,), "c5": (1,), "c6": (1,)}, 1)
    spec = Spec("dynamic", 1, ref, dyn, Formation.chain(1))
    assert spec.gains["m"] == (1,) and spec.gains["j"] == (1,)


def test_reference_validation():
    ref = Reference("15", "3*sin(t)")
    assert ref.w0_expr == 3 * sympy.sin(T)
    assert ref.as_dict() == {"v0": "15", "w0": "3*sin(t)"}
    with pytest.raises(ExpressionError, match=r"^reference\.v0: "):
        Reference("x", "3")
    with pytest.raises(SpecError, match=r"^reference\.w0: "):
        Reference("15", True)  # type: ignore[arg-type]
    with pytest.raises(SpecError, match=r"^reference\.w0: .*finite"):
        Reference("15", float("nan"))  # type: ignore[arg-type]


# -- the paper -----------------------------------------------------------------------
def test_paper_spec_kinematic():
    spec = paper_spec()
    assert spec.model == "kinematic" and spec.robots == 5
    assert spec.formation.leaders == (0, 1, 2, 3, 4)
    s3 = sympy.sqrt(3) / 2
    half = sympy.Rational(1, 2)
    assert spec.formation.offsets == (
        (0, 0, 0), (s3, half, 0), (0, -1, 0), (s3, -half, 0), (0, 2, 0)
    )
    assert spec.formation.offsets == PAPER_TRIANGLE_OFFSETS
    assert spec.reference.v0_expr == 15 and spec.reference.w0_expr == 3
    assert spec.gains["c1"] == (2,) * 5 and spec.gains["c2"] == (5,) * 5
    assert spec.gains.names == ("c1", "c2")


def test_paper_spec_dynamic():
    spec = paper_spec("dynamic")
    assert spec.gains["c3"] == (12, 17, 17, 17, 17)
    assert spec.gains["c4"] == (5,) * 5
    assert spec.gains["c5"] == (10,) * 5 and spec.gains["c6"] == (10,) * 5
    assert spec.gains["m"] == (1,) * 5 and spec.gains["j"] == (1,) * 5
    assert error_of(paper_spec, "other").key == "model"


def test_paper_line_offsets():
    assert PAPER_LINE_OFFSETS == ((0, 0, 0), (0, 1, 0), (0, -2, 0), (0, 3, 0), (0, -4, 0))
    Formation(tuple(range(5)), PAPER_LINE_OFFSETS)  # a valid formation


def test_chain_spec():
    spec = chain_spec(3, "dynamic")
    assert spec.robots == 3 and spec.formation == Formation.chain(3)
    assert spec.gains["c3"] == (12, 17, 17)
    assert chain_spec(2).gains["c2"] == (5, 5)
    assert chain_spec(2, gains={"c1": 1, "c2": [3, 4]}).gains["c2"] == (3, 4)
    assert error_of(chain_spec, 0).key == "robots"


def test_specs_are_frozen_and_hashable():
    spec = paper_spec()
    with pytest.raises(AttributeError):
        spec.robots = 3  # type: ignore[misc]
    assert hash(spec) == hash(paper_spec())
    assert spec == paper_spec()


@pytest.mark.parametrize("value", ["1/0", "0/0", "nan", "inf", True, None])
@pytest.mark.parametrize("state_range", [False, True])
def test_number_option_refuses_what_is_not_a_finite_rational(value, state_range):
    """``[certify]``/``[limits]`` numbers: a division by zero is a SpecError naming the key, not a traceback."""
    from formation_verify.spec import number_option

    with pytest.raises(SpecError) as err:
        number_option(value, "certify.ball_radius", positive=True, state_range=state_range)
    assert "certify.ball_radius" in str(err.value)
    assert number_option("1/4", "certify.ball_radius", positive=True, state_range=state_range) == sympy.Rational(1, 4)


def test_set_up_hashes_are_memoized_equal_and_never_pickled():
    """Formation and Gains compute their hash once (a 1000-robot chain: 5000 exact numbers per lookup); equal
    records hash equal, and the memo is not pickled (str hashes differ between processes, e.g. Dask workers)."""
    import pickle

    import cloudpickle

    from formation_verify.spec import chain_spec
    a, b = chain_spec(50, "kinematic"), chain_spec(50, "kinematic")
    assert a == b and hash(a) == hash(b) and hash(a.formation) == hash((a.formation.leaders, a.formation.offsets))
    assert "_hash_memo" in a.formation.__dict__ and "_hash_memo" in a.gains.__dict__
    other = chain_spec(51, "kinematic")
    assert hash(other.formation) != hash(a.formation) and other.gains != a.gains
    for record in (a.formation, a.gains):
        again = cloudpickle.loads(cloudpickle.dumps(record))
        assert "_hash_memo" not in again.__dict__ and again == record and hash(again) == hash(record)
    assert "_hash_memo" not in pickle.loads(pickle.dumps(a.formation)).__dict__
