"""Certify a gain set: the solver proposes, exact arithmetic decides.

Modules (imports run downward):

* :mod:`~formation_verify.certify.reference` -- PE (11) and the bounds (19) of the reference;
* :mod:`~formation_verify.certify.family` -- the derived subsystems ``A(w) = A0 + w A1``;
* :mod:`~formation_verify.certify.certificate` -- frozen data model, JSON at the file boundary;
* :mod:`~formation_verify.certify.routes` -- one module per route (proposal, exact check,
  soundness docstring) and the registry through which :func:`check_lyapunov` dispatches;
* :mod:`~formation_verify.certify.subsystem` -- route selection for one subsystem;
* :mod:`~formation_verify.certify.envelope` -- the cascade envelope (Theorem 6.1 made explicit);
* :mod:`~formation_verify.certify.robustness` -- ultimate bounds under a velocity disturbance;
* :mod:`~formation_verify.certify.falsify` -- error simulation and the necessity demo (no proofs);
* :mod:`~formation_verify.certify.pipeline` -- :func:`certify`, :class:`CertifyOptions`;
* :mod:`~formation_verify.certify.recheck` -- the ``check`` of a saved certificate;
* :mod:`~formation_verify.certify.text` -- the printed certificate;
* :mod:`~formation_verify.certify.sweep` -- certified rate over a gain grid.
"""
from __future__ import annotations

import sys
import types
from typing import Any

from formation_verify.certify.certificate import (Certificate, Hypothesis, LyapunovCertificate, RobotEnvelope,
                                                  load_certificate, save_certificate)
from formation_verify.certify.falsify import necessity_demo, simulate_errors
from formation_verify.certify.pipeline import CERTIFY_KEYS, CertifyOptions, certify, options_from_spec, pe_curve_data
from formation_verify.certify.recheck import Recheck, recheck
from formation_verify.certify.routes import REGISTRY, check_lyapunov
from formation_verify.certify.subsystem import Outcome, Selection, select_certificate
from formation_verify.certify.text import render

__all__ = ["Certificate", "Hypothesis", "LyapunovCertificate", "RobotEnvelope", "load_certificate",
           "save_certificate", "necessity_demo", "simulate_errors", "CERTIFY_KEYS", "CertifyOptions", "certify",
           "options_from_spec", "pe_curve_data", "Recheck", "recheck", "REGISTRY", "check_lyapunov", "Outcome",
           "Selection", "select_certificate", "render"]


class _CertifyPackage(types.ModuleType):
    """This package, callable as :func:`certify`.

    ``formation_verify.certify`` is both this package and, lazily, the function
    ``formation_verify.certify(spec)`` (see ``formation_verify.__init__``).  Python's import
    system binds the package to the parent's attribute as soon as any of its modules is
    imported (the proofs import :mod:`~formation_verify.certify.reference`), so the package
    delegates a call to the function: ``fv.certify(spec)`` works either way.
    """

    def __call__(self, *args: Any, **kwargs: Any) -> Certificate:
        return certify(*args, **kwargs)


sys.modules[__name__].__class__ = _CertifyPackage
