"""Gain bounds: the certified closed-loop rate over a grid of gains and reference parameters.

Every grid point is a complete set-up (the base spec with the swept values substituted) and is
decided by :func:`formation_verify.certification.pipeline.certify` itself: hypotheses, exact
Lyapunov certificates of (20)/(32) and (17b)/(30) for every distinct gain set, and the cascade
envelope of Theorem 6.1, whose closed-loop rate is ``min_i min(l1_i, l2_i, 0.95 max(l1_i, l2_i))``
over the robots.  A point that is not certified has rate 0.  Because the certified rate never
exceeds the true one, the reported region (certified, rate >= target) is an inner approximation
of the set of parameters achieving the target.

Axes (:func:`axis`)
-------------------
``c2``
    gain ``c2`` of every robot;
``R3.c2``
    gain ``c2`` of robot R3 only (robots are numbered 1..n as in the paper);
``a``
    any other name is a reference parameter: it must appear in the reference templates
    (``reference={"w0": "a*sin(t)"}``), e.g. the amplitude of ``w0``.

Grid values are exact rationals ``lo + k (hi - lo) / (n - 1)``.  The work runs through
:func:`formation_verify.parallel.map_tasks` in two stages: first every distinct subsystem of the
grid (a gain set of one robot, and w0 where the matrix depends on it) is selected once
(:func:`~formation_verify.certification.subsystem.select_certificate`: the LMI or periodic
solve and the exact re-check), then the grid points are certified with those selections shipped
to every worker (:func:`~formation_verify.certification.subsystem.remember`).  So no two workers
solve the same subsystem, and a sweep on a cluster returns exactly the serial numbers.
"""
from __future__ import annotations

import contextlib
import math
import re
import time
import uuid
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import sympy as sp

from formation_verify.certification.family import SUBSYSTEMS, family, gain_dependence
from formation_verify.certification.pipeline import CertifyOptions, certify, options_from_spec
from formation_verify.certification.subsystem import remember, select_certificate
from formation_verify.defaults import MAX_MAGNITUDE, SWEEP_BATCH, SWEEP_MAX_AXIS_POINTS, SWEEP_MAX_BATCH
from formation_verify.errors import SpecError
from formation_verify.expr import parse_constant, parse_expression
from formation_verify.models import get_model
from formation_verify.parallel import Backend, Session, map_tasks
from formation_verify.spec import Gains, Reference, Spec

__all__ = ["Axis", "SweepPoint", "SweepResult", "axis", "grid", "sweep", "REFERENCE_KEYS"]

#: Reference velocities that a sweep may replace by a template with parameters.
REFERENCE_KEYS = ("v0", "w0")

_ROBOT_GAIN = re.compile(r"^R(\d+)\.([A-Za-z_]\w*)$")


def grid(lo: Any, hi: Any, n: Any, key: str) -> tuple[sp.Rational, ...]:
    """The exact grid ``lo + k (hi - lo) / (n - 1)``, k = 0..n-1 (``lo``, ``hi`` read exactly: "0.1" is 1/10).

    Raises ``SpecError(key, ...)`` unless ``0 < lo < hi <= MAX_MAGNITUDE`` and
    ``2 <= n <= SWEEP_MAX_AXIS_POINTS``.
    """
    bounds = f"expected 0 < LO < HI <= {MAX_MAGNITUDE:g} and 2 <= N <= {SWEEP_MAX_AXIS_POINTS}"
    try:
        a = parse_constant(lo, key=key)
        b = parse_constant(hi, key=key)
    except SpecError:
        raise SpecError(key, f"{bounds}, got LO = {lo!r}, HI = {hi!r}") from None
    if isinstance(n, bool) or not isinstance(n, int):
        raise SpecError(key, f"{bounds}, got N = {n!r}")
    if not (a.is_Rational and b.is_Rational) or not (0 < a < b <= MAX_MAGNITUDE) or not 2 <= n <= SWEEP_MAX_AXIS_POINTS:
        raise SpecError(key, f"{bounds}, got {lo}:{hi}:{n}")
    return tuple(a + (b - a) * sp.Rational(k, n - 1) for k in range(n))


