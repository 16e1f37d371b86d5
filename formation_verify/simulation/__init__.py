"""Simulation of scenarios: the drivers, trajectories and summaries, Monte Carlo, files.

* :mod:`~formation_verify.simulation.run` - :func:`simulate` (fixed-step and adaptive drivers);
* :mod:`~formation_verify.simulation.trajectory` - :class:`Trajectory`, :func:`formation_times`,
  :func:`summarize`;
* :mod:`~formation_verify.simulation.monte_carlo` - :func:`monte_carlo`;
* :mod:`~formation_verify.simulation.io` - npz, JSON and CSV writers.
"""
from __future__ import annotations

from formation_verify.simulation.io import NPZ_LAYOUT, save_npz, save_summary, summary_rows
from formation_verify.simulation.monte_carlo import MonteCarloResult, monte_carlo
from formation_verify.simulation.run import (available_memory, check_memory, disturbance_samples, memory_estimate,
                                             simulate)
from formation_verify.simulation.trajectory import (DTYPES, QUANTITIES, QuantityNotStored, Trajectory, formation_times,
                                                    summarize)

__all__ = [
    "Trajectory", "MonteCarloResult", "simulate", "monte_carlo", "disturbance_samples", "formation_times",
    "summarize", "NPZ_LAYOUT", "save_npz", "summary_rows", "save_summary", "memory_estimate", "check_memory",
    "available_memory", "QUANTITIES", "DTYPES", "QuantityNotStored",
]
