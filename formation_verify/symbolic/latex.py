"""LaTeX names of the derivation's symbols: theta, omega, Delta-theta where the code says th, w, dth.

The sympy *names* of the symbols (``e_th``, ``w_L``, ``dth``, ``th_F(t)``, robot suffixes
such as ``e_th_3``) stay as they are: the transcribed equations, the golden claims and the
claim ids rely on them. Only printing changes: :func:`latex` renders every symbol and
undefined function by splitting its name at ``_`` and translating each part through
:data:`LATEX_PARTS` (``th`` -> ``\\theta``, ``w`` -> ``\\omega``, ``dth`` -> ``\\Delta\\theta``,
``vdot`` -> ``\\dot{v}``, ...); a name it does not know is printed as sympy would.

>>> from formation_verify.symbolic.symbols import PAIR as P
>>> latex(P.e_th + P.dth * P.wL)
'\\\\Delta\\\\theta \\\\omega_{L} + e_{\\\\theta}'

In a notebook, :func:`init_printing` makes IPython display every sympy object this way.
"""
from __future__ import annotations

from typing import Any

import sympy as sp
from sympy.printing.latex import LatexPrinter, translate

__all__ = ["LATEX_PARTS", "latex_name", "latex", "init_printing"]

#: One ``_``-separated part of a symbol's name -> its LaTeX.
LATEX_PARTS = {
    "th": r"\theta", "w": r"\omega", "dth": r"\Delta\theta", "dx": r"\Delta x", "dy": r"\Delta y",
    "vdot": r"\dot{v}", "wdot": r"\dot{\omega}", "thdot": r"\dot{\theta}",
    "mu": r"\mu", "eta": r"\eta", "lambda": r"\lambda", "delta": r"\delta",
}


def _parts(name: str) -> list[str]:
    head, *subs = name.split("_")
    stem = head.rstrip("0123456789")
    if stem and stem != head and stem not in LATEX_PARTS and head not in LATEX_PARTS:
        return [stem, head[len(stem):], *subs]      # c1 -> c_1, as sympy prints it
    return [head, *subs]


def latex_name(name: str) -> str | None:
    """The LaTeX of a symbol name, or None when no part of it is in :data:`LATEX_PARTS`.

    ``e_th_3`` -> ``e_{\\theta,3}``, ``w_L`` -> ``\\omega_{L}``, ``dth`` -> ``\\Delta\\theta``.
    """
    parts = _parts(name)
    if not any(p in LATEX_PARTS for p in parts):
        return None
    head, *subs = [LATEX_PARTS.get(p, translate(p)) for p in parts if p]
    return head + (f"_{{{','.join(subs)}}}" if subs else "")


class _Printer(LatexPrinter):
    """sympy's LaTeX printer with :func:`latex_name` for symbol and function names."""

    def _deal_with_super_sub(self, string: str, style: str = "plain") -> str:
        name = None if ("{" in string or "^" in string or "\\" in string) else latex_name(string)
        if name is None:
            return super()._deal_with_super_sub(string, style)
        return rf"\mathbf{{{name}}}" if style == "bold" else name


def latex(expr: Any, **settings: Any) -> str:
    """LaTeX of a sympy object with the Greek names of :data:`LATEX_PARTS` (settings as :func:`sympy.latex`)."""
    return _Printer(settings).doprint(sp.sympify(expr) if not isinstance(expr, sp.MatrixBase) else expr)


def init_printing(**kwargs: Any) -> None:
    """:func:`sympy.init_printing` with this module's :func:`latex` (for notebooks)."""
    sp.init_printing(latex_printer=latex, **kwargs)
