"""Simulated trajectories: :class:`Trajectory`, formation times and the per-robot summary."""
from __future__ import annotations

import html
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from formation_verify.defaults import GRID_TOL
from formation_verify.numeric.compose import disturbance_channels
from formation_verify.numeric.model_view import numeric_model
from formation_verify.scenarios import Scenario

__all__ = ["Trajectory", "QUANTITIES", "DTYPES", "QuantityNotStored", "split_observations", "formation_times",
           "summarize"]


#: The arrays a :class:`Trajectory` can hold, in the order of :data:`~formation_verify.simulation.io.NPZ_LAYOUT`.
QUANTITIES: tuple[str, ...] = ("states", "errors", "commands", "velocities", "disturbance", "offsets")
#: Element types a trajectory may be stored in (``simulate(..., dtype=...)``).
DTYPES: tuple[str, ...] = ("float64", "float32")


class QuantityNotStored(AttributeError):
    """A :class:`Trajectory` array that the run was asked not to store (``simulate(quantities=...)``)."""


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A simulated run, time on the first axis of every array.

    The arrays are built on first access from what the integration produced (the stored
    states and errors are views of the integrator's output, no copy; the commands and
    velocities are evaluated from the states when first read) and then kept; only the
    ``quantities`` the run was asked for exist (reading another raises
    :class:`QuantityNotStored`), in ``dtype`` (float64, or float32 on request).

    Attributes
    ----------
    t : ndarray, shape (T,)
        Sample times [s], ``T = duration / output_step + 1``.
    states : ndarray, shape (T, n+1, k)
        Global states; row 0 is R0, row i robot R_i; the model's plant state
        (:func:`~formation_verify.numeric.compose.state_names`): kinematic k = 3 (x, y, th),
        dynamic k = 5 (x, y, th, v, w), R0's v, w being v0(t), w0(t).
    errors : ndarray, shape (T, n, 3)
        (e_x, e_y, e_th) of each robot, eqs. (13) rotated by (2), with the offsets active at
        each time (the schedule is right-continuous): computed from ``states`` by
        :func:`~formation_verify.numeric.functions.pair_error_function`, or in error
        coordinates the integrated errors themselves.
    commands : ndarray, shape (T, n, 2)
        Controller outputs: (v, w) of (15) (kinematic) or (u1, u2) of (26) (dynamic).
    velocities : ndarray, shape (T, n, 2)
        Velocities (v, w): the velocity states of a model that has them (dynamic: the
        controller commands forces), else ``commands``.  Neither includes the disturbance.
    disturbance : ndarray, shape (T, n, n_channels)
        Disturbance active at each time, channels :func:`~formation_verify.numeric.compose.disturbance_channels`.
    offsets : ndarray, shape (T, n, 3)
        Offsets (dx, dy, dth) of (13) active at each time.
    scenario : Scenario
    integrator : dict
        ``method``, ``order``, ``step``, ``output_step``, ``steps``, ``wall_time`` [s] and,
        when estimated, ``error_estimate_states`` / ``error_estimate_errors`` (max abs).
    sources : dict
        Quantity name -> its array, or a function of no argument computing it (replaced by
        the array on first access).
    dtype : str
        ``"float64"`` or ``"float32"`` (:data:`DTYPES`).
    """

    t: np.ndarray
    scenario: Scenario = field(repr=False)
    integrator: Mapping[str, Any] = field(default_factory=dict)
    sources: dict = field(default_factory=dict, repr=False)
    dtype: str = "float64"

    def _get(self, name: str) -> np.ndarray:
        if name not in self.sources:
            raise QuantityNotStored(f"this trajectory does not store {name!r} (stored: "
                                    f"{', '.join(self.stored) or 'none'}); simulate with quantities including it")
        value = self.sources[name]
        if callable(value):
            value = np.asarray(value()).astype(self.dtype, copy=False)
            value.flags.writeable = False
            self.sources[name] = value
        return value

    def with_arrays(self, **arrays: np.ndarray) -> "Trajectory":
        """A copy with some arrays (names of :data:`QUANTITIES`) replaced (e.g. deliberately broken ones in tests)."""
        unknown = [k for k in arrays if k not in QUANTITIES]
        if unknown:
            raise ValueError(f"unknown trajectory arrays {unknown}; expected names out of {', '.join(QUANTITIES)}")
        return Trajectory(self.t, self.scenario, self.integrator, {**self.sources, **arrays}, self.dtype)

    @property
    def stored(self) -> tuple[str, ...]:
        """The quantities this trajectory holds (:data:`QUANTITIES`)."""
        return tuple(q for q in QUANTITIES if q in self.sources)

    @property
    def states(self) -> np.ndarray:
        return self._get("states")

    @property
    def errors(self) -> np.ndarray:
        return self._get("errors")

    @property
    def commands(self) -> np.ndarray:
        return self._get("commands")

    @property
    def velocities(self) -> np.ndarray:
        return self._get("velocities")

    @property
    def disturbance(self) -> np.ndarray:
        return self._get("disturbance")

    @property
    def offsets(self) -> np.ndarray:
        return self._get("offsets")

    @property
    def n(self) -> int:
        """Number of robots."""
        return self.scenario.n

    def __repr__(self) -> str:
        sc = self.scenario
        return (f"Trajectory({sc.name!r}: {sc.model} model, {self.n} robots, t in [{self.t[0]:g}, {self.t[-1]:g}] s, "
                f"{self.t.size} samples)")

    def _repr_html_(self) -> str:
        """A notebook summary: the set-up, the integrator, per robot the peak and final errors."""
        sc = self.scenario
        ref = sc.spec.reference
        integ = ", ".join(f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {v}"
                          for k, v in self.integrator.items() if k in ("method", "step", "rtol", "atol", "steps"))
        rows = "".join(
            f"<tr><td>R{i + 1}</td>" + "".join(f"<td>{v:.3g}</td>" for v in np.max(np.abs(self.errors[:, i]), axis=0))
            + "".join(f"<td>{v:.3g}</td>" for v in np.abs(self.errors[-1, i])) + "</tr>"
            for i in range(min(self.n, 20)))
        more = f"<p>... and {self.n - 20} more robots</p>" if self.n > 20 else ""
        head = "".join(f"<th>{h}</th>" for h in ("robot", "peak |e_x| [m]", "peak |e_y| [m]", "peak |e_&theta;| [rad]",
                                                 "final |e_x| [m]", "final |e_y| [m]", "final |e_&theta;| [rad]"))
        return (f"<div><b>Trajectory</b> {html.escape(sc.name)}: {html.escape(sc.model)} model, {self.n} robots, "
                f"v0 = {html.escape(str(ref.v0))} m/s, w0 = {html.escape(str(ref.w0))} rad/s, "
                f"t in [{self.t[0]:g}, {self.t[-1]:g}] s ({self.t.size} samples; {html.escape(integ)})"
                f"<table><tr>{head}</tr>{rows}</table>{more}</div>")

    def to_pandas(self) -> Any:
        """The run as a :class:`pandas.DataFrame`, one row per sample time (pandas is optional).

        Index ``t`` [s]; columns ``<state>_<i>`` for R0..Rn (e.g. ``x_0``, ``th_3``), the
        errors ``e_x_<i>``, ``e_y_<i>``, ``e_th_<i>``, the velocities ``v_<i>``, ``w_<i>`` (state
        columns already, for a model with velocity states, whose commands are then given
        as ``<input>_cmd_<i>``), the offsets ``dx_<i>``, ``dy_<i>``, ``dth_<i>`` and the disturbance
        ``d_<channel>_<i>`` (only the channels that are ever non-zero), for robots i = 1..n.

        Raises
        ------
        ImportError
            pandas is not installed (``pip install pandas``).
        """
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("Trajectory.to_pandas needs pandas: pip install pandas") from None
        model = numeric_model(self.scenario.model)
        cols: dict[str, np.ndarray] = {}
        for i in range(self.n + 1):
            for k, name in enumerate(model.plant_state):
                cols[f"{name}_{i}"] = self.states[:, i, k]
        per_robot = [(("e_x", "e_y", "e_th"), self.errors)]
        if model.velocity_states:  # v, w are states (columns above); the commands are forces
            per_robot.append((tuple(f"{u}_cmd" for u in model.input_names), self.commands))
        else:
            per_robot.append((("v", "w"), self.velocities))
        per_robot.append((("dx", "dy", "dth"), self.offsets))
        for names, arr in per_robot:
            for i in range(self.n):
                for k, name in enumerate(names):
                    cols[f"{name}_{i + 1}"] = arr[:, i, k]
        for k, ch in enumerate(disturbance_channels(self.scenario.model)):
            for i in range(self.n):
                if np.any(self.disturbance[:, i, k]):
                    cols[f"d_{ch}_{i + 1}"] = self.disturbance[:, i, k]
        return pd.DataFrame(cols, index=pd.Index(self.t, name="t"))


def split_observations(scenario: Scenario, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Observations ``Y`` (..., 7n, T) -> errors (..., T, n, 3), commands and velocities (..., T, n, 2)."""
    n = scenario.n
    T = Y.shape[-1]
    lead = Y.shape[:-2]
    e = Y[..., 0:3 * n, :].reshape(*lead, n, 3, T)
    u = Y[..., 3 * n:5 * n, :].reshape(*lead, n, 2, T)
    v = Y[..., 5 * n:7 * n, :].reshape(*lead, n, 2, T)
    move = lambda a: np.moveaxis(a, -1, -3)  # noqa: E731 - (..., n, c, T) -> (..., T, n, c)
    return move(e), move(u), move(v)



