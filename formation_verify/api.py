"""The Python entry points: one call per job, given a config path, a Spec or a Scenario.

>>> import formation_verify as fv
>>> spec = fv.load("formation.toml")              # doctest: +SKIP  (a validated Spec)
>>> traj = fv.simulate("formation.toml")          # doctest: +SKIP  (its [simulation] section applies)
>>> cert = fv.certify(spec)                       # doctest: +SKIP
>>> claims = fv.prove(fv.paper_spec("dynamic"))   # doctest: +SKIP

The work is done where it always is (:func:`formation_verify.simulation.simulate`,
:func:`formation_verify.certification.certify`, :func:`formation_verify.proofs.prove`);
this module only turns what it is given into what those take (:func:`as_spec`,
:func:`as_scenario`), with the same one-line :class:`~formation_verify.errors.SpecError`
for bad input as the command line.
"""
from __future__ import annotations

from os import PathLike
from pathlib import Path
from typing import Any, Sequence

from formation_verify.certification import CertifyOptions, certify as _certify
from formation_verify.certification.certificate import Certificate
from formation_verify.claims import Claim
from formation_verify.errors import SpecError
from formation_verify.proofs import prove as _prove
from formation_verify.scenarios import Scenario, scenario_from_spec
from formation_verify.simulation import Trajectory, simulate as _simulate
from formation_verify.spec import Spec, load_spec

__all__ = ["load", "as_spec", "as_scenario", "simulate", "certify", "prove"]

def load(path: str | PathLike) -> Spec:
    """Read and validate a TOML config file (as every command does): the set-up as a :class:`Spec`.

    Its optional sections (``[simulation]``, ``[schedule]``, ``[disturbance]``, ``[certify]``)
    travel with it: :func:`simulate` and :func:`certify` read them.
    """
    return load_spec(path)


def _what(obj: Any) -> str:
    return f"expected a config path, a Spec or a Scenario, got {type(obj).__name__}"


def as_spec(setup: Any) -> Spec:
    """The :class:`Spec` of a config path, a Spec (itself) or a Scenario (its spec)."""
    if isinstance(setup, Spec):
        return setup
    if isinstance(setup, Scenario):
        return setup.spec
    if isinstance(setup, (str, PathLike)):
        return load(setup)
    raise SpecError("setup", _what(setup))


def as_scenario(setup: Any) -> Scenario:
    """The :class:`Scenario` of a Scenario (itself), a Spec or a config path.

    A Spec becomes a scenario through its optional sections
    (:func:`~formation_verify.scenarios.scenario_from_spec`; initial poses seeded when
    ``[simulation] initial_poses`` is absent), named after the file for a path. The
    paper's Section 4 run, with its printed initial poses and the switch at 70 s, is
    :func:`formation_verify.scenarios.paper`.
    """
    if isinstance(setup, Scenario):
        return setup
    if isinstance(setup, Spec):
        return scenario_from_spec(setup)
    if isinstance(setup, (str, PathLike)):
        return scenario_from_spec(load(setup), name=Path(setup).stem)
    raise SpecError("setup", _what(setup))


def simulate(setup: Any, *, estimate_error: bool = False, progress: bool | None = None, quantities: Any = None,
             dtype: str = "float64", memory_budget: float | None = None) -> Trajectory:
    """Simulate a set-up (path, Spec or Scenario): :func:`formation_verify.simulation.simulate`
    (``quantities``, ``dtype`` and ``memory_budget`` as there)."""
    return _simulate(as_scenario(setup), estimate_error=estimate_error, progress=progress, quantities=quantities,
                     dtype=dtype, memory_budget=memory_budget)


def certify(setup: Any, options: CertifyOptions | None = None, *, necessity: bool | None = None,
            pe_curve: bool = False) -> Certificate:
    """Certify a set-up (path, Spec or Scenario's spec): :func:`formation_verify.certification.certify`.

    ``options`` default to the set-up's ``[certify]`` section.
    """
    return _certify(as_spec(setup), options, necessity=necessity, pe_curve=pe_curve)


def prove(setup: Any, *, modules: Sequence | None = None) -> list[Claim]:
    """Check the paper's claims on a set-up (path, Spec or Scenario's spec): :func:`formation_verify.proofs.prove`."""
    return _prove(as_spec(setup), modules=modules)
