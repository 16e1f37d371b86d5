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
# # Deriving (16) and (27), and what the paper gets wrong
#
# This notebook walks through the derivation that `formation-verify prove` checks:
# the error dynamics of one leader-follower pair of Dasdemir & Loría (2014), derived
# with sympy from the unicycle models, then held against the printed equations.
# Every cell asserts what it shows, so the test suite (which executes this notebook)
# fails if the derivation changes.

# %%
import sympy as sp

from formation_verify.symbolic import pair
from formation_verify.models import unicycle
from formation_verify.symbolic.symbols import PAIR as P, t
from formation_verify.paper import printed
from formation_verify.symbolic.latex import init_printing, latex

# display th, w, dth as theta, omega, Delta-theta (the sympy names stay e_th, w_L, dth)
init_printing()
assert latex(P.e_th + P.dth) == r"\Delta\theta + e_{\theta}" and latex(P.wL) == r"\omega_{L}"

# %% [markdown]
# ## 1. Errors (13) in the follower frame (2), differentiated along the model (1)
# A leader L and a follower F, each a unicycle with pose and velocities as functions of time.

# %%
L, F = unicycle("L"), unicycle("F")
p = sp.Matrix([L.x - F.x - P.dx, L.y - F.y - P.dy, L.th - F.th - P.dth])   # (13)
e = pair.frame_rotation(F.th) * p                                         # (2)
de = e.diff(t).subs({**L.kinematics(), **F.kinematics()})
de[0]

# %% [markdown]
# Eliminating the leader's pose with the inverse of (2) leaves the errors alone: the
# derivation is `pair.open_loop("kinematic")` (the model's declaration drives it), and no global
# coordinate survives.

# %%
ed = pair.open_loop("kinematic")
assert ed.residual_global == ()
ed.vector()

# %% [markdown]
# With a heading offset $\Delta\theta$ the derived (14a) carries $\cos(e_\theta + \Delta\theta)$; the
# printed (14a) has $\cos e_\theta$. They agree exactly when $\Delta\theta = 0$:

# %%
residual = sp.simplify(printed("(14a)") - ed.rhs[P.e_x])
assert residual != 0 and sp.simplify(residual.subs(P.dth, 0)) == 0
residual

# %% [markdown]
# ## 2. Closing the loop with (15) gives (16)

# %%
cl = pair.closed_loop("kinematic")
printed16 = sp.Matrix([printed("(16a)"), printed("(16b)"), printed("(16c)")])
res16 = sp.simplify(printed16 - cl.vector())
assert res16.subs(P.dth, 0) == sp.zeros(3, 1)
cl.vector()

# %% [markdown]
# ## 3. The force-controlled model (22) with (26) gives (27)

# %%
cl27 = pair.closed_loop("dynamic")
printed27 = sp.Matrix([printed(k) for k in ("(27a)", "(27b)", "(27c)", "(27d)", "(27e)")]).subs(P.w, P.e_w + P.wL)
assert sp.simplify(printed27 - cl27.vector()).subs(P.dth, 0) == sp.zeros(5, 1)
cl27.vector()

# %% [markdown]
# ## 4. The Lyapunov function (33) of Proposition 3.2
# Along the nominal system $f_1$ of (32) the printed $V$ has a cross term unless $C_3 = I$;
# the paper's own gains are $C_3 = \mathrm{diag}\{12, 17, \dots\}$.

# %%
from formation_verify.lyapunov import derivative_along
x1 = [P.e_x, P.e_v, P.e_y]
f1 = [cl27.rhs[s].subs({P.e_th: 0, P.e_w: 0, P.dth: 0, P.wL: P.w0}) for s in x1]
V33 = (P.c3 * P.e_x**2 + P.e_y**2 + P.e_v**2) / 2
dV = sp.factor(derivative_along(V33, x1, f1) + P.c4 * P.e_v**2)
assert dV != 0
dV

# %% [markdown]
# Weighting e_y by C3 as well repairs it:

# %%
V_fixed = (P.c3 * P.e_x**2 + P.c3 * P.e_y**2 + P.e_v**2) / 2
assert sp.expand(derivative_along(V_fixed, x1, f1) + P.c4 * P.e_v**2) == 0

# %% [markdown]
# ## 5. All findings on the paper's set-up
# The same checks, run as claims by the proof modules in `proofs/`:

# %%
from formation_verify.proofs import prove
from formation_verify.spec import paper_spec
findings = [c for m in ("kinematic", "dynamic") for c in prove(paper_spec(m)) if c.verdict != "verified"]
assert findings and all(c.correction_verified for c in findings)
for c in findings:
    print(f"{c.id:22} {c.verdict:12} {c.correction}")

# %% [markdown]
# A claim displays itself: verdict, full evidence, and the sympy expressions behind it in LaTeX.

# %%
from html import escape
claim = next(c for c in findings if c.id == "P31.eq14")
assert r"\Delta\theta" in claim._repr_latex_() and escape(claim.evidence) in claim._repr_html_()
claim