def formation_times(t: np.ndarray, errors: np.ndarray, start: float, end: float, tol: float,
                    *, closed: bool = True) -> np.ndarray:
    """Time after ``start`` from which each robot stays in formation until ``end``.

    A robot is in formation when max(|e_x|, |e_y|, |e_th|) <= ``tol``.  Returns, per
    robot (last axis of ``errors[..., n, 3]``), the first sample time t* in the phase
    such that the condition holds at every later sample of the phase, minus ``start``;
    NaN when it does not hold at the phase's last sample.  The phase is [start, end]
    (``closed``) or [start, end) (a phase ending at a switch: the sample at the switch
    already uses the new offsets).  ``errors`` has shape (T, ..., n, 3).
    """
    mask = (t >= start - GRID_TOL) & ((t <= end + GRID_TOL) if closed else (t < end - GRID_TOL))
    tt, ee = t[mask], np.max(np.abs(errors[mask]), axis=-1)  # (T', ..., n)
    bad = ee > tol
    last_bad = np.where(bad.any(axis=0), bad.shape[0] - 1 - np.argmax(bad[::-1], axis=0), -1)
    out = np.full(last_bad.shape, np.nan)
    ok = last_bad < bad.shape[0] - 1
    out[ok] = tt[last_bad[ok] + 1] - start
    return out


