"""Named tolerances and thresholds of formation-verify, in one place.

Every numeric tolerance or threshold that decides something (a grid test, a step
count, a size from which a different code path is taken) is named here with its
meaning and unit, so that it is tuned in one place and cited by name elsewhere.
Sections belong to the layers that use them.
"""
from __future__ import annotations

# -- numeric and simulation --
#: Relative tolerance of time-grid tests [1]: a time t lies on a grid of spacing u when
#: ``|k u - t| <= GRID_TOL * max(1, t)`` (switch times, output and sample grids, phase
#: boundaries, the tie-breaking of sample indices ``floor(t / ts + GRID_TOL)``).
GRID_TOL = 1e-9
#: Absolute tolerance [output steps] for a segment end of the adaptive run to count as an
#: output time (``|t / output_step - round(t / output_step)| < OUTPUT_GRID_TOL``).
OUTPUT_GRID_TOL = 1e-7
#: Robots up to which a closed loop is expanded into one SX graph before it is generated as
#: C (faster code, slower compilation above).
EXPAND_UP_TO = 30
#: Chains of more robots than this are folded (``mapaccum``) instead of composed per level.
FOLD_ABOVE = 8
#: Robots per expanded block of a folded chain.
CHAIN_BLOCK = 10
#: Output times per call of the compiled observation of an adaptive run (bounds its memory).
OBSERVE_CHUNK = 16
#: Most integrator steps one scenario may ask for (``duration / step``).
MAX_FIXED_STEPS = 5e7
#: Most steps (accepted + rejected) of one call of the adaptive driver.
MAX_ADAPTIVE_STEPS = 10_000_000
#: Default local error tolerances of the adaptive DOP853 (relative, absolute [m, rad]).
ADAPTIVE_RTOL = 1e-8
ADAPTIVE_ATOL = 1e-10
#: The error estimate of an adaptive run repeats it with rtol and atol divided by this.
ADAPTIVE_ESTIMATE_FACTOR = 1000
#: A robot is in formation when max(|e_x|, |e_y|, |e_th|) <= this [m, rad] (default).
FORMATION_TOLERANCE = 0.05
#: Steady-state errors are taken over the last this many seconds of each phase (default).
STEADY_WINDOW = 10.0
