"""C export of the controllers (15), (26) and one-robot closed-loop RK4 steps.

:func:`export_c` writes, into ``out_dir``:

* ``<prefix>_casadi.c``, ``<prefix>_casadi.h`` - CasADi's generated C99 code (double);
* ``<prefix>.h``, ``<prefix>.c`` - a small documented API over it with plain
  array arguments and no allocation (the comment block of ``<prefix>.h`` is the
  reference for argument order, meaning and units);
* ``main.c`` - an example calling the kinematic controller once and printing (v, w).

Every generated function is built from the Functions of :mod:`formation_verify.numeric`,
themselves translated from the sympy derivation.

CasADi's generated C leaves some parameters unused (casadi issues #1875, #2014),
which ``-Wextra -Werror`` rejects; :func:`export_c` therefore inserts ``(void) name;``
for every parameter of every generated function definition.  That edit changes no
computation; everything else is CasADi's output verbatim.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from formation_verify import numeric as N
from formation_verify.errors import SpecError

__all__ = [
    "CFunction", "EXAMPLE_INPUTS", "exported_functions", "kinematic_step_function", "dynamic_step_function",
    "export_c",
]

_C_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
#: The head of a generated C function definition, e.g. ``static int casadi_f0(...) {``.
_DEFINITION = re.compile(
    r"^(?:CASADI_SYMBOL_EXPORT |static )?[A-Za-z_][\w\s\*]*?\b\w+\(([^()]*)\)\s*\{\s*$")


def _mark_parameters_used(source: str) -> str:
    """Insert ``(void) p;`` after each generated function definition head, for every parameter p."""
    out = []
    for line in source.splitlines():
        out.append(line)
        m = _DEFINITION.match(line)
        if m and m.group(1).strip() not in ("", "void"):
            names = [re.findall(r"\w+", p)[-1] for p in m.group(1).split(",")]
            out.append("  " + " ".join(f"(void) {n};" for n in names))
    return "\n".join(out) + "\n"


def _rk4(f, z: ca.SX, h: ca.SX) -> ca.SX:
    """One classical Runge-Kutta step of z' = f(z)."""
    k1 = f(z)
    k2 = f(z + h / 2 * k1)
    k3 = f(z + h / 2 * k2)
    k4 = f(z + h * k3)
    return z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def kinematic_step_function() -> ca.Function:
    """One RK4 step of the kinematic plant (1) under the controller (15).

    The leader's velocities are held over the step (zero-order hold on the data it
    sends) and its pose is propagated with (1) alongside the follower's.
    Inputs as :func:`~formation_verify.numeric.kinematic_controller_function` plus
    ``h`` [1]; output ``pose_next`` [3].
    """
    ctl, plant = N.kinematic_controller_function(), N.kinematic_plant_function()
    lp, lv, pose, off, gains, h = (ca.SX.sym(n, k) for n, k in
                                   (("leader_pose", 3), ("leader_vel", 2), ("pose", 3), ("offset", 3),
                                    ("gains", 2), ("h", 1)))

    def f(z):
        zl, zf = z[0:3], z[3:6]
        return ca.vertcat(plant(zl, lv), plant(zf, ctl(zl, lv, zf, off, gains)))

    z = _rk4(f, ca.vertcat(lp, pose), h)
    return ca.Function("kinematic_step", [lp, lv, pose, off, gains, h], [z[3:6]],
                       ["leader_pose", "leader_vel", "pose", "offset", "gains", "h"], ["pose_next"])


def dynamic_step_function() -> ca.Function:
    """One RK4 step of the force-controlled plant (22) under the controller (26).

    The leader's accelerations are held over the step; its pose and velocities are
    propagated with (1) and the held accelerations.  Output ``state_next`` [5].
    """
    ctl, plant, kin = N.dynamic_controller_function(), N.dynamic_plant_function(), N.kinematic_plant_function()
    ls, la, st, off, gains, inertia, h = (ca.SX.sym(n, k) for n, k in
                                          (("leader_state", 5), ("leader_acc", 2), ("state", 5), ("offset", 3),
                                           ("gains", 4), ("inertia", 2), ("h", 1)))

    def f(z):
        zl, zf = z[0:5], z[5:10]
        u = ctl(zl[0:3], zl[3:5], la, zf[0:3], zf[3:5], off, gains, inertia)
        return ca.vertcat(kin(zl[0:3], zl[3:5]), la, plant(zf, u, inertia))

    z = _rk4(f, ca.vertcat(ls, st), h)
    return ca.Function("dynamic_step", [ls, la, st, off, gains, inertia, h], [z[5:10]],
                       ["leader_state", "leader_acc", "state", "offset", "gains", "inertia", "h"], ["state_next"])


