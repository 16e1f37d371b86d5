"""Simulation scenarios: a validated spec plus everything a run needs.

A :class:`Scenario` holds the closed loop (a :class:`~formation_verify.spec.Spec`),
the initial conditions, the formation schedule (offsets of (13) switching at given
times), additive bounded disturbances, the duration and the integrator settings.

* :func:`paper` - the set-up of the paper's Section 4 (5 robots, triangle then line
  at t = 70 s, v0 = 15, w0 = 3, the printed gains, 120 s, optionally the Gaussian
  disturbance on R2's kinematics);
* :func:`chain` - a chain of ``n`` robots in a column, seeded initial poses;
* :func:`scenario_from_spec` - reads the optional ``[simulation]``, ``[schedule]``
  and ``[disturbance]`` sections of a spec file (schema in ``docs/simulation.md``).

Defaults where the paper is silent (all configurable): R0 starts at (0, 0, 0); the
dynamic model starts at rest (v_i = w_i = 0); the disturbance is held piecewise
constant over a sample time of 0.01 s, drawn from N(0, (0.5/3)^2) and clipped to
+-0.5 (seed 0); m_i = j_i = 1 (from :func:`~formation_verify.spec.paper_spec`).
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, replace
from typing import Any, Mapping, Sequence

import numpy as np

from formation_verify.errors import SpecError
from formation_verify.expr import parse_constant
from formation_verify.defaults import (ADAPTIVE_ATOL, ADAPTIVE_MAX_STEP, ADAPTIVE_RTOL, FIXED_STEP, FORMATION_TOLERANCE,
                                       GRID_TOL, MAX_DURATION, MAX_FIXED_STEPS, MAX_INTEGER, STEADY_WINDOW)
from formation_verify.numeric.compose import disturbance_channels
from formation_verify.numeric.model_view import model_names, numeric_model
from formation_verify.numeric.runge_kutta import ADAPTIVE_METHODS, RK_METHODS
from formation_verify.spec import (DEFAULT_MODEL, PAPER_LINE_OFFSETS, Formation, Gains, Reference, Spec, paper_spec)

__all__ = [
    "default_method",
    "PAPER_INITIAL_POSES",
    "PAPER_SWITCH_TIME",
    "DISTURBANCE_KINDS",
    "COORDINATES",
    "Switch",
    "Disturbance",
    "PAPER_DISTURBANCE",
    "PAPER_DISTURBANCE_STEP",
    "with_paper_disturbance",
    "Scenario",
    "paper",
    "chain",
    "chain_formation",
    "seeded_initial_poses",
    "poses_with_errors",
    "scenario_from_spec",
]

#: Initial poses (x, y, th) of R1..R5 printed in Section 4.
PAPER_INITIAL_POSES: tuple[tuple[float, float, float], ...] = (
    (0.0, -1.0, math.pi / 7), (-0.5, 2.0, math.pi / 5), (-1.0, -0.5, math.pi / 4),
    (-1.0, 1.0, math.pi / 8), (1.0, 0.5, math.pi / 6))
#: The triangle -> line switch of Section 4 [s].
PAPER_SWITCH_TIME = 70.0
#: Disturbance signal kinds.
DISTURBANCE_KINDS = ("gaussian", "uniform", "constant")
#: Coordinates an adaptive run integrates in: ``"errors"`` - the pair error dynamics (16)/(27) along the
#: tree, R0 on its own, global poses reconstructed (:mod:`formation_verify.numeric.error_coordinates`);
#: ``"global"`` - the closed loop (1)+(15) / (22)+(26) in global coordinates; ``"auto"`` - errors for an
#: adaptive run without disturbances, else global.
COORDINATES = ("auto", "global", "errors")

_SIMULATION_KEYS = ("duration", "method", "step", "output_step", "rtol", "atol", "r0_pose", "initial_poses",
                    "initial_velocities", "seed", "formation_tolerance", "steady_window", "coordinates")
_DISTURBANCE_KEYS = ("seed", "sample_time", "signals")
_SIGNAL_KEYS = ("robot", "channel", "kind", "std", "bound", "value")
_SCHEDULE_KEYS = ("switches",)
_SWITCH_KEYS = ("time", "offsets")


# -- validation helpers ----------------------------------------------------------------
def _float(value: Any, key: str) -> float:
    """A finite float from a number or a constant expression string (``"pi/7"``)."""
    if isinstance(value, (list, tuple, Mapping)):
        raise SpecError(key, "expected a number, got a " + ("table" if isinstance(value, Mapping) else "list"))
    if isinstance(value, float) and not math.isfinite(value):
        raise SpecError(key, f"expected a finite number, got {value!r}")
    return float(parse_constant(value, key=key))


def _positive(value: Any, key: str) -> float:
    number = _float(value, key)
    if number <= 0:
        raise SpecError(key, f"expected a positive number, got {number:g}")
    return number


def _nonnegative(value: Any, key: str) -> float:
    number = _float(value, key)
    if number < 0:
        raise SpecError(key, f"expected a number >= 0, got {number:g}")
    return number


def _int(value: Any, key: str, low: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise SpecError(key, f"expected an integer, got {value!r}")
    if low is not None and value < low:
        raise SpecError(key, f"expected an integer >= {low}, got {value}")
    if abs(value) > MAX_INTEGER:
        raise SpecError(key, f"integer exceeds the limit {MAX_INTEGER}")
    return int(value)


def _rows(value: Any, count: int, width: int, key: str) -> tuple[tuple[float, ...], ...]:
    if not isinstance(value, (list, tuple)):
        raise SpecError(key, f"expected a list of {count} rows of {width} numbers")
    if len(value) != count:
        raise SpecError(key, f"expected {count} rows (one per robot), got {len(value)}")
    out = []
    for k, row in enumerate(value):
        if not isinstance(row, (list, tuple)) or len(row) != width:
            raise SpecError(f"{key}[{k}]", f"expected {width} numbers")
        out.append(tuple(_float(v, f"{key}[{k}][{j}]") for j, v in enumerate(row)))
    return tuple(out)


def _table(value: Any, key: str, allowed: Sequence[str]) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise SpecError(key, "expected a table")
    for name in value:
        if name not in allowed:
            raise SpecError(f"{key}.{name}", f"unknown key; expected one of {', '.join(allowed)}")
    return value



def _tables(section: Mapping[str, Any], dotted: str, what: str, allowed) -> list[tuple[str, dict]]:
    """The list of tables ``section[name]`` (e.g. ``schedule.switches``), each validated, with its dotted key."""
    raw = section.get(dotted.rsplit(".", 1)[1], [])
    if not isinstance(raw, (list, tuple)):
        raise SpecError(dotted, f"expected a list of {what} tables")
    return [(f"{dotted}[{k}]", _table(item, f"{dotted}[{k}]", allowed)) for k, item in enumerate(raw)]

def _multiple(value: float, unit: float) -> bool:
    k = round(value / unit)
    return k >= 1 and abs(k * unit - value) <= GRID_TOL * max(1.0, value)


# -- schedule and disturbances ---------------------------------------------------------
@dataclass(frozen=True)
class Switch:
    """From ``time`` on, the offsets (dx, dy, dth) of (13) are ``offsets`` (one row per robot)."""

    time: float
    offsets: tuple[tuple[float, float, float], ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "time", _positive(self.time, "schedule.switches.time"))
        if not isinstance(self.offsets, (list, tuple)):
            raise SpecError("schedule.switches.offsets", "expected a list of [dx, dy, dth] rows")
        object.__setattr__(self, "offsets", _rows(self.offsets, len(self.offsets), 3, "schedule.switches.offsets"))


@dataclass(frozen=True)
class Disturbance:
    """An additive bounded disturbance on one channel of one robot.

    Parameters
    ----------
    robot : int
        1-based robot index.
    channel : str
        One of :func:`~formation_verify.numeric.compose.disturbance_channels` of the model:
        ``v``/``w`` add to the velocities driving the kinematics (1)/(22a-c),
        ``x``/``y``/``th`` to the pose derivatives, ``v_dot``/``w_dot`` to (22d-e).
    kind : {"gaussian", "uniform", "constant"}
        Gaussian N(0, std^2) clipped to [-bound, bound]; uniform on [-bound, bound];
        constant ``value`` (|value| <= bound).  Samples are held over the scenario's
        ``disturbance_sample_time``.
    std, bound, value : float
    """

    robot: int
    channel: str = "v"
    kind: str = "gaussian"
    std: float = 0.5 / 3
    bound: float = 0.5
    value: float = 0.0

    def __post_init__(self) -> None:
        _int(self.robot, "disturbance.signals.robot", 1)
        if self.kind not in DISTURBANCE_KINDS:
            raise SpecError("disturbance.signals.kind",
                            f"expected one of {', '.join(DISTURBANCE_KINDS)}, got {self.kind!r}")
        channels = _all_channels()
        if self.channel not in channels:
            raise SpecError("disturbance.signals.channel", f"expected one of "
                            f"{', '.join(channels)}, got {self.channel!r}")
        object.__setattr__(self, "std", _nonnegative(self.std, "disturbance.signals.std"))
        object.__setattr__(self, "bound", _positive(self.bound, "disturbance.signals.bound"))
        object.__setattr__(self, "value", _float(self.value, "disturbance.signals.value"))
        if abs(self.value) > self.bound:
            raise SpecError("disturbance.signals.value", f"|{self.value:g}| exceeds the bound {self.bound:g}")


def _all_channels() -> tuple[str, ...]:
    """Every disturbance channel of some declared model (a Disturbance is checked against its model later)."""
    out: list[str] = []
    for name in model_names():
        out += [c for c in disturbance_channels(name) if c not in out]
    return tuple(out)


#: The paper's robustness disturbance (Section 4): a zero-mean Gaussian delta_v on R2's
#: kinematics (channel ``v``), std 0.5/3, clipped to +-0.5 (the defaults of :class:`Disturbance`).
PAPER_DISTURBANCE = Disturbance(robot=2, channel="v")
#: Hold time of the paper's disturbance samples [s]; the integrator step is reduced to it.
PAPER_DISTURBANCE_STEP = 0.01


def with_paper_disturbance(scenario: "Scenario", *, key: str = "disturbance") -> "Scenario":
    """``scenario`` plus :data:`PAPER_DISTURBANCE`, with the step reduced to :data:`PAPER_DISTURBANCE_STEP`.

    The step is reduced only when it is larger and the output grid stays a multiple of it,
    so that each sample is held exactly.  SpecError (``key``) for fewer than 2 robots.
    """
    if scenario.n < 2:
        raise SpecError(key, f"the paper's disturbance acts on R2, but there is {scenario.n} robot")
    step = scenario.step
    if step > PAPER_DISTURBANCE_STEP and round(scenario.output_step / PAPER_DISTURBANCE_STEP, 9).is_integer():
        step = PAPER_DISTURBANCE_STEP
    return scenario.with_options(disturbances=scenario.disturbances + (PAPER_DISTURBANCE,), step=step)


# -- scenario --------------------------------------------------------------------------
@dataclass(frozen=True)
class Scenario:
    """Everything one simulation run needs.

    Parameters
    ----------
    spec : Spec
        Closed loop, reference, gains and the formation used from t = 0.
    initial_poses : tuple of (x, y, th)
        One row per robot R1..Rn.
    r0_pose : (x, y, th)
        Initial pose of the reference vehicle R0 (paper: not given; default (0, 0, 0)).
    initial_velocities : tuple of (v, w)
        Dynamic model only, one row per robot (default: at rest).
    switches : tuple of Switch
        Offsets switching at increasing times in (0, duration).
    disturbances : tuple of Disturbance
    disturbance_seed : int
    disturbance_sample_time : float
        Hold time of each disturbance sample [s]; a multiple of ``step``.
    duration : float
        Simulated time [s]; a multiple of ``output_step``.
    method : {"dop853", "rk4", "dop853-adaptive"}, optional
        Explicit Runge-Kutta method (:data:`~formation_verify.numeric.RK_METHODS`):
        fixed step, or DOP853 with error control (:mod:`formation_verify.numeric.adaptive`).
        Default (None): :func:`default_method` -- ``"dop853-adaptive"`` (the fast path, in error
        coordinates), or ``"dop853"`` with disturbances (each sample is held over fixed steps).
    step : float, optional
        Integrator step h [s]; for ``"dop853-adaptive"`` the largest step, independent of
        ``output_step`` (the output times are interpolated by the dense output).  Default:
        :data:`~formation_verify.defaults.FIXED_STEP` for the fixed-step methods,
        :data:`~formation_verify.defaults.ADAPTIVE_MAX_STEP` for ``"dop853-adaptive"``.
    rtol, atol : float
        Relative and absolute local error tolerances of ``"dop853-adaptive"`` (unused
        by the fixed-step methods).
    output_step : float
        Spacing of the stored samples [s]; for the fixed-step methods a multiple of ``step``.
        Switch times must lie on this grid.
    coordinates : {"auto", "global", "errors"}
        What an adaptive run integrates (:data:`COORDINATES`); the fixed-step methods always
        integrate in global coordinates.
    formation_tolerance : float
        A robot "is in formation" when max(|e_x|, |e_y|, |e_th|) <= this (m, rad).
    steady_window : float
        Steady-state errors are the largest over the last ``steady_window`` seconds of
        each phase of the schedule.
    name : str
    """

    spec: Spec
    initial_poses: tuple[tuple[float, float, float], ...]
    r0_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    initial_velocities: tuple[tuple[float, float], ...] | None = None
    switches: tuple[Switch, ...] = ()
    disturbances: tuple[Disturbance, ...] = ()
    disturbance_seed: int = 0
    disturbance_sample_time: float = 0.01
    duration: float = 120.0
    method: str | None = None
    step: float | None = None
    output_step: float = 0.05
    rtol: float = ADAPTIVE_RTOL
    atol: float = ADAPTIVE_ATOL
    formation_tolerance: float = FORMATION_TOLERANCE
    steady_window: float = STEADY_WINDOW
    name: str = "scenario"
    coordinates: str = "auto"

    def __post_init__(self) -> None:
        if not isinstance(self.spec, Spec):
            raise SpecError("spec", f"expected a Spec, got a {type(self.spec).__name__}")
        n = self.spec.robots
        S = "simulation"
        object.__setattr__(self, "initial_poses", _rows(self.initial_poses, n, 3, f"{S}.initial_poses"))
        object.__setattr__(self, "r0_pose", _rows([self.r0_pose], 1, 3, f"{S}.r0_pose")[0])
        nv = len(numeric_model(self.spec.model).velocity_states)
        if nv:
            vel = self.initial_velocities if self.initial_velocities is not None else [(0.0,) * nv] * n
            object.__setattr__(self, "initial_velocities", _rows(vel, n, nv, f"{S}.initial_velocities"))
        elif self.initial_velocities is not None:
            raise SpecError(f"{S}.initial_velocities", f"the {self.spec.model} model has no velocity states")
        duration = _positive(self.duration, f"{S}.duration")
        if duration > MAX_DURATION:
            raise SpecError(f"{S}.duration", f"{duration:g} s exceeds the limit of {MAX_DURATION:g} s")
        if self.method is None:
            object.__setattr__(self, "method", default_method(bool(self.disturbances)))
        if self.method not in RK_METHODS:
            raise SpecError(f"{S}.method", f"expected one of {', '.join(RK_METHODS)}, got {self.method!r}")
        adaptive = self.method in ADAPTIVE_METHODS  # step = largest step; events are hit by segments
        step = _positive((ADAPTIVE_MAX_STEP if adaptive else FIXED_STEP) if self.step is None else self.step,
                         f"{S}.step")
        out = _positive(self.output_step, f"{S}.output_step")
        if not adaptive and not _multiple(out, step):
            raise SpecError(f"{S}.output_step", f"{out:g} s is not a multiple of the step {step:g} s")
        if not _multiple(duration, out):
            raise SpecError(f"{S}.duration", f"{duration:g} s is not a multiple of output_step {out:g} s")
        if duration / step > MAX_FIXED_STEPS:
            raise SpecError(f"{S}.step", f"{duration / step:.3g} steps is too many; use a larger step")
        object.__setattr__(self, "duration", duration)
        object.__setattr__(self, "step", step)
        object.__setattr__(self, "output_step", out)
        object.__setattr__(self, "rtol", _positive(self.rtol, f"{S}.rtol"))
        object.__setattr__(self, "atol", _positive(self.atol, f"{S}.atol"))
        object.__setattr__(self, "formation_tolerance", _positive(self.formation_tolerance,
                                                                  f"{S}.formation_tolerance"))
        object.__setattr__(self, "steady_window", _positive(self.steady_window, f"{S}.steady_window"))
        last = 0.0
        for k, sw in enumerate(self.switches):
            key = f"schedule.switches[{k}]"
            if not isinstance(sw, Switch):
                raise SpecError(key, "expected a Switch")
            if len(sw.offsets) != n:
                raise SpecError(f"{key}.offsets", f"expected {n} rows (one per robot), got {len(sw.offsets)}")
            if not sw.time > last or sw.time >= duration:
                raise SpecError(f"{key}.time", f"{sw.time:g} s must be increasing and inside (0, {duration:g})")
            if not _multiple(sw.time, out):
                raise SpecError(f"{key}.time", f"{sw.time:g} s is not on the output grid (output_step {out:g} s)")
            last = sw.time
        channels = disturbance_channels(self.spec.model)
        for k, dist in enumerate(self.disturbances):
            key = f"disturbance.signals[{k}]"
            if not isinstance(dist, Disturbance):
                raise SpecError(key, "expected a Disturbance")
            if dist.robot > n:
                raise SpecError(f"{key}.robot", f"robot {dist.robot} does not exist; there are {n} robots")
            if dist.channel not in channels:
                raise SpecError(f"{key}.channel", f"the {self.spec.model} model has channels "
                                                  f"{', '.join(channels)}, got {dist.channel!r}")
        _int(self.disturbance_seed, "disturbance.seed", 0)
        ts = _positive(self.disturbance_sample_time, "disturbance.sample_time")
        if self.disturbances and not adaptive and not _multiple(ts, step):
            raise SpecError("disturbance.sample_time", f"{ts:g} s is not a multiple of the step {step:g} s")
        object.__setattr__(self, "disturbance_sample_time", ts)
        if self.coordinates not in COORDINATES:
            raise SpecError(f"{S}.coordinates", f"expected one of {', '.join(COORDINATES)}, got {self.coordinates!r}")
        if self.coordinates == "errors" and not adaptive:
            raise SpecError(f"{S}.coordinates", f"error coordinates need method = \"dop853-adaptive\", got {self.method!r}")
        if self.coordinates == "errors" and self.disturbances:
            raise SpecError(f"{S}.coordinates", "error coordinates do not take disturbances (they act on global "
                                                "poses); use coordinates = \"global\" or \"auto\"")

    # -- derived quantities --
    @property
    def integration_coordinates(self) -> str:
        """``"errors"`` or ``"global"``: what the run integrates (``coordinates`` resolved, :data:`COORDINATES`)."""
        if self.coordinates == "auto":
            return "errors" if self.method in ADAPTIVE_METHODS and not self.disturbances else "global"
        return self.coordinates

    @property
    def n(self) -> int:
        """Number of robots."""
        return self.spec.robots

    @property
    def model(self) -> str:
        """The model's name (:func:`~formation_verify.models.model_names`)."""
        return self.spec.model

    def phases(self) -> list[tuple[float, float, np.ndarray]]:
        """``(start, end, offsets (n, 3))`` of each phase of the schedule."""
        starts = [0.0] + [s.time for s in self.switches]
        ends = starts[1:] + [self.duration]
        offsets = [self.spec.formation.offsets_float] + [np.array(s.offsets, float) for s in self.switches]
        return list(zip(starts, ends, offsets))

    def with_options(self, **changes: Any) -> Scenario:
        """A copy with some fields replaced (validated again)."""
        return replace(self, **changes)

    def describe(self) -> dict[str, Any]:
        """Plain-data description (for the summary JSON)."""
        return {
            "name": self.name, "model": self.model, "robots": self.n,
            "leaders": list(self.spec.formation.leaders),
            "reference": self.spec.reference.as_dict(),
            "duration": self.duration, "r0_pose": list(self.r0_pose),
            "initial_poses": [list(r) for r in self.initial_poses],
            "initial_velocities": None if self.initial_velocities is None else [list(r) for r in
                                                                                self.initial_velocities],
            "switches": [{"time": s.time, "offsets": [list(r) for r in s.offsets]} for s in self.switches],
            "disturbance": {"seed": self.disturbance_seed, "sample_time": self.disturbance_sample_time,
                            "signals": [{"robot": d.robot, "channel": d.channel, "kind": d.kind, "std": d.std,
                                         "bound": d.bound, "value": d.value} for d in self.disturbances]},
            "integrator": {"method": self.method, "step": self.step, "output_step": self.output_step,
                           **({"rtol": self.rtol, "atol": self.atol, "coordinates": self.integration_coordinates}
                              if self.method in ADAPTIVE_METHODS else {})},
            "formation_tolerance": self.formation_tolerance, "steady_window": self.steady_window,
        }


