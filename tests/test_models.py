"""Robot models as declarations (issue 7): the registry, and a toy model no library file knows.

The toy model is the kinematic unicycle (1) under a *different* valid controller,
``v_i = v_(i-1) + k_x e_x + k_y e_y``, ``w_i = w_(i-1) + k_th e_th``, with gain names of
its own. It is declared and registered here, in the test suite, and then proved,
simulated and certified through the ordinary entry points.
"""
from __future__ import annotations

from dataclasses import dataclass

import pytest
import sympy as sp

from formation_verify.errors import SpecError
from formation_verify.models import (DYNAMIC, KINEMATIC, RobotModel, get_model, model_names, register_model,
                                     unregister_model)
from formation_verify.spec import spec_from_dict
from formation_verify.symbolic import pair
from formation_verify.symbolic.symbols import PAIR as P


@dataclass(frozen=True, repr=False, eq=False)
class CrossCoupledUnicycle(RobotModel):
    """Kinematic unicycle (1); the forward speed also corrects the lateral error."""

    def plant_rules(self, body):
        return body.kinematics()

    def controller(self):
        return {P.w: P.wL + P.gain("k_th") * P.e_th,
                P.v: P.vL + P.gain("k_x") * P.e_x + P.gain("k_y") * P.e_y}


TOY = CrossCoupledUnicycle(
    name="toy_cross", title="kinematic unicycle with a cross-coupled speed law (test only)",
    gains=("k_x", "k_y", "k_th"), inputs=(P.v, P.w), x1=(P.e_x, P.e_y), x2=(P.e_th,),
    equations={"plant": "(1)", "controller": "(toy)", "open_loop": "(14)", "closed_loop": "(toy-cl)",
               "recursion": "(toy)", "nominal": "(toy-20)", "heading": "(toy-17b)"},
)

TOY_CONFIG = {"model": "toy_cross", "robots": 3, "gains": {"k_x": 4, "k_y": 1, "k_th": 2},
              "reference": {"v0": "2", "w0": "3"}}


@pytest.fixture
def toy():
    register_model(TOY)
    yield TOY
    unregister_model(TOY.name)


def test_the_paper_models_are_the_registered_entries():
    assert model_names()[:2] == ("kinematic", "dynamic")
    assert get_model("kinematic") is KINEMATIC and get_model("dynamic") is DYNAMIC
    assert KINEMATIC.equations["closed_loop"] == "(16)" and DYNAMIC.equations["closed_loop"] == "(27)"
    assert not KINEMATIC.uses_leader_acceleration and DYNAMIC.uses_leader_acceleration


def test_unknown_model_is_a_keyed_error():
    with pytest.raises(SpecError, match="model"):
        spec_from_dict({"model": "car", "gains": {"c1": 1}})


def test_declaration_must_partition_the_error_state():
    with pytest.raises(ValueError, match="partition"):
        CrossCoupledUnicycle(name="bad", title="", gains=("k",), inputs=(P.v, P.w), x1=(P.e_x,), x2=(P.e_th,),
                             equations={})


def test_registering_twice_under_one_name_is_refused(toy):
    other = CrossCoupledUnicycle(**{**{f: getattr(TOY, f) for f in ("name", "title", "gains", "inputs", "x1",
                                                                     "x2", "equations")}})
    with pytest.raises(ValueError, match="already registered"):
        register_model(other)


def test_toy_model_derivation_comes_from_its_declaration(toy):
    cl = pair.closed_loop(toy)
    # e_x' = w e_y - v + v_L cos(e_th + dth), with the toy's v and w substituted
    kx, ky, kth = (P.gain(n) for n in ("k_x", "k_y", "k_th"))
    want_x = (P.wL + kth * P.e_th) * P.e_y - (P.vL + kx * P.e_x + ky * P.e_y) + P.vL * sp.cos(P.e_th + P.dth)
    assert sp.simplify(sp.expand_trig(cl.rhs[P.e_x] - want_x)) == 0
    assert sp.simplify(cl.rhs[P.e_th] + kth * P.e_th) == 0
    assert not cl.residual_global


