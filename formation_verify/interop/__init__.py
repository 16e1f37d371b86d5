"""Bridges to other toolkits; each optional dependency is imported only by its own module.

* :mod:`~formation_verify.interop.control` - python-control (``pip install formation-verify[control]``):
  the nominal error system of a robot as a ``control.StateSpace`` and the time-varying closed-loop
  error system as a ``control.NonlinearIOSystem``.
"""
