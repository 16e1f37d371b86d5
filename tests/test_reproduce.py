"""Tests of ``formation-verify reproduce`` and of the outcome comparison (formation_verify.report.figures)."""
from __future__ import annotations

import json

import pytest

from formation_verify.report import figures
from formation_verify.cli import main
from formation_verify.scenarios import Disturbance, paper
from formation_verify.simulation import simulate

FIGURES = ["fig03_paths", "fig04_kinematic_ex", "fig05_kinematic_ey", "fig06_kinematic_eth",
           "fig07_kinematic_disturbed_ex", "fig08_kinematic_disturbed_ey", "fig09_dynamic_ex", "fig10_dynamic_ey",
           "fig11_dynamic_eth", "fig12_dynamic_disturbed_ex", "fig13_dynamic_disturbed_ey", "pe_necessity", "chain"]


def test_reproduce_quick_writes_figures_and_comparison(tmp_path, capsys):
    out = tmp_path / "fig"
    assert main(["reproduce", "--quick", "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    for name in FIGURES:
        path = out / f"{name}.png"
        assert path.exists() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for claim in ("triangle forms in under 10 s", "line forms within 10 s", "steady-state position errors",
                  "heading errors are unaffected", "R1's response does not change", "e_y does not converge"):
        assert claim in text
    outcomes = json.loads((out / "comparison.json").read_text())
    assert len(outcomes) == 4 + 2 * 4 + 1
    assert all(o["agrees"] for o in outcomes if "forms" in o["claim"] or "R1" in o["claim"])
    assert main(["reproduce", "--quick", "--out", str(out)]) == 2  # exists, no --force


@pytest.fixture(scope="module")
def short_runs():
    runs = {}
    for model in ("kinematic", "dynamic"):
        runs[model] = simulate(figures.paper_run_scenario(model))
        runs[model + "+d"] = simulate(figures.paper_run_scenario(model, disturbance=True))
    return runs


def test_compare_rejects_a_disturbance_that_reaches_r1_and_the_headings(short_runs):
    """Deliberately broken: a disturbance on R1's angular velocity must fail the R1 and heading claims."""
    good = {o.claim: o.agrees for o in figures.compare(short_runs)}
    assert good["kinematic: R1's response does not change"]
    assert good["kinematic: the heading errors are unaffected by the disturbance"]
    bad_sc = paper("kinematic", disturbance=True)
    bad_sc = bad_sc.with_options(disturbances=(Disturbance(robot=1, channel="w"),))
    broken = dict(short_runs, **{"kinematic+d": simulate(bad_sc)})
    bad = {o.claim: o.agrees for o in figures.compare(broken)}
    assert not bad["kinematic: R1's response does not change"]
    assert not bad["kinematic: the heading errors are unaffected by the disturbance"]


def test_compare_rejects_a_slow_formation(short_runs):
    slow = paper("kinematic")
    gains = slow.spec.gains
    from formation_verify.spec import Gains, Spec
    spec = Spec("kinematic", 5, slow.spec.reference, Gains.from_user({"c1": 0.1, "c2": 0.1}, 5, "kinematic"),
                slow.spec.formation)
    broken = dict(short_runs, kinematic=simulate(slow.with_options(spec=spec)))
    bad = {o.claim: o.agrees for o in figures.compare(broken)}
    assert not bad["kinematic: the triangle forms in under 10 s"]
    assert gains is not None
