"""Behaviour pinned before the architecture change (issue 7): the refactor must not move a thing.

``tests/golden/behaviour.json`` was written by ``tests/golden/make_golden.py`` from the code as
it was before the move; this test recomputes the same quantities with the current code.
"""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent / "golden"
GOLDEN = json.loads((HERE / "behaviour.json").read_text())


@pytest.fixture(scope="module")
def current() -> dict:
    spec = importlib.util.spec_from_file_location("make_golden", HERE / "make_golden.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.collect()


@pytest.mark.slow
def test_prove_claim_ids_and_verdicts_unchanged(current):
    for setup, claims in GOLDEN["prove"].items():
        got = current["prove"][setup]
        assert [c[0] for c in got] == [c[0] for c in claims], setup
        for (cid, verdict), (_, want) in zip(got, claims):
            assert verdict == want, f"{setup}: {cid} is {verdict}, was {want}"


#: Certified rates come from a bisection over SDP solutions that are then re-checked exactly: the
#: verdicts and routes are pinned exactly, the rates to the solver's reproducibility across releases
#: (cvxpy/clarabel updates move the 7th digit: 0.997501 -> 0.997500999 seen on 2026-12-17).
RATE_RTOL = 1e-6


def _same(got, want, where: str) -> None:
    if isinstance(want, float) and not isinstance(want, bool):
        assert isinstance(got, float) and abs(got - want) <= RATE_RTOL * abs(want), f"{where}: {got} != {want}"
    elif isinstance(want, dict):
        assert isinstance(got, dict) and set(got) == set(want), f"{where}: keys {sorted(got)} != {sorted(want)}"
        for k in want:
            _same(got[k], want[k], f"{where}.{k}")
    elif isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want), f"{where}: length {len(got)} != {len(want)}"
        for k, (g, w) in enumerate(zip(got, want)):
            _same(g, w, f"{where}[{k}]")
    else:
        assert got == want, f"{where}: {got!r} != {want!r}"


@pytest.mark.slow
def test_certify_rates_unchanged(current):
    _same(current["certify"], GOLDEN["certify"], "certify")


def test_golden_comparison_rejects_a_moved_rate_and_a_changed_route():
    """The tolerant comparison still fails on what matters (a deliberately broken record)."""
    want = {"route": "constant", "rate": 0.997501, "per_robot": [[1, 0.997501]]}
    _same({"route": "constant", "rate": 0.997500999, "per_robot": [[1, 0.997500999]]}, want, "ok")
    for broken in ({"route": "periodic", "rate": 0.997501, "per_robot": [[1, 0.997501]]},
                   {"route": "constant", "rate": 0.9975, "per_robot": [[1, 0.997501]]},
                   {"route": "constant", "rate": 0.997501, "per_robot": [[2, 0.997501]]},
                   {"route": "constant", "rate": 0.997501, "per_robot": []}):
        with pytest.raises(AssertionError):
            _same(broken, want, "broken")


@pytest.mark.slow
def test_simulate_outputs_unchanged_to_1e_12(current):
    for run, want in GOLDEN["simulate"].items():
        got = current["simulate"][run]
        for key in ("t", "states", "errors"):
            a, b = np.asarray(got[key]), np.asarray(want[key])
            assert a.shape == b.shape, (run, key)
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12, err_msg=f"{run}.{key}")