# -- factories --------------------------------------------------------------------------
def default_method(disturbed: bool) -> str:
    """The integrator of a scenario that names none: the fastest path at the documented accuracy.

    ``"dop853-adaptive"`` (rtol :data:`~formation_verify.defaults.ADAPTIVE_RTOL`; in error
    coordinates, whose steps grow once the transient is over: ``benchmarks/bench_simulate.py``),
    or ``"dop853"`` when the scenario has disturbances: a sample every ``disturbance.sample_time``
    would be an event, a restart, of the adaptive run, so the fixed step holds each sample instead.
    """
    return "dop853" if disturbed else "dop853-adaptive"


def paper(model: str = DEFAULT_MODEL, disturbance: bool = False) -> Scenario:
    """The simulation set-up of the paper's Section 4.

    Five robots R0 -> R1 -> ... -> R5 with the printed initial poses, the triangle
    offsets switching to the line at t = 70 s, v0 = 15 m/s, w0 = 3 rad/s, the printed
    gains (:func:`~formation_verify.spec.paper_spec`), 120 s.  With ``disturbance``:
    the robustness run, a zero-mean Gaussian delta_v on R2's kinematics (channel
    ``v``: x_2' = (v_2 + delta_v) cos th_2, y_2' = (v_2 + delta_v) sin th_2), std 0.5/3,
    clipped to +-0.5, held over 0.01 s, seed 0; the integrator step is then 0.01 s so
    that each sample is held exactly.

    Integrated as :func:`chain` is, with ``"dop853-adaptive"`` in error coordinates (rtol
    :data:`~formation_verify.defaults.ADAPTIVE_RTOL`, outputs every 0.05 s from the dense output, the
    switch an event): the fastest path at that accuracy (measured: 2-2.5x the fixed 0.05 s DOP853 step,
    max state error 8.8e-8 kinematic, 9.7e-8 dynamic, against a 1e-13 reference;
    ``benchmarks/bench_simulate.py``).  The disturbed run keeps the fixed step (a sample every 0.01 s
    would be an event, a restart, of the adaptive run).  ``.with_options(method="dop853", step=0.05)``
    gives the fixed-step run.
    """
    spec = paper_spec(model)
    line = tuple(tuple(float(v) for v in row) for row in PAPER_LINE_OFFSETS)
    sc = Scenario(spec, PAPER_INITIAL_POSES, switches=(Switch(PAPER_SWITCH_TIME, line),),
                  name=f"paper-{model}" + ("-disturbed" if disturbance else ""),
                  method=default_method(disturbance))
    return with_paper_disturbance(sc) if disturbance else sc