@dataclass(frozen=True)
class CFunction:
    """One exported C function: its CasADi Function, C name and documentation."""

    name: str
    function: ca.Function
    summary: str
    arguments: tuple[str, ...]  # one line per input then per output, in order


_UNITS = {
    "leader_pose": "leader R(i-1) pose x [m], y [m], th [rad] (global frame)",
    "leader_vel": "leader velocities v [m/s], w [rad/s]",
    "leader_acc": "leader accelerations v' [m/s^2], w' [rad/s^2]",
    "leader_state": "leader x [m], y [m], th [rad], v [m/s], w [rad/s]",
    "pose": "own pose x [m], y [m], th [rad] (global frame)",
    "vel": "own velocities v [m/s], w [rad/s]",
    "state": "own x [m], y [m], th [rad], v [m/s], w [rad/s]",
    "offset": "desired offset dx [m], dy [m], dth [rad] of (13), global frame: leader minus follower",
    "inertia": "mass m [kg], inertia j [kg m^2]",
    "h": "time step [s]",
    "vw": "(out) v [m/s], w [rad/s]",
    "u": "(out) force u1 [N], torque u2 [N m]",
    "pose_next": "(out) own pose after h",
    "state_next": "(out) own state after h",
}


def _gain_doc(f: ca.Function) -> str:
    if f.size1_in(f.index_in("gains")) == 2:
        return "c1 [1/s], c2 [1/s] (> 0)"
    return "c3 [1/s^2], c4 [1/s], c5 [1/s^2], c6 [1/s] (> 0)"


def exported_functions() -> tuple[CFunction, ...]:
    """The four exported functions, eqs. (15), (26) and RK4 steps of (1)+(15), (22)+(26)."""
    table = (
        ("kinematic_controller", N.kinematic_controller_function(), "Kinematic controller, eq. (15)."),
        ("dynamic_controller", N.dynamic_controller_function(),
         "Dynamic controller, eq. (26), with velocity errors (24)."),
        ("kinematic_step", kinematic_step_function(),
         "One RK4 step of the kinematic plant (1) under (15); leader velocities held."),
        ("dynamic_step", dynamic_step_function(),
         "One RK4 step of the dynamic plant (22) under (26); leader accelerations held."),
    )
    out = []
    for name, f, summary in table:
        args = tuple(f"{a}[{f.numel_in(k)}]: " + (_gain_doc(f) if a == "gains" else _UNITS[a])
                     for k, a in enumerate(f.name_in()))
        args += tuple(f"{a}[{f.numel_out(k)}]: {_UNITS[a]}" for k, a in enumerate(f.name_out()))
        out.append(CFunction(name, f, summary, args))
    return tuple(out)


def _renamed(f: ca.Function, name: str) -> ca.Function:
    args = [ca.SX.sym(n, f.size_in(k)) for k, n in enumerate(f.name_in())]
    res = f.call(args)
    return ca.Function(name, args, res, f.name_in(), f.name_out())


def _signature(prefix: str, fn: CFunction) -> str:
    f = fn.function
    params = [f"const casadi_real {a}[{f.numel_in(k)}]" for k, a in enumerate(f.name_in())]
    params += [f"casadi_real {a}[{f.numel_out(k)}]" for k, a in enumerate(f.name_out())]
    return f"int {prefix}_{fn.name}({', '.join(params)})"


def _header(prefix: str, fns: tuple[CFunction, ...]) -> str:
    guard = f"{prefix.upper()}_H"
    lines = [
        "/*",
        f" * {prefix}.h - formation-verify C API (Dasdemir & Loria, IJC 87(9), 2014).",
        " *",
        " * Generated by formation_verify.codegen from the sympy derivation; do not edit.",
        " * All arguments are arrays of casadi_real (double), passed in the order listed;",
        " * inputs are read only, outputs are written.  Each function returns 0 on success.",
        " * Functions are reentrant: work space lives on the stack, nothing is allocated.",
        " * Angles are in radians, lengths in metres, time in seconds (SI throughout).",
        " * Robot i follows robot i-1 (its leader; for i = 1 the reference R0 with zero offset).",
        " *",
    ]
    for fn in fns:
        lines.append(f" * {_signature(prefix, fn)}")
        lines.append(f" *   {fn.summary}")
        lines.extend(f" *     {a}" for a in fn.arguments)
        lines.append(" *")
    lines += [" */", f"#ifndef {guard}", f"#define {guard}", "", f'#include "{prefix}_casadi.h"', "",
              "#ifdef __cplusplus", 'extern "C" {', "#endif", ""]
    lines += [f"{_signature(prefix, fn)};" for fn in fns]
    lines += ["", "#ifdef __cplusplus", "}", "#endif", "", f"#endif /* {guard} */", ""]
    return "\n".join(lines)


