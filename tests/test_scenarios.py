"""Tests of formation_verify.scenarios: the paper's set-up, chains, and the TOML sections' validation."""
from __future__ import annotations

import math

import pytest

from formation_verify import scenarios as S
from formation_verify.defaults import ADAPTIVE_MAX_STEP
from formation_verify.errors import SpecError
from formation_verify.spec import PAPER_LINE_OFFSETS, spec_from_dict


def test_paper_scenario_is_section_4():
    sc = S.paper("kinematic")
    assert sc.n == 5 and sc.duration == 120.0 and sc.r0_pose == (0.0, 0.0, 0.0)
    assert sc.initial_poses[1] == (-0.5, 2.0, math.pi / 5)
    assert [s.time for s in sc.switches] == [70.0]
    assert sc.switches[0].offsets == tuple(tuple(float(v) for v in r) for r in PAPER_LINE_OFFSETS)
    assert sc.spec.reference.as_dict() == {"v0": "15", "w0": "3"}
    assert sc.disturbances == () and sc.initial_velocities is None
    dyn = S.paper("dynamic", disturbance=True)
    assert dyn.initial_velocities == ((0.0, 0.0),) * 5
    (d,) = dyn.disturbances
    assert (d.robot, d.channel, d.kind, d.bound) == (2, "v", "gaussian", 0.5)
    assert dyn.step == 0.01 and dyn.disturbance_sample_time == 0.01
    assert [float(v) for v in dyn.spec.gains["c3"]] == [12, 17, 17, 17, 17]


def test_phases_follow_the_schedule():
    phases = S.paper().phases()
    assert [(a, b) for a, b, _ in phases] == [(0.0, 70.0), (70.0, 120.0)]
    assert phases[1][2][4, 1] == -4.0


def test_chain_is_seeded_and_near_its_column():
    a, b, c = S.chain(20), S.chain(20), S.chain(20, seed=1)
    assert a.initial_poses == b.initial_poses != c.initial_poses
    assert a.spec.formation.leaders == tuple(range(20))
    for i, (x, y, th) in enumerate(a.initial_poses):
        assert abs(x) <= 0.5 and abs(y + i) <= 0.5 and abs(th) <= math.pi / 4
    assert S.chain(3, "dynamic", duration=10.0).duration == 10.0


def _spec(**sections):
    data = {"model": "kinematic", "robots": 3, "gains": {"c1": 2, "c2": 5},
            "formation": {"offsets": [[0, 0, 0], [0, 1, 0], [0, 1, 0]]}}
    data.update(sections)
    return spec_from_dict(data)


GOOD = {
    "simulation": {"duration": 20, "step": 0.01, "output_step": 0.05, "r0_pose": [0, 0, "pi/4"],
                   "initial_poses": [[0, 0, 0], [0, -1, 0], [0, -2, "pi/8"]], "formation_tolerance": 0.01,
                   "steady_window": 5, "method": "rk4"},
    "schedule": {"switches": [{"time": 10, "offsets": [[0, 0, 0], [1, 0, 0], [1, 0, 0]]}]},
    "disturbance": {"seed": 3, "sample_time": 0.02,
                    "signals": [{"robot": 2, "channel": "v", "std": 0.1, "bound": 0.2},
                                {"robot": 3, "channel": "th", "kind": "constant", "value": 0.1, "bound": 0.1}]},
}


def test_scenario_from_spec_reads_every_section():
    sc = S.scenario_from_spec(_spec(**GOOD))
    assert sc.duration == 20 and sc.step == 0.01 and sc.method == "rk4"
    assert sc.r0_pose == (0.0, 0.0, math.pi / 4) and sc.initial_poses[2][2] == math.pi / 8
    assert sc.switches[0].time == 10 and sc.switches[0].offsets[1] == (1.0, 0.0, 0.0)
    assert [d.robot for d in sc.disturbances] == [2, 3] and sc.disturbance_seed == 3
    assert sc.disturbances[1].kind == "constant"


def test_defaults_without_sections():
    sc = S.scenario_from_spec(_spec())
    assert sc.duration == 120.0 and sc.switches == () and sc.disturbances == ()
    assert sc.initial_poses == S.seeded_initial_poses(sc.spec.formation, 0)
    # no method named: the fast path (adaptive, error coordinates) ...
    assert sc.method == "dop853-adaptive" and sc.integration_coordinates == "errors"
    assert sc.step == ADAPTIVE_MAX_STEP


