"""A validated :class:`~formation_verify.spec.Spec` written back as a TOML set-up file (``tune --out``).

Only what the loader reads is written: model, robots, ``[reference]``, ``[gains]`` (exact
rationals as text, one list per gain), ``[formation]`` (leaders, offsets as exact text) and the
optional sections of :data:`~formation_verify.spec.OPTIONAL_SECTIONS` as they were read.  The
text re-loads to an equal set-up (tested); it is written atomically by the caller.
"""
from __future__ import annotations

import json
import math
from typing import Any, Mapping

import sympy as sp

from formation_verify.spec import Spec

__all__ = ["spec_to_toml"]


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"cannot write the non-finite number {v!r} as TOML")
        return repr(v)
    if isinstance(v, sp.Basic):
        return json.dumps(sp.sstr(v))
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise ValueError(f"cannot write {type(v).__name__} as a TOML value")


def _table(name: str, table: Mapping[str, Any], out: list[str]) -> None:
    scalars = {k: v for k, v in table.items() if not isinstance(v, Mapping) and not _tables(v)}
    out.append(f"[{name}]")
    out += [f"{k} = {_value(v)}" for k, v in scalars.items()]
    for k, v in table.items():
        if isinstance(v, Mapping):
            _table(f"{name}.{k}", v, out)
        elif _tables(v):
            for row in v:
                out.append(f"[[{name}.{k}]]")
                out += [f"{kk} = {_value(vv)}" for kk, vv in row.items()]


def _tables(v: Any) -> bool:
    return isinstance(v, (list, tuple)) and bool(v) and all(isinstance(x, Mapping) for x in v)


def spec_to_toml(spec: Spec, header: str = "") -> str:
    """The TOML text of ``spec`` (``header`` lines are written as comments first)."""
    out = [f"# {line}" for line in header.splitlines()]
    out += [f"model = {_value(spec.model)}", f"robots = {spec.robots}", ""]
    _table("reference", spec.reference.as_dict(), out)
    out.append("")
    _table("gains", {name: [sp.sstr(v) for v in spec.gains[name]] for name in spec.gains.names}, out)
    out.append("")
    _table("formation", {"leaders": list(spec.formation.leaders),
                         "offsets": [[sp.sstr(x) for x in row] for row in spec.formation.offsets]}, out)
    for name, section in spec.extra.items():
        out.append("")
        _table(name, section, out)
    return "\n".join(out) + "\n"