def chain_formation(n: int, spacing: float = 1.0) -> Formation:
    """Default formation of :func:`chain`: a column, R1 on R0, R_i ``spacing`` m below R_(i-1).

    Offsets (13): (0, 0, 0) for R1 and (0, spacing, 0) for every other robot (global frame).
    """
    n = _int(n, "robots", 1)
    offsets = [(0, 0, 0)] + [(0, parse_constant(spacing, key="spacing"), 0)] * (n - 1)
    return Formation(tuple(range(n)), tuple(offsets))  # type: ignore[arg-type]


def _desired_positions(formation: Formation, r0: Sequence[float]) -> np.ndarray:
    pos = np.zeros((formation.n + 1, 2))
    pos[0] = r0[:2]
    offsets = formation.offsets_float
    for i in formation.order:
        pos[i] = pos[formation.leader(i)] - offsets[i - 1, :2]
    return pos[1:]


def poses_with_errors(formation: Formation, errors: Any, r0_pose: Sequence[float] = (0.0, 0.0, 0.0)) -> list:
    """Initial poses (x, y, th) whose errors (13) rotated by (2) are ``errors[i-1] = (e_x, e_y, e_th)``.

    Inverts (13)+(2) along the tree from R0's pose: ``th_i = th_L - dth - e_th`` and
    ``(x_i, y_i) = (x_L, y_L) - (dx, dy) - R(th_i)^T (e_x, e_y)``.
    """
    pose = {0: np.asarray(r0_pose, dtype=float)}
    offs = formation.offsets_float
    for i in formation.order:
        L = formation.leader(i)
        ex, ey, eth = (float(v) for v in errors[i - 1][:3])
        th = pose[L][2] - offs[i - 1, 2] - eth
        px, py = math.cos(th) * ex - math.sin(th) * ey, math.sin(th) * ex + math.cos(th) * ey
        pose[i] = np.array([pose[L][0] - offs[i - 1, 0] - px, pose[L][1] - offs[i - 1, 1] - py, th])
    return [tuple(float(x) for x in pose[i]) for i in range(1, formation.n + 1)]


