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


def _close(a, b) -> bool:
    """Equal, with floats to 1e-8 relative: the solver-proposed rates are rounded down to RATE_DIGITS = 9
    decimals, and their last digit flips with float noise (measured on main: 0.997501 under pytest,
    0.997500999 from a script, for the same dynamic nominal certificate)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b))
    if isinstance(a, float) or isinstance(b, float):
        return isinstance(a, (int, float)) and isinstance(b, (int, float)) and abs(a - b) <= 1e-8 * max(abs(b), 1)
    return a == b


@pytest.mark.slow
def test_certify_rates_unchanged(current):
    assert _close(current["certify"], GOLDEN["certify"]), (current["certify"], GOLDEN["certify"])


@pytest.mark.slow
def test_simulate_outputs_unchanged_to_1e_12(current):
    for run, want in GOLDEN["simulate"].items():
        got = current["simulate"][run]
        for key in ("t", "states", "errors"):
            a, b = np.asarray(got[key]), np.asarray(want[key])
            assert a.shape == b.shape, (run, key)
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12, err_msg=f"{run}.{key}")