@dataclass(frozen=True)
class Axis:
    """One swept quantity and its exact grid.

    Attributes
    ----------
    name : str
        As written: ``"c2"`` (every robot), ``"R3.c2"`` (robot 3) or a reference parameter.
    values : tuple of sympy.Rational
    gain : str or None
        The gain (None: a reference parameter).
    robot : int or None
        The robot whose gain is swept (None: every robot).
    """

    name: str
    values: tuple[sp.Rational, ...]
    gain: str | None = None
    robot: int | None = None

    @property
    def is_gain(self) -> bool:
        return self.gain is not None

    @property
    def floats(self) -> np.ndarray:
        return np.array([float(v) for v in self.values])

    @property
    def label(self) -> str:
        """Axis label: ``gain c2``, ``gain c2 of R3`` or ``parameter a``."""
        if self.gain is None:
            return f"parameter {self.name}"
        return f"gain {self.gain}" + ("" if self.robot is None else f" of R{self.robot}")


def axis(spec: Spec, name: str, values: Sequence[sp.Rational], *, parameters: Sequence[str] = (),
         key: str = "--x") -> Axis:
    """The axis ``name`` of ``spec`` (see the module docstring); ``parameters``: the reference parameters.

    Raises ``SpecError(key, ...)`` for an unknown gain, a robot outside 1..n, or a name that is
    neither a gain nor one of ``parameters``.
    """
    gains = tuple(get_model(spec.model).gains) + tuple(get_model(spec.model).parameters)
    name = name.strip()
    values = tuple(values)
    m = _ROBOT_GAIN.match(name)
    if m:
        i, g = int(m.group(1)), m.group(2)
        if g not in gains:
            raise SpecError(key, f"{g!r} is not a gain of the {spec.model} model ({', '.join(gains)})")
        if not 1 <= i <= spec.robots:
            raise SpecError(key, f"robot R{i} does not exist: the set-up has robots R1..R{spec.robots}")
        return Axis(name, values, g, i)
    if name in gains:
        return Axis(name, values, name, None)
    if name in parameters:
        return Axis(name, values)
    known = f"; reference parameters: {', '.join(parameters)}" if parameters else \
        " (or a reference parameter of a --w0/--v0 template)"
    raise SpecError(key, f"unknown axis {name!r}: expected a gain of the {spec.model} model ({', '.join(gains)}), "
                         f"R<i>.<gain> for robot i in 1..{spec.robots}{known}")


@dataclass(frozen=True)
class SweepPoint:
    """One grid point: the certified closed-loop rate (0 if not certified) and why not."""

    rate: float
    certified: bool
    reason: str | None = None


