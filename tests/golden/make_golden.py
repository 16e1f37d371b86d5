"""Regenerate the golden behaviour file that pins prove, certify and simulate across refactors.

Run once *before* a structural change (``python tests/golden/make_golden.py``) and commit the
JSON; ``tests/test_golden.py`` then requires the refactored code to reproduce it: prove's claim
ids and verdicts, certify's rates on the paper set-up, simulate's outputs to 1e-12. It is a
behaviour pin, not a correctness oracle (the other tests check against independent ground truth).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
OUT = HERE / "behaviour.json"
#: every STRIDE-th recorded sample of a trajectory is pinned (keeps the file small)
STRIDE = 50
MODELS = ("kinematic", "dynamic")


def collect() -> dict:
    import formation_verify as fv
    from formation_verify.certification import certify
    from formation_verify.proofs import prove
    from formation_verify.spec import paper_spec, spec_from_dict

    out: dict = {"prove": {}, "certify": {}, "simulate": {}}
    tree = {"model": "kinematic", "gains": {"c1": 2, "c2": 5},
            "formation": {"leaders": [0, 1, 1, 2], "offsets": [[0, 0, 0], [1, 0, 0], [0, 1, "3/10"], [1, 1, 0]]}}
    for name, spec in [(m, paper_spec(m)) for m in MODELS] + [("tree-dth", spec_from_dict(tree))]:
        out["prove"][name] = [[c.id, str(c.verdict)] for c in prove(spec)]
    for m in MODELS:
        cert = certify(paper_spec(m), necessity=False)
        out["certify"][m] = {
            "certified": cert.certified, "route": cert.route,
            "nominal_rate": cert.nominal_rate, "heading_rate": cert.heading_rate,
            "closed_loop_rate": cert.closed_loop_rate,
            "per_robot": [[r["robot"], r["nominal_rate"], r["heading_rate"], r["closed_loop_rate"]]
                          for r in cert.per_robot],
        }
    periodic = spec_from_dict({"model": "kinematic", "robots": 2, "gains": {"c1": 2, "c2": 5},
                               "reference": {"v0": "15", "w0": "3*sin(t)"}})
    cert = certify(periodic, necessity=False)
    out["certify"]["kinematic-periodic"] = {"certified": cert.certified, "route": cert.route,
                                            "nominal_rate": cert.nominal_rate,
                                            "closed_loop_rate": cert.closed_loop_rate}
    for m in MODELS:
        for dist in (False, True):
            sc = fv.scenarios.paper(model=m, disturbance=dist)
            # pinned: the fixed-step DOP853 run (0.05 s, or 0.01 s with the disturbance) that was the paper
            # scenario's default when this file was written; the default is now the adaptive run (issue 10)
            sc = sc if dist else sc.with_options(method="dop853", step=0.05)
            traj = fv.simulate(sc)
            out["simulate"][f"{m}{'-disturbance' if dist else ''}"] = {
                "t": traj.t[::STRIDE].tolist(), "states": np.asarray(traj.states[::STRIDE]).tolist(),
                "errors": np.asarray(traj.errors[::STRIDE]).tolist()}
    return out


if __name__ == "__main__":
    OUT.write_text(json.dumps(collect()) + "\n")
    print(f"wrote {OUT}", file=sys.stderr)