def seeded_initial_poses(formation: Formation, seed: int = 0, *, r0_pose: Sequence[float] = (0.0, 0.0, 0.0),
                         position_spread: float = 0.5, heading_spread: float = math.pi / 4
                         ) -> tuple[tuple[float, float, float], ...]:
    """Initial poses near the formation: desired position + U(-0.5, 0.5) m, heading U(-pi/4, pi/4).

    The desired positions follow the offsets (13) from R0's initial position; the
    draw uses ``numpy.random.default_rng(seed)`` (positions first, then headings).
    """
    rng = np.random.default_rng(_int(seed, "simulation.seed", 0))
    pos = _desired_positions(formation, r0_pose) + rng.uniform(-position_spread, position_spread,
                                                               (formation.n, 2))
    th = float(r0_pose[2]) + rng.uniform(-heading_spread, heading_spread, formation.n)
    return tuple((float(p[0]), float(p[1]), float(h)) for p, h in zip(pos, th))


def chain(n: int, model: str = DEFAULT_MODEL, duration: float = 120.0, *, seed: int = 0) -> Scenario:
    """A chain R0 -> R1 -> ... -> Rn in a column (:func:`chain_formation`), seeded initial poses.

    The paper's reference (15, 3) and gains (dynamic: c3 = 12 for R1 and 17 for the
    others, c4 = 5, c5 = c6 = 10, m = j = 1); no schedule switch, no disturbance.
    Integrated with ``"dop853-adaptive"`` in error coordinates (rtol
    :data:`~formation_verify.defaults.ADAPTIVE_RTOL`, atol :data:`~formation_verify.defaults.ADAPTIVE_ATOL`,
    largest step :data:`~formation_verify.defaults.ADAPTIVE_MAX_STEP`, outputs every 0.05 s from the
    dense output): a long chain has a short fast transient that a fixed step must resolve for the
    whole run, and once the errors have converged the error dynamics allow long steps while the
    global poses keep turning with the reference.
    """
    n = _int(n, "robots", 1)
    base = paper_spec(model)
    gains = numeric_model(base.model).paper_gains(n)
    if gains is None:
        raise SpecError("model", f"the {base.model} model has no paper gains; build its Spec and Scenario directly")
    formation = chain_formation(n)
    spec = Spec(base.model, n, Reference("15", "3"), Gains.from_user(gains, n, base.model), formation,
                source="chain")
    return Scenario(spec, seeded_initial_poses(formation, seed), duration=duration, name=f"chain{n}-{model}")