@dataclass(frozen=True)
class SweepResult:
    """Certified closed-loop rates ``rates[iy, ix]`` over the grid ``x`` x ``y``.

    ``xs``, ``ys`` are the grid values as floats, ``points[iy][ix]`` the :class:`SweepPoint` s,
    ``target`` the target rate of the reported region.
    """

    x: Axis
    y: Axis
    points: tuple[tuple[SweepPoint, ...], ...]
    target: float
    model: str
    reference: Mapping[str, str] = field(default_factory=dict)
    backend: str = "serial"
    wall_time: float = 0.0

    @property
    def xname(self) -> str:
        return self.x.name

    @property
    def yname(self) -> str:
        return self.y.name

    @property
    def xs(self) -> np.ndarray:
        return self.x.floats

    @property
    def ys(self) -> np.ndarray:
        return self.y.floats

    @property
    def rates(self) -> np.ndarray:
        return np.array([[p.rate for p in row] for row in self.points], dtype=float)

    @property
    def certified(self) -> np.ndarray:
        return np.array([[p.certified for p in row] for row in self.points], dtype=bool)

    @property
    def size(self) -> int:
        return len(self.x.values) * len(self.y.values)

    @property
    def best(self) -> tuple[float, float, float]:
        """(x, y, rate) of the grid point with the largest certified rate (the first in row order on ties)."""
        iy, ix = np.unravel_index(int(np.argmax(self.rates)), self.rates.shape)
        return float(self.xs[ix]), float(self.ys[iy]), float(self.rates[iy, ix])

    def in_region(self, target: float | None = None) -> np.ndarray:
        """Mask of the grid points certified with rate >= ``target`` (default: the sweep's target)."""
        tau = self.target if target is None else target
        return self.certified & (self.rates >= tau)

    def region(self, target: float | None = None) -> list[tuple[float, float]]:
        """Grid points (x, y) certified at or above ``target`` (default: the sweep's target)."""
        return [(float(self.xs[ix]), float(self.ys[iy])) for iy, ix in zip(*np.nonzero(self.in_region(target)))]

    def count_at_least(self, target: float) -> int:
        """How many grid points are certified with rate >= ``target``."""
        return int(np.count_nonzero(self.in_region(target)))

    def rows(self) -> list[dict[str, Any]]:
        """One row per grid point (x, y, rate, certified, in_region, reason), in row order (y outer)."""
        region = self.in_region()
        out = []
        for iy, row in enumerate(self.points):
            for ix, p in enumerate(row):
                out.append({self.xname: float(self.xs[ix]), self.yname: float(self.ys[iy]),
                            f"{self.xname}_exact": sp.sstr(self.x.values[ix]),
                            f"{self.yname}_exact": sp.sstr(self.y.values[iy]), "rate": p.rate,
                            "certified": p.certified, "in_region": bool(region[iy, ix]), "reason": p.reason or ""})
        return out

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary: axes, target, best point, certified region and every point."""
        bx, by, br = self.best
        reg = self.region()
        return {
            "model": self.model, "reference": dict(self.reference), "target": self.target,
            "x": {"name": self.xname, "label": self.x.label, "values": [float(v) for v in self.xs]},
            "y": {"name": self.yname, "label": self.y.label, "values": [float(v) for v in self.ys]},
            "best": {self.xname: bx, self.yname: by, "rate": br, "certified": bool(br > 0)},
            "region": {"count": len(reg), "of": self.size,
                       f"{self.xname}_range": [min(p[0] for p in reg), max(p[0] for p in reg)] if reg else None,
                       f"{self.yname}_range": [min(p[1] for p in reg), max(p[1] for p in reg)] if reg else None,
                       "points": [list(p) for p in reg]},
            "rates": self.rates.tolist(), "points": self.rows(), "backend": self.backend,
            "wall_time": self.wall_time,
        }


@dataclass(frozen=True)
class _Shared:
    """What every grid-point task shares: the certify options and the subsystem selections of stage 1."""

    options: CertifyOptions
    selections: tuple  # ((model, subsystem, gains, w0), Selection), ...
    token: str


_INSTALLED: set[str] = set()


def _problem(ctx: None, problem: tuple) -> Any:
    """Stage 1 (a pure task): the certificate selection of one distinct subsystem ``(model, subsystem, gains, w0)``."""
    model, subsystem, gains, w0 = problem
    return select_certificate(model, subsystem, dict(gains), w0)


def _problems(specs: Sequence[Spec]) -> list[tuple]:
    """The distinct subsystems (20)/(32), (17b)/(30) of all grid points, in first-seen order.

    A subsystem whose matrix does not depend on w0 (the heading subsystems) is one problem for
    every reference (as :func:`select_certificate` shares it).
    """
    out: dict[tuple, tuple] = {}
    # (model, subsystem, the values of the gains its matrix uses) -> (those gains as in the key, depends on w0):
    # the matrix is built once per distinct value of the gains it uses (a 40 x 40 sweep of (c1, c2): 80
    # matrices, not 3200 - 1.6 s of the client's time before any solve)
    fams: dict[tuple, tuple] = {}
    used_names: dict[tuple, tuple[str, ...]] = {}  # (model, subsystem) -> the gains its matrix uses
    w0_keys: dict[sp.Expr, str] = {}
    for spec in specs:
        names = get_model(spec.model).gains
        w0 = spec.reference.w0_expr
        for i in range(1, spec.robots + 1):
            gains = tuple((name, spec.gains.of(name, i)) for name in names)
            for sub in SUBSYSTEMS:
                ms = (spec.model, sub)
                if ms not in used_names:
                    A0, A1, symbols = gain_dependence(*ms)
                    free = A0.free_symbols | A1.free_symbols
                    used_names[ms] = tuple(sorted(n for n, sym in symbols.items() if sym in free))
                values = dict(gains)
                fk = ms + tuple((n, values[n]) for n in used_names[ms] if n in values)
                if fk not in fams:
                    fam = family(spec.model, sub, values)
                    fams[fk] = (tuple(sorted((k, str(v)) for k, v in fam.gains.items())), fam.depends_on_w)
                used, depends = fams[fk]
                if depends and w0 not in w0_keys:
                    w0_keys[w0] = sp.srepr(w0)
                key = (spec.model, sub, used) + ((w0_keys[w0],) if depends else ())
                out.setdefault(key, (spec.model, sub, gains, w0))
    return list(out.values())


def _certify_point(shared: _Shared, spec: Spec) -> SweepPoint:
    """Stage 2 (a pure task of :func:`~formation_verify.parallel.map_tasks`): certify one grid point's set-up,
    with the subsystem selections of stage 1 (installed once per process)."""
    if shared.token not in _INSTALLED:
        for (model, subsystem, gains, w0), selection in shared.selections:
            remember(model, subsystem, dict(gains), w0, selection)
        _INSTALLED.add(shared.token)
    cert = certify(spec, shared.options, necessity=False)
    if cert.certified:
        return SweepPoint(float(cert.closed_loop_rate), True, None)
    return SweepPoint(0.0, False, cert.reason)


def _templates(reference: Mapping[str, str] | None, parameters: Sequence[str]) -> dict[str, sp.Expr]:
    out = {}
    for k, text in (reference or {}).items():
        if k not in REFERENCE_KEYS:
            raise SpecError(f"--{k}", f"unknown reference velocity; expected one of {', '.join(REFERENCE_KEYS)}")
        out[k] = parse_expression(text, key=f"--{k}", variables=("t", *parameters))
    return out


def _point_spec(spec: Spec, x: Axis, y: Axis, vx: sp.Rational, vy: sp.Rational,
                templates: Mapping[str, sp.Expr], key: str) -> Spec:
    values = {name: list(row) for name, row in spec.gains.values.items()}
    params = {}
    for ax, v in ((x, vx), (y, vy)):
        if ax.gain is None:
            params[sp.Symbol(ax.name, real=True)] = v
        elif ax.robot is None:
            values[ax.gain] = [v] * spec.robots
        else:
            values[ax.gain][ax.robot - 1] = v
    ref = spec.reference
    if templates:
        texts = {k: getattr(ref, k) for k in REFERENCE_KEYS}
        texts.update({k: sp.sstr(e.xreplace(params)) for k, e in templates.items()})
        try:
            ref = Reference(**texts)
        except SpecError as err:
            raise SpecError(key, f"at {', '.join(f'{s} = {v}' for s, v in params.items())}: {err}") from None
    return replace(spec, reference=ref, gains=Gains(values, spec.robots), source=f"{spec.source} (sweep)")


def sweep(spec: Spec, x: Axis | tuple[str, Sequence[sp.Rational]], y: Axis | tuple[str, Sequence[sp.Rational]], *,
          reference: Mapping[str, str] | None = None, target: float | None = None,
          backend: Backend | Session | None = None,
          progress: bool | None = None, on_result: Callable[[int, Any], None] | None = None) -> SweepResult:
    """Certified closed-loop rate of ``spec`` over the grid ``x`` x ``y`` (see the module docstring).

    Parameters
    ----------
    spec : Spec
        The base set-up: everything not swept is taken from it (its ``[certify]`` section too).
    x, y : Axis or (name, values)
        The two swept quantities (``(name, grid(lo, hi, n, key))`` is resolved by :func:`axis`).
    reference : mapping, optional
        Templates replacing ``v0`` and/or ``w0``, expressions in ``t`` and the parameter axes
        (e.g. ``{"w0": "a*sin(t)"}``); every parameter axis must appear in one of them.
    target : float, optional
        Target rate of the reported region (default: the spec's ``certify.target_rate``, else 0).
    backend : Backend or Session, optional
        Serial (default), a local cluster or a running scheduler
        (:class:`formation_verify.parallel.Backend`), or an open
        :class:`~formation_verify.parallel.Session` (kept open): the numbers are the same.
    progress : bool, optional
        Progress bar (None: only when stderr is a terminal).
    on_result : callable, optional
        ``on_result(index, point)`` as each point arrives (monitoring; see :func:`~formation_verify.parallel.map_tasks`).
    """
    opts = options_from_spec(spec)  # validates the [certify] section before any computation
    tau = float(opts.target_rate) if target is None else float(target)
    if not (math.isfinite(tau) and 0 <= tau <= MAX_MAGNITUDE):
        raise SpecError("--target", f"expected a rate in [0, {MAX_MAGNITUDE:g}], got {target!r}")
    names = [a.name if isinstance(a, Axis) else a[0] for a in (x, y)]
    gains = tuple(get_model(spec.model).gains) + tuple(get_model(spec.model).parameters)
    params = tuple(n for n in names if reference and n not in gains and not _ROBOT_GAIN.match(n)
                   and n.isidentifier())
    try:
        templates = _templates(reference, params)
    except ValueError as err:  # a parameter named like a function or constant of the whitelist
        if isinstance(err, SpecError):
            raise
        raise SpecError("--x", f"invalid parameter name: {err}") from None
    x = x if isinstance(x, Axis) else axis(spec, x[0], x[1], parameters=params, key="--x")
    y = y if isinstance(y, Axis) else axis(spec, y[0], y[1], parameters=params, key="--y")
    if x.name == y.name:
        raise SpecError("--y", f"--x and --y both sweep {x.name}; choose two different quantities")
    if x.gain is not None and x.gain == y.gain and None in (x.robot, y.robot):
        raise SpecError("--y", f"{y.name} overlaps {x.name} (both set {x.gain} of the same robot)")
    used = set().union(*(e.free_symbols for e in templates.values())) if templates else set()
    for ax, key in ((x, "--x"), (y, "--y")):
        if ax.gain is None and sp.Symbol(ax.name, real=True) not in used:
            raise SpecError(key, f"parameter {ax.name!r} does not appear in the reference templates "
                                 f"({', '.join(f'--{k} {reference[k]!r}' for k in templates) or 'none given'})")
    specs = [_point_spec(spec, x, y, vx, vy, templates, "--x") for vy in y.values for vx in x.values]
    start = time.perf_counter()
    backend = backend or Backend()
    # stage 1: each distinct subsystem once (the expensive LMI / periodic solves), stage 2: the grid points
    # (one session: the same workers, with their warm caches, run both stages)
    # a cluster of our own starts in the background while this process finds the distinct subsystems
    # (the first derivation of their matrices)
    own = None if isinstance(backend, Session) else Session(backend).start()
    try:
        problems = _problems(specs)
    except BaseException:
        if own is not None:
            own.close()
        raise
    with (contextlib.nullcontext(backend) if own is None else own) as session:
        selections = map_tasks(_problem, problems, backend=session, max_batch=SWEEP_BATCH, progress=progress,
                               desc="sweep: subsystems")
        # no separation per point (phases=()): a sweep reports rates and the certified region, and the
        # separation's radius search recomputes the envelope several times (measured: 1.08 s -> 0.19 s a point)
        shared = _Shared(replace(opts, target_rate=sp.Integer(0), phases=()), tuple(zip(problems, selections)),
                         uuid.uuid4().hex)
        points = map_tasks(_certify_point, specs, context=shared, backend=session, batch=SWEEP_BATCH,
                           max_batch=SWEEP_MAX_BATCH,
                           progress=progress, desc="sweep: points", on_result=on_result)
    nx = len(x.values)
    grid_points = tuple(tuple(points[iy * nx:(iy + 1) * nx]) for iy in range(len(y.values)))
    ref = {k: reference[k] for k in templates} if templates else {}
    where = (backend.backend if isinstance(backend, Session) else backend).describe()
    return SweepResult(x, y, grid_points, tau, spec.model, ref, where, time.perf_counter() - start)
