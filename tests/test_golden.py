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


@pytest.mark.slow
def test_certify_rates_unchanged(current):
    assert current["certify"] == GOLDEN["certify"]


@pytest.mark.slow
def test_simulate_outputs_unchanged_to_1e_12(current):
    for run, want in GOLDEN["simulate"].items():
        got = current["simulate"][run]
        for key in ("t", "states", "errors"):
            a, b = np.asarray(got[key]), np.asarray(want[key])
            assert a.shape == b.shape, (run, key)
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12, err_msg=f"{run}.{key}")
