# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Certifying a gain set
#
# `formation-verify certify` answers: is the closed loop exponentially stable, how fast,
# with what overshoot on a ball of initial errors, and how robust — backed by a
# certificate that `formation-verify check` re-verifies in exact arithmetic without a
# solver. This notebook does it for the paper's gains, then for a formation of our own.
# Each cell asserts what it shows (the test suite executes this notebook).

# %%
import json
import tempfile
from fractions import Fraction
from pathlib import Path

import numpy as np

from formation_verify.certification import certify, load_certificate, recheck, render, save_certificate
from formation_verify.certification.family import family, spectral_rate
from formation_verify.spec import paper_spec, spec_from_dict

# %% [markdown]
# ## 1. The paper's kinematic gains (c1 = 2, c2 = 5, v0 = 15, w0 = 3)

# %%
cert = certify(paper_spec("kinematic"))
print(render(cert))
assert cert.certified

# %% [markdown]
# The certified decay rate of the nominal subsystem (20) never exceeds the true one: for
# constant w0 that is minus the spectral abscissa of the derived matrix.

# %%
fam = family("kinematic", "nominal", {"c2": 5})
A = np.array(fam.A0 + 3 * fam.A1, dtype=float)
true_rate = spectral_rate(A)
print(f"certified {cert.nominal_rate:.5f} <= true {true_rate:.5f}  ({100 * cert.nominal_rate / true_rate:.2f} %)")
assert cert.nominal_rate <= true_rate + 1e-12 and cert.nominal_rate >= 0.99 * true_rate

# %% [markdown]
# ## 2. The dynamic model: certified without the paper's Lyapunov function (33)
# `prove` shows that (33) has V' = -e_v^T C4 e_v only when C3 = I, and that Theorem 2.1 as
# printed does not apply to (32). The certificate instead takes the decay-rate LMI route on
# the derived matrix of (32).

# %%
dyn = certify(paper_spec("dynamic"))
assert dyn.certified
print(f"route {dyn.route}: nominal {dyn.nominal_rate:.4f}, heading {dyn.heading_rate:.4f}, "
      f"closed loop {dyn.closed_loop_rate:.4f}")

# %% [markdown]
# ## 3. Save, re-check exactly, and watch a tampered file being rejected

# %%
folder = Path(tempfile.mkdtemp())
path = save_certificate(cert, folder / "kinematic.json")
checked = recheck(load_certificate(path))
assert checked.ok, checked.messages
data = json.loads(path.read_text())
key = next(iter(data["lyapunov"]))
data["lyapunov"][key]["rate"] = str(Fraction(data["lyapunov"][key]["rate"]) * 3 / 2)  # claim more than is true
(folder / "tampered.json").write_text(json.dumps(data))
checked = recheck(load_certificate(folder / "tampered.json"))
print(checked.messages[-1])
assert not checked.ok

# %% [markdown]
# ## 4. A user's own formation: a branching tree with a periodic reference
# Robot 1 leads robots 2 and 3; the reference turns with w0 = 3 sin t, which crosses zero,
# so no common quadratic Lyapunov function exists and the periodic route is taken.

# %%
mine = spec_from_dict({
    "model": "kinematic", "robots": 3,
    "reference": {"v0": "2", "w0": "3*sin(t)"},
    "gains": {"c1": 2, "c2": 5},
    "formation": {"leaders": [0, 1, 1], "offsets": [[0, 0, 0], [1, 1, 0], [1, -1, 0]]},
})
own = certify(mine)
print(render(own))
assert own.certified and "periodic" in own.route  # nominal periodic, heading scalar

# %% [markdown]
# ## 5. A reference that is not persistently exciting is refused, with the reason

# %%
bad = spec_from_dict({"model": "kinematic", "robots": 2, "reference": {"v0": "1", "w0": "exp(-t)"},
                      "gains": {"c1": 2, "c2": 5}})
refused = certify(bad)
print(refused.reason)
assert not refused.certified and "not PE" in refused.reason