# -- from a spec file -------------------------------------------------------------------
def scenario_from_spec(spec: Spec, *, name: str | None = None) -> Scenario:
    """Build a :class:`Scenario` from a spec and its optional sections.

    ``[simulation]``: ``duration``, ``method``, ``step``, ``output_step``, ``r0_pose``,
    ``initial_poses`` (default: :func:`seeded_initial_poses` with ``seed``),
    ``initial_velocities``, ``seed``, ``formation_tolerance``, ``steady_window``.
    ``[schedule]``: ``switches = [{time = 70, offsets = [[dx, dy, dth], ...]}, ...]``.
    ``[disturbance]``: ``seed``, ``sample_time``, ``signals = [{robot, channel, kind,
    std, bound, value}, ...]``.  With signals and neither ``step`` nor ``output_step``
    given, the step defaults to 0.01 s.  Every key is validated; errors name the dotted key.
    """
    extra = spec.extra
    sim = _table(extra.get("simulation", {}), "simulation", _SIMULATION_KEYS)
    sched = _table(extra.get("schedule", {}), "schedule", _SCHEDULE_KEYS)
    dist = _table(extra.get("disturbance", {}), "disturbance", _DISTURBANCE_KEYS)
    kw: dict[str, Any] = {}
    for key in ("duration", "step", "output_step", "rtol", "atol", "formation_tolerance", "steady_window"):
        if key in sim:
            kw[key] = _float(sim[key], f"simulation.{key}")
    for key in ("method", "coordinates"):
        if key in sim:
            kw[key] = sim[key] if isinstance(sim[key], str) else repr(sim[key])
    r0 = _rows([sim["r0_pose"]], 1, 3, "simulation.r0_pose")[0] if "r0_pose" in sim else (0.0, 0.0, 0.0)
    seed = _int(sim.get("seed", 0), "simulation.seed", 0)
    if "initial_poses" in sim:
        poses = _rows(sim["initial_poses"], spec.robots, 3, "simulation.initial_poses")
    else:
        poses = seeded_initial_poses(spec.formation, seed, r0_pose=r0)
    if "initial_velocities" in sim:
        nv = len(numeric_model(spec.model).velocity_states)
        if not nv:
            raise SpecError("simulation.initial_velocities", f"the {spec.model} model has no velocity states")
        kw["initial_velocities"] = _rows(sim["initial_velocities"], spec.robots, nv, "simulation.initial_velocities")
    switches = []
    for key, raw in _tables(sched, "schedule.switches", "{time, offsets}", _SWITCH_KEYS):
        for need in _SWITCH_KEYS:
            if need not in raw:
                raise SpecError(f"{key}.{need}", "missing")
        time = _positive(raw["time"], f"{key}.time")
        switches.append(Switch(time, _rows(raw["offsets"], spec.robots, 3, f"{key}.offsets")))
    signals = []
    for key, raw in _tables(dist, "disturbance.signals", "{robot, channel, ...}", _SIGNAL_KEYS):
        if "robot" not in raw:
            raise SpecError(f"{key}.robot", "missing")
        robot = _int(raw["robot"], f"{key}.robot", 1)
        if robot > spec.robots:
            raise SpecError(f"{key}.robot", f"robot {robot} does not exist; there are {spec.robots} robots")
        args: dict[str, Any] = {"robot": robot}
        for name in ("channel", "kind"):
            if name in raw:
                if not isinstance(raw[name], str):
                    raise SpecError(f"{key}.{name}", f"expected a string, got {raw[name]!r}")
                args[name] = raw[name]
        for name in ("std", "bound", "value"):
            if name in raw:
                args[name] = _float(raw[name], f"{key}.{name}")
        try:
            signals.append(Disturbance(**args))
        except SpecError as err:
            raise SpecError(err.key.replace("disturbance.signals", key), err.problem) from None
    if signals and "step" not in kw and "output_step" not in kw:
        kw["step"] = PAPER_DISTURBANCE_STEP  # as paper(disturbance=True): each 0.01 s sample held exactly
    if "seed" in dist:
        kw["disturbance_seed"] = _int(dist["seed"], "disturbance.seed", 0)
    if "sample_time" in dist:
        kw["disturbance_sample_time"] = _positive(dist["sample_time"], "disturbance.sample_time")
    return Scenario(spec, poses, r0_pose=r0, switches=tuple(switches), disturbances=tuple(signals),
                    name=name or str(spec.source), **kw)
