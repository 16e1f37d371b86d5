"""Reports: what the commands print and draw, computed elsewhere and rendered here.

- :mod:`formation_verify.report.text`: the claims table and JSON document of ``prove``.
- :mod:`formation_verify.report.plots`: every PNG plot of a simulated trajectory.
- :mod:`formation_verify.report.figures`: the paper's Section 4 (Figures 3-13), the PE and
  chain figures and the outcome comparison of ``reproduce``.

The package imports none of them, so ``import formation_verify.report.plots`` does not
load sympy and ``report.text`` does not load matplotlib.
"""