def _source(prefix: str, fns: tuple[CFunction, ...]) -> str:
    lines = [f"/* {prefix}.c - wrappers over the CasADi-generated code; see {prefix}.h. */",
             f'#include "{prefix}.h"', ""]
    for fn in fns:
        f, cs = fn.function, f"{prefix}_cs_{fn.name}"
        lines += [f"{_signature(prefix, fn)} {{",
                  f"  const casadi_real* cs_arg[{cs}_SZ_ARG + 1];",
                  f"  casadi_real* cs_res[{cs}_SZ_RES + 1];",
                  f"  casadi_int cs_iw[{cs}_SZ_IW + 1];",
                  f"  casadi_real cs_w[{cs}_SZ_W + 1];"]
        lines += [f"  cs_arg[{k}] = {a};" for k, a in enumerate(f.name_in())]
        lines += [f"  cs_res[{k}] = {a};" for k, a in enumerate(f.name_out())]
        lines += [f"  return {cs}(cs_arg, cs_res, cs_iw, cs_w, 0);", "}", ""]
    return "\n".join(lines)


#: Inputs of the example: R1 at its initial pose of Section 4 following R0 at the origin.
EXAMPLE_INPUTS = {
    "leader_pose": (0.0, 0.0, 0.0), "leader_vel": (15.0, 3.0), "pose": (0.0, -1.0, math.pi / 7),
    "offset": (0.0, 0.0, 0.0), "gains": (2.0, 5.0),
}


def _main(prefix: str) -> str:
    a = {k: ", ".join(f"{x!r}" for x in v) for k, v in EXAMPLE_INPUTS.items()}
    return "\n".join([
        f"/* Example: one call of {prefix}_kinematic_controller, eq. (15).",
        " * R1 at (0, -1, pi/7) (Section 4) follows R0 at the origin with v0 = 15 m/s, w0 = 3 rad/s,",
        " * gains c1 = 2, c2 = 5.  Prints the commanded v [m/s] and w [rad/s]. */",
        "#include <stdio.h>", f'#include "{prefix}.h"', "",
        "int main(void) {",
        f"  const casadi_real leader_pose[3] = {{{a['leader_pose']}}};",
        f"  const casadi_real leader_vel[2] = {{{a['leader_vel']}}};",
        f"  const casadi_real pose[3] = {{{a['pose']}}};",
        f"  const casadi_real offset[3] = {{{a['offset']}}};",
        f"  const casadi_real gains[2] = {{{a['gains']}}};",
        "  casadi_real vw[2];",
        f"  if ({prefix}_kinematic_controller(leader_pose, leader_vel, pose, offset, gains, vw) != 0) return 1;",
        '  printf("v = %.17g\\nw = %.17g\\n", vw[0], vw[1]);',
        "  return 0;", "}", ""])


def export_c(out_dir: str | Path, *, prefix: str = "fv", force: bool = False) -> list[Path]:
    """Write the C export of the controllers (15), (26) and the RK4 steps.

    Parameters
    ----------
    out_dir : path
        Target directory; created if missing.
    prefix : str
        C identifier prefixing every exported symbol and file name.
    force : bool
        Allow writing into an existing non-empty directory (files are overwritten).

    Returns
    -------
    list of pathlib.Path
        The files written: ``<prefix>_casadi.c/.h``, ``<prefix>.h``, ``<prefix>.c``, ``main.c``.

    Raises
    ------
    SpecError
        ``--out`` for a non-empty directory without ``force`` or a path that is a file;
        ``--prefix`` for a prefix that is not a C identifier.
    """
    if not isinstance(prefix, str) or not _C_IDENTIFIER.match(prefix):
        raise SpecError(key="--prefix", problem=f"expected a C identifier, got {prefix!r}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise SpecError(key="--out", problem=f"{out} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise SpecError(key="--out", problem=f"directory {out} is not empty (use force to overwrite)")
    out.mkdir(parents=True, exist_ok=True)
    fns = exported_functions()
    cg = ca.CodeGenerator(f"{prefix}_casadi", {"with_header": True, "casadi_real": "double"})
    for fn in fns:
        cg.add(_renamed(fn.function, f"{prefix}_cs_{fn.name}"))
    cg.generate(str(out) + "/")
    files = [out / f"{prefix}_casadi.c", out / f"{prefix}_casadi.h"]
    files[0].write_text(_mark_parameters_used(files[0].read_text()))
    for name, text in ((f"{prefix}.h", _header(prefix, fns)), (f"{prefix}.c", _source(prefix, fns)),
                       ("main.c", _main(prefix))):
        (out / name).write_text(text)
        files.append(out / name)
    return files