def summarize(traj: Trajectory) -> dict[str, Any]:
    """Per-robot summary: formation times, peak and steady-state errors, peak commands.

    * ``formation_time`` per phase: :func:`formation_times` with the scenario's
      ``formation_tolerance`` (relative to the phase start; ``None`` if not reached);
    * ``peak_error``: max |e_x|, |e_y|, |e_th| over the run;
    * ``steady_state_error`` per phase: max |e_x|, |e_y|, |e_th| over the last
      ``steady_window`` seconds of the phase;
    * ``peak_velocity``: max |v|, |w| of :attr:`Trajectory.velocities`;
      a model with velocity states (whose commands are not velocities, e.g. the forces
      of (26)) also ``peak_force`` (max |u1|, |u2|); each only when the trajectory stores
      those quantities (``errors`` it must store).
    """
    sc = traj.scenario
    model = numeric_model(sc.model)
    phases = []
    for start, end, _ in sc.phases():
        ft = formation_times(traj.t, traj.errors, start, end, sc.formation_tolerance, closed=end >= sc.duration)
        window = (traj.t >= max(start, end - sc.steady_window) - GRID_TOL) & (traj.t <= end + GRID_TOL)
        if end < sc.duration:  # the sample at a switch already belongs to the next phase
            window &= traj.t < end - GRID_TOL
        steady = np.max(np.abs(traj.errors[window]), axis=0)
        phases.append({"start": start, "end": end, "formation_time": ft, "steady": steady})
    robots = []
    peak = np.max(np.abs(traj.errors), axis=0)
    stored = traj.stored
    peak_vel = np.max(np.abs(traj.velocities), axis=0) if "velocities" in stored else None
    peak_u = np.max(np.abs(traj.commands), axis=0) if "commands" in stored and model.velocity_states else None
    nan = lambda v: None if not np.isfinite(v) else float(v)  # noqa: E731
    for i in range(traj.n):
        row: dict[str, Any] = {
            "robot": i + 1,
            "formation_time": [nan(p["formation_time"][i]) for p in phases],
            "peak_error": dict(zip(("x", "y", "th"), map(float, peak[i]))),
            "steady_state_error": [dict(zip(("x", "y", "th"), map(float, p["steady"][i]))) for p in phases],
        }
        if peak_vel is not None:
            row["peak_velocity"] = dict(zip(("v", "w"), map(float, peak_vel[i])))
        if peak_u is not None:  # the commands are not the velocities: report them too
            row["peak_force"] = dict(zip(model.input_names, map(float, peak_u[i])))
        robots.append(row)
    all_ft = [p["formation_time"] for p in phases]
    return {
        "scenario": sc.describe(),
        "integrator": dict(traj.integrator),
        "definitions": {
            "formation_time": f"first time after the phase start from which max(|e_x|,|e_y|,|e_th|) <= "
                              f"{sc.formation_tolerance:g} until the phase end (null: not reached)",
            "steady_state_error": f"max |e| over the last {sc.steady_window:g} s of each phase",
        },
        "phases": [{"start": p["start"], "end": p["end"],
                    "formation_time": None if np.isnan(ft).any() else float(np.max(ft))}
                   for p, ft in zip(phases, all_ft)],
        "robots": robots,
    }