def test_toy_model_prove_decides_every_claim(toy):
    from formation_verify.proofs import prove

    claims = prove(spec_from_dict(TOY_CONFIG))
    ids = {c.id: c for c in claims}
    assert claims and all(c.decided for c in claims), [(c.id, c.verdict, c.evidence) for c in claims if not c.decided]
    assert ids["CAS.toy_cross.sigma1"].verdict == "verified"   # [[-4, 2], [-3, 0]] is Hurwitz
    assert ids["CAS.toy_cross.cascade"].verdict == "verified"
    # nothing of the paper's Propositions is claimed for a model the paper does not treat
    assert not any(c.id.startswith(("P31", "P32", "S2.")) for c in claims)


def test_toy_model_prove_rejects_a_destabilizing_gain(toy):
    from formation_verify.proofs import prove

    bad = {**TOY_CONFIG, "gains": {"k_x": 4, "k_y": 5, "k_th": 2}}   # w0 (w0 - k_y) < 0: f1 not Hurwitz
    ids = {c.id: c for c in prove(spec_from_dict(bad))}
    assert ids["CAS.toy_cross.sigma1"].verdict != "verified"


@pytest.mark.slow
def test_toy_model_prove_simulate_certify_end_to_end(toy):
    """prove, simulate and certify on the toy model, through the documented entry points only."""
    import numpy as np

    import formation_verify as fv
    from formation_verify.certification import recheck

    spec = spec_from_dict({**TOY_CONFIG, "simulation": {"duration": 12.0}})
    claims = fv.prove(spec)
    assert all(c.decided for c in claims)

    traj = fv.simulate(fv.scenarios.scenario_from_spec(spec))
    assert traj.errors.shape[1:] == (3, 3)
    start, end = np.abs(traj.errors[0]).max(), np.abs(traj.errors[-1]).max()
    assert start > 0.1 and end < 1e-3 * start          # the toy loop converges in simulation

    cert = fv.certify(spec, necessity=False)
    assert cert.certified, cert.reason
    assert recheck(cert).ok
    # hypotheses cite the toy model's own equation labels, not the paper's (20)/(32)
    labels = {h.name: h.equations for h in cert.hypotheses}
    assert labels["interconnection bound"] == "(toy-20), (38)", labels
    # the certified rate is not above the true decay rate of the linearized nominal subsystem
    A = np.array([[-4.0, 3.0 - 1.0], [-3.0, 0.0]])      # [[-k_x, w0 - k_y], [-w0, 0]]
    assert 0 < cert.nominal_rate <= -np.linalg.eigvals(A).real.max() + 1e-12


def test_an_installed_plugin_model_is_found_by_name(monkeypatch):
    """A package's entry point in the group formation_verify.models registers its model on first use."""
    from formation_verify.models import registry

    class _Entry:
        name, value = "toy_cross", "tests.test_models:TOY"

        def load(self):
            return TOY

    monkeypatch.setattr(registry, "_PLUGINS_LOADED", False)
    monkeypatch.setattr(registry.metadata, "entry_points", lambda group: [_Entry()] if group == registry.ENTRY_POINT_GROUP else [])
    try:
        spec = spec_from_dict(TOY_CONFIG)           # the name was unknown until the plug-in loaded
        assert spec.model == "toy_cross" and get_model("toy_cross") is TOY
    finally:
        unregister_model(TOY.name)


def test_a_broken_plugin_is_a_keyed_error_not_a_silent_miss(monkeypatch):
    from formation_verify.models import registry

    class _Entry:
        name, value = "car", "nowhere:CAR"

        def load(self):
            raise ImportError("No module named 'nowhere'")

    monkeypatch.setattr(registry, "_PLUGINS_LOADED", False)
    monkeypatch.setattr(registry.metadata, "entry_points", lambda group: [_Entry()])
    with pytest.raises(SpecError, match="plug-in car"):
        get_model("car")
