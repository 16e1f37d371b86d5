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
# # A set-up of your own: load, simulate, plot, certify
#
# `formation-verify init` writes a commented config (the paper's Section 4 set-up); the
# same file drives every command and the Python API. Every cell asserts what it shows
# (the test suite executes this notebook and checks that its figures display inline).

# %%
# %matplotlib inline
import tempfile
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import numpy as np

import formation_verify as fv
from formation_verify.cli import main

backend = matplotlib.get_backend()
folder = Path(tempfile.mkdtemp())
config = folder / "formation.toml"
assert main(["init", str(config)]) == 0

# %% [markdown]
# ## 1. Load the set-up: a validated `Spec`; `simulate`, `certify` and `prove` take the path, the Spec or a Scenario

# %%
spec = fv.load(config)
assert spec.model == "kinematic" and spec.robots == 5
traj = fv.simulate(config)            # the file's [simulation] and [schedule] apply
traj

# %% [markdown]
# ## 2. Figures: the library draws into a Figure (or your Axes) and never touches the backend

# %%
fig = fv.plots.plot_paths(traj, snapshots=[0, 1, 3, 10], windows=[(0, 10)])
assert matplotlib.get_backend() == backend
fig

# %%
fig, axes = plt.subplots(1, 2, figsize=(11, 3.5))
fv.plots.plot_error_norms(traj, ax=axes[0])
fv.plots.plot_errors(traj, "y", ax=axes[1], window=(0, 10))
assert axes[0].get_yscale() == "log" and matplotlib.get_backend() == backend
plt.show()

# %% [markdown]
# ## 3. The run as a table (pandas, optional)

# %%
try:
    df = traj.to_pandas()
except ImportError as err:
    print(err)
else:
    assert np.array_equal(df["e_y_1"].to_numpy(), traj.errors[:, 0, 1])
    display(df[["x_0", "y_0", "e_x_1", "e_y_1", "e_th_1"]].iloc[::400])  # noqa: F821 - IPython's display

# %% [markdown]
# ## 4. Certify and prove the same file

# %%
cert = fv.certify(config)
assert cert.certified
print(f"closed-loop rate {cert.closed_loop_rate:.4f} 1/s on the ball |e(t0)| <= {cert.ball_radius}")
claims = fv.prove(spec)
assert all(c.decided for c in claims)
next(c for c in claims if c.id == "P31.eq16")
