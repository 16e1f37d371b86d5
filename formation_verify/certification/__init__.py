"""Certify a gain set: the solver proposes, exact arithmetic decides.

Modules (imports run downward):

* :mod:`~formation_verify.certification.reference` -- PE (11) and the bounds (19) of the reference;
* :mod:`~formation_verify.certification.family` -- the derived subsystems ``A(w) = A0 + w A1``;
* :mod:`~formation_verify.certification.certificate` -- frozen data model, JSON at the file boundary;
* :mod:`~formation_verify.certification.routes` -- one module per route (proposal, exact check,
  soundness docstring) and the registry through which :func:`check_lyapunov` dispatches;
* :mod:`~formation_verify.certification.subsystem` -- route selection for one subsystem;
* :mod:`~formation_verify.certification.envelope` -- the cascade envelope (Theorem 6.1 made explicit);
* :mod:`~formation_verify.certification.separation` -- certified pairwise separation from the envelope's tubes;
* :mod:`~formation_verify.certification.robustness` -- ultimate bounds under a velocity disturbance;
* :mod:`~formation_verify.certification.sampled` -- the sampled-data (zero-order hold) certificate;
* :mod:`~formation_verify.certification.falsify` -- error simulation and the necessity demo (no proofs);
* :mod:`~formation_verify.certification.pipeline` -- :func:`certify`, :class:`CertifyOptions`;
* :mod:`~formation_verify.certification.recheck` -- the ``check`` of a saved certificate;
* :mod:`~formation_verify.certification.text` -- the printed certificate;
* :mod:`~formation_verify.certification.sweep` -- certified rate over a gain grid.
"""
from __future__ import annotations

from formation_verify.certification.certificate import (Certificate, Hypothesis, LyapunovCertificate, RobotEnvelope,
                                                        load_certificate, load_certificates, save_certificate,
                                                        save_certificates)
from formation_verify.certification.falsify import necessity_demo, simulate_errors
from formation_verify.certification.pipeline import (CERTIFY_KEYS, CertifyOptions, certify, certify_many, options_from_spec,
                                                   pe_curve_data)
from formation_verify.certification.recheck import Recheck, recheck
from formation_verify.certification.routes import REGISTRY, check_lyapunov
from formation_verify.certification.subsystem import Outcome, Selection, select_certificate
from formation_verify.certification.text import render

__all__ = ["Certificate", "Hypothesis", "LyapunovCertificate", "RobotEnvelope", "load_certificate",
           "load_certificates", "save_certificate", "save_certificates", "necessity_demo", "simulate_errors", "CERTIFY_KEYS", "CertifyOptions", "certify", "certify_many",
           "options_from_spec", "pe_curve_data", "Recheck", "recheck", "REGISTRY", "check_lyapunov", "Outcome",
           "Selection", "select_certificate", "render"]