def test_default_method_with_disturbances_is_the_fixed_step():
    """A disturbed scenario that names no method holds each sample over fixed 0.01 s steps."""
    sc = S.scenario_from_spec(_spec(disturbance={"signals": [{"robot": 1, "kind": "constant", "value": 0.1}]}))
    assert sc.method == "dop853" and sc.step == S.PAPER_DISTURBANCE_STEP and sc.integration_coordinates == "global"
    assert S.Scenario(sc.spec, sc.initial_poses).method == "dop853-adaptive"


def _with(section, key, value):
    out = {k: dict(v) for k, v in GOOD.items()}
    if value is _DROP:
        out[section].pop(key)
    else:
        out[section][key] = value
    return out


_DROP = object()
BAD = [
    (("simulation", "duration", -1), "simulation.duration"),
    (("simulation", "duration", float("nan")), "simulation.duration"),
    (("simulation", "step", 0), "simulation.step"),
    (("simulation", "output_step", 0.015), "simulation.output_step"),
    (("simulation", "duration", 20.01), "simulation.duration"),
    (("simulation", "method", "euler"), "simulation.method"),
    (("simulation", "initial_poses", [[0, 0, 0]]), "simulation.initial_poses"),
    (("simulation", "initial_poses", [[0, 0], [0, 0], [0, 0]]), "simulation.initial_poses[0]"),
    (("simulation", "initial_velocities", [[0, 0]] * 3), "simulation.initial_velocities"),
    (("simulation", "r0_pose", [0, 0, "x"]), "simulation.r0_pose[0][2]"),
    (("simulation", "colour", 1), "simulation.colour"),
    (("schedule", "switches", [{"time": 30, "offsets": [[0, 0, 0]] * 3}]), "schedule.switches[0].time"),
    (("schedule", "switches", [{"time": 10.01, "offsets": [[0, 0, 0]] * 3}]), "schedule.switches[0].time"),
    (("schedule", "switches", [{"time": 10, "offsets": [[0, 0, 0]] * 2}]), "schedule.switches[0].offsets"),
    (("schedule", "switches", [{"offsets": [[0, 0, 0]] * 3}]), "schedule.switches[0].time"),
    (("schedule", "switches", {"time": 10}), "schedule.switches"),
    (("disturbance", "signals", [{"robot": 7, "channel": "v"}]), "disturbance.signals[0].robot"),
    (("disturbance", "signals", [{"robot": 0}]), "disturbance.signals[0].robot"),
    (("disturbance", "signals", [{"robot": 2, "channel": "v_dot"}]), "disturbance.signals[0].channel"),
    (("disturbance", "signals", [{"robot": 2, "channel": "z"}]), "disturbance.signals[0].channel"),
    (("disturbance", "signals", [{"robot": 2, "kind": "pink"}]), "disturbance.signals[0].kind"),
    (("disturbance", "signals", [{"robot": 2, "bound": -0.5}]), "disturbance.signals[0].bound"),
    (("disturbance", "signals", [{"robot": 2, "std": float("inf")}]), "disturbance.signals[0].std"),
    (("disturbance", "signals", [{"robot": 2, "kind": "constant", "value": 1}]), "disturbance.signals[0].value"),
    (("disturbance", "signals", [{"robot": 2, "gain": 1}]), "disturbance.signals[0].gain"),
    (("disturbance", "sample_time", 0.015), "disturbance.sample_time"),
    (("disturbance", "seed", -1), "disturbance.seed"),
]


@pytest.mark.parametrize("change,key", BAD, ids=[k for _, k in BAD])
def test_bad_sections_are_rejected_naming_the_key(change, key):
    with pytest.raises(SpecError) as err:
        S.scenario_from_spec(_spec(**_with(*change)))
    assert err.value.key == key
    assert "\n" not in str(err.value)


def test_disturbance_on_missing_robot_in_python_api():
    with pytest.raises(SpecError, match="robot 6 does not exist"):
        S.paper().with_options(disturbances=(S.Disturbance(robot=6),))


def test_kinematic_model_rejects_dynamic_channel():
    with pytest.raises(SpecError, match="channels"):
        S.paper().with_options(disturbances=(S.Disturbance(robot=2, channel="w_dot"),))
