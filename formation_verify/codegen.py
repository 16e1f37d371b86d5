"""C export of every declared model's controller ((15), (26)) and one-robot closed-loop RK4 step.

:func:`export_c` writes, into ``out_dir``:

* ``<prefix>_casadi.c``, ``<prefix>_casadi.h`` - CasADi's generated C99 code (double);
* ``<prefix>.h``, ``<prefix>.c`` - a small documented API over it with plain
  array arguments and no allocation (the comment block of ``<prefix>.h`` is the
  reference for argument order, meaning and units);
* ``main.c`` - an example calling the kinematic controller once and printing (v, w), then
  integrating the reference R0 and one kinematic robot with ``<prefix>_kinematic_step`` for
  a few seconds and printing the final errors (13) rotated by (2);
* ``CMakeLists.txt`` - a library target ``<prefix>`` (shared by default, C99, ``-Wall -Wextra
  -pedantic``, linked to ``m``) exporting only the documented ``<prefix>_*`` functions (CasADi's
  sources are compiled with hidden visibility), and the example executable ``<prefix>_example``.

The documented functions validate their inputs before computing: a non-finite input returns
``<PREFIX>_ERR_NONFINITE``, a non-positive gain or model parameter (m, j) returns
``<PREFIX>_ERR_NONPOSITIVE``; the outputs are then left untouched.

Every generated function is built from the Functions of :mod:`formation_verify.numeric`,
themselves translated from the sympy derivation, for each model of
:func:`~formation_verify.models.model_names` (names ``<model>_controller``,
``<model>_step``); the RK4 step is the one Runge-Kutta definition of
:mod:`formation_verify.numeric.runge_kutta`.

CasADi's generated C leaves some parameters unused (casadi issues #1875, #2014),
which ``-Wextra -Werror`` rejects; :func:`export_c` therefore inserts ``(void) name;``
for every parameter of every generated function definition.  That edit changes no
computation; everything else is CasADi's output verbatim.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import casadi as ca

from formation_verify.errors import SpecError
from formation_verify.numeric.model_view import NumericModel, model_names, numeric_model
from formation_verify.numeric.functions import (controller_function, plant_function, reference_plant_function,
                                                state_group)
from formation_verify.numeric.runge_kutta import butcher_tableau, explicit_stages

__all__ = [
    "CFunction", "SampledConstants", "EXAMPLE_INPUTS", "EXAMPLE_TRAJECTORY", "ERROR_CODES", "exported_functions",
    "step_function", "export_c",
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


def step_function(name: str) -> ca.Function:
    """One RK4 step of the model's plant (1)/(22) under its controller (15)/(26), leader data held.

    The leader's data are held over the step (zero-order hold on what it sends): without
    velocity states its velocities (inputs ``leader_pose``, ``leader_vel``), else its
    acceleration if the controller uses it (inputs ``leader_state``[, ``leader_acc``]); its
    pose is propagated with (1) alongside the follower.  Inputs then the follower's
    ``pose``/``state``, ``offset``, ``gains``[, parameters] and ``h`` [1]; output
    ``pose_next``/``state_next``.  The step is :func:`~formation_verify.numeric.runge_kutta.
    explicit_stages` with the classical RK4 tableau.
    """
    m = numeric_model(name)
    ctl, plant, ref = controller_function(name), plant_function(name), reference_plant_function()
    ns, ng, npar = len(m.plant_state), len(m.gains), len(m.parameters)
    acc = m.uses_leader_acceleration
    if m.velocity_states:
        leader = [("leader_state", ns)] + ([("leader_acc", 2)] if acc else [])
    else:
        leader = [("leader_pose", 3), ("leader_vel", 2)]
    own = [(state_group(m), ns), ("offset", 3), ("gains", ng)] + ([(m.parameter_group, npar)] if npar else [])
    names = [n for n, _ in leader + own] + ["h"]
    args = [ca.SX.sym(n, k) for n, k in leader + own + [("h", 1)]]
    lead, off, gains, params, h = args[:len(leader)], args[len(leader) + 1], args[len(leader) + 2], \
        args[len(leader) + 3:-1], args[-1]
    nl = ns if m.velocity_states else 3

    def f(_t: ca.SX, z: ca.SX) -> ca.SX:
        zl, zf = z[0:nl], z[nl:]
        if m.velocity_states:
            lpose, lvel = zl[0:3], zl[3:ns]
            held = lead[1] if acc else ca.SX.zeros(ns - 3, 1)
            leader_dot = ca.vertcat(ref(lpose, lvel), held)
        else:
            lpose, lvel = zl, lead[1]
            leader_dot = ref(zl, lvel)
        vel = [zf[3:ns]] if m.velocity_states else []
        u = ctl(lpose, lvel, *([lead[1]] if acc else []), zf[0:3], *vel, off, gains, *params)
        return ca.vertcat(leader_dot, plant(zf, u, *params))

    z = explicit_stages(f, 0, ca.vertcat(lead[0], args[len(leader)]), h, butcher_tableau("rk4"))
    out = f"{state_group(m)}_next"
    return ca.Function(f"{name}_step", args, [z[nl:]], names, [out])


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
    "pose": "own pose x [m], y [m], th [rad] (global frame)",
    "vel": "own velocities v [m/s], w [rad/s]",
    "offset": "desired offset dx [m], dy [m], dth [rad] of (13), global frame: leader minus follower",
    "h": "time step [s]",
    "pose_next": "(out) own pose after h",
    "state_next": "(out) own state after h",
}


#: Units of the plant-state entries, for the documentation of ``state`` arguments.
_STATE_UNITS = {"x": "x [m]", "y": "y [m]", "th": "th [rad]", "v": "v [m/s]", "w": "w [rad/s]"}


def _units(m: NumericModel) -> dict[str, str]:
    """Argument documentation of model ``m``'s functions: the shared entries plus its own."""
    state = ", ".join(_STATE_UNITS.get(s, s) for s in m.plant_state)
    return {**_UNITS, "leader_state": f"leader {state}", "state": f"own {state}", "gains": m.gain_units,
            m.parameter_group: m.parameter_units, m.input_group: m.input_units}


def _summaries(m: NumericModel) -> tuple[str, str]:
    """One-line summaries of model ``m``'s controller and RK4 step, with the paper's equation numbers."""
    eq = m.equations
    ctl = f"{m.name.capitalize()} controller, eq. {eq['controller']}" + (
        f", with velocity errors {eq['recursion']}." if m.velocity_states else ".")
    held = "accelerations" if m.uses_leader_acceleration else "velocities"
    step = f"One RK4 step of the {m.name} plant {eq['plant']} under {eq['controller']}; leader {held} held."
    return ctl, step


def exported_functions() -> tuple[CFunction, ...]:
    """The exported functions: every declared model's controller ((15), (26)), then its RK4 step."""
    models = [numeric_model(name) for name in model_names()]
    table = [(f"{m.name}_controller", controller_function(m.name), _summaries(m)[0], m) for m in models]
    table += [(f"{m.name}_step", step_function(m.name), _summaries(m)[1], m) for m in models]
    out = []
    for name, f, summary, m in table:
        units = _units(m)
        args = tuple(f"{a}[{f.numel_in(k)}]: {units[a]}" for k, a in enumerate(f.name_in()))
        args += tuple(f"{a}[{f.numel_out(k)}]: {units[a]}" for k, a in enumerate(f.name_out()))
        out.append(CFunction(name, f, summary, args))
    return tuple(out)


def _renamed(f: ca.Function, name: str) -> ca.Function:
    args = [ca.SX.sym(n, f.size_in(k)) for k, n in enumerate(f.name_in())]
    res = f.call(args)
    return ca.Function(name, args, res, f.name_in(), f.name_out())


#: Return codes of the documented functions (the suffix of ``<PREFIX>_ERR_<name>``) and their meaning.
ERROR_CODES = {
    "NONFINITE": (1, "an input entry is NaN or infinite"),
    "NONPOSITIVE": (2, "a gain or a model parameter (m, j) is <= 0"),
}


def _positive_inputs(f: ca.Function) -> tuple[str, ...]:
    """The inputs of ``f`` that must be positive: the gains and the model parameters."""
    groups = {"gains"} | {numeric_model(n).parameter_group for n in model_names() if numeric_model(n).parameters}
    return tuple(a for a in f.name_in() if a in groups)


def _signature(prefix: str, fn: CFunction, api: bool = False) -> str:
    f = fn.function
    params = [f"const casadi_real {a}[{f.numel_in(k)}]" for k, a in enumerate(f.name_in())]
    params += [f"casadi_real {a}[{f.numel_out(k)}]" for k, a in enumerate(f.name_out())]
    head = f"{prefix.upper()}_API int" if api else "int"
    return f"{head} {prefix}_{fn.name}({', '.join(params)})"


@dataclass(frozen=True)
class SampledConstants:
    """The certified sample time of a set-up, written into ``<prefix>.h`` (``codegen CONFIG`` with ``sample_time``).

    ``sample_time`` and ``max_sample_time`` are exact rational text (``"1/10"``), ``rate`` the
    certified sampled rate [1/s] of the certificate's ``sampled`` section; ``model`` and
    ``gains`` say which set-up they were certified for.
    """

    model: str
    sample_time: str
    rate: float
    max_sample_time: str
    gains: str

    @classmethod
    def from_certificate(cls, cert) -> "SampledConstants":
        """From a certified :class:`~formation_verify.certification.certificate.Certificate` with a sampled section."""
        s = cert.sampled
        if not cert.certified or s is None or not s.certificates:
            raise ValueError("the certificate does not certify a sample time")
        gains = ", ".join(f"{k} = {v[0]}" if len(set(v)) == 1 else f"{k} = [{', '.join(v)}]"
                          for k, v in cert.gains.items())
        return cls(cert.model, s.sample_time, float(s.rate), s.max_sample_time, gains)


def _down(x: float | Fraction, digits: int = 9) -> str:
    """A C double literal <= x with ``digits`` decimals (a certified rate or limit is never rounded up)."""
    q = Fraction(x)
    return repr(float(Fraction(math.floor(q * 10**digits), 10**digits)))


def _exact(text: str) -> str:
    """The C double literal nearest to the rational ``text`` (``"1/10"`` -> ``0.1``)."""
    return repr(float(Fraction(text)))


def _sampled_lines(prefix: str, sc: SampledConstants) -> list[str]:
    P = prefix.upper()
    return [
        f"/* Sampled-data certificate of the set-up ({sc.model} model; {sc.gains}; constant reference),",
        " * from `formation-verify certify --sample-time` (re-check it with `formation-verify check`):",
        f" * call {prefix}_{sc.model}_controller every {P}_SAMPLE_TIME seconds on every robot, synchronously, and",
        " * hold its output until the next call (zero-order hold).  The linearized sampled loop then decays",
        f" * with rate at least {P}_SAMPLED_RATE [1/s], intersample behaviour included (local exponential",
        f" * stability of the nonlinear sampled loop).  {P}_MAX_SAMPLE_TIME [s] is the largest sample time",
        " * for which a positive rate was certified (not every shorter one is claimed; certify each).",
        f" * ({prefix}_{sc.model}_step re-evaluates the controller at every RK4 stage: it simulates the continuous",
        " * loop, not the held one.) */",
        f"#define {P}_SAMPLE_TIME {_exact(sc.sample_time)}",
        f"#define {P}_SAMPLED_RATE {_down(sc.rate)}",
        f"#define {P}_MAX_SAMPLE_TIME {_down(Fraction(sc.max_sample_time))}",
        "",
    ]


def _header(prefix: str, fns: tuple[CFunction, ...], sampled: SampledConstants | None = None) -> str:
    guard = f"{prefix.upper()}_H"
    lines = [
        "/*",
        f" * {prefix}.h - formation-verify C API (Dasdemir & Loria, IJC 87(9), 2014).",
        " *",
        " * Generated by formation_verify.codegen from the sympy derivation; do not edit.",
        " * All arguments are arrays of casadi_real (double), passed in the order listed;",
        " * inputs are read only, outputs are written.  Each function returns 0 on success;",
        " * it first validates its inputs and, if one is invalid, returns a non-zero code and",
        " * leaves the outputs untouched (nothing is written):",
        *[f" *   {prefix.upper()}_ERR_{k} = {c}: {why}" for k, (c, why) in ERROR_CODES.items()],
        " * Functions are reentrant: work space lives on the stack, nothing is allocated.",
        " * Angles are in radians, lengths in metres, time in seconds (SI throughout).",
        " * Robot i follows robot i-1 (its leader; for i = 1 the reference R0 with zero offset).",
        " *",
        f" * Link with the math library: -lm (e.g. gcc -std=c99 main.c {prefix}.c {prefix}_casadi.c -lm),",
        " * or use the CMakeLists.txt beside this file (library target, links m).  Only the",
        f" * functions below are exported from a shared build ({prefix.upper()}_API); CasADi's internals",
        " * are compiled with hidden visibility there.",
        " *",
    ]
    for fn in fns:
        lines.append(f" * {_signature(prefix, fn)}")
        lines.append(f" *   {fn.summary}")
        lines.extend(f" *     {a}" for a in fn.arguments)
        lines.append(" *")
    P = prefix.upper()
    lines += [" */", f"#ifndef {guard}", f"#define {guard}", "", f'#include "{prefix}_casadi.h"', "",
              f"/* {P}_API marks the exported functions: dllexport on Windows when building the",
              f" * library ({P}_BUILDING), default visibility on GCC/Clang, empty elsewhere. */",
              f"#ifndef {P}_API",
              "#  if defined(_WIN32) || defined(__CYGWIN__)",
              f"#    ifdef {P}_BUILDING",
              f"#      define {P}_API __declspec(dllexport)",
              "#    else",
              f"#      define {P}_API",
              "#    endif",
              "#  elif defined(__GNUC__) && __GNUC__ >= 4",
              f'#    define {P}_API __attribute__((visibility("default")))',
              "#  else",
              f"#    define {P}_API",
              "#  endif",
              "#endif", ""]
    lines += [f"#define {P}_ERR_{k} {c} /* {why} */" for k, (c, why) in ERROR_CODES.items()]
    lines += [""] + (_sampled_lines(prefix, sampled) if sampled is not None else [])
    lines += ["#ifdef __cplusplus", 'extern "C" {', "#endif", ""]
    lines += [f"{_signature(prefix, fn, api=True)};" for fn in fns]
    lines += ["", "#ifdef __cplusplus", "}", "#endif", "", f"#endif /* {guard} */", ""]
    return "\n".join(lines)


def _source(prefix: str, fns: tuple[CFunction, ...]) -> str:
    P = prefix.upper()
    lines = [f"/* {prefix}.c - wrappers over the CasADi-generated code; see {prefix}.h. */",
             "#include <math.h>", f'#include "{prefix}.h"', "",
             "/* 1 if all n entries of a are finite. */",
             f"static int {prefix}_all_finite(const casadi_real* a, int n) {{",
             "  int k;", "  for (k = 0; k < n; ++k) if (!isfinite(a[k])) return 0;", "  return 1;", "}", "",
             "/* 1 if all n entries of a are > 0. */",
             f"static int {prefix}_all_positive(const casadi_real* a, int n) {{",
             "  int k;", "  for (k = 0; k < n; ++k) if (!(a[k] > 0)) return 0;", "  return 1;", "}", ""]
    for fn in fns:
        f, cs = fn.function, f"{prefix}_cs_{fn.name}"
        lines += [f"{_signature(prefix, fn)} {{",
                  f"  const casadi_real* cs_arg[{cs}_SZ_ARG + 1];",
                  f"  casadi_real* cs_res[{cs}_SZ_RES + 1];",
                  f"  casadi_int cs_iw[{cs}_SZ_IW + 1];",
                  f"  casadi_real cs_w[{cs}_SZ_W + 1];"]
        lines += [f"  if (!{prefix}_all_finite({a}, {f.numel_in(k)})) return {P}_ERR_NONFINITE;"
                  for k, a in enumerate(f.name_in())]
        sizes = dict(zip(f.name_in(), (f.numel_in(k) for k in range(f.n_in()))))
        lines += [f"  if (!{prefix}_all_positive({a}, {sizes[a]})) return {P}_ERR_NONPOSITIVE;"
                  for a in _positive_inputs(f)]
        lines += [f"  cs_arg[{k}] = {a};" for k, a in enumerate(f.name_in())]
        lines += [f"  cs_res[{k}] = {a};" for k, a in enumerate(f.name_out())]
        lines += [f"  return {cs}(cs_arg, cs_res, cs_iw, cs_w, 0);", "}", ""]
    return "\n".join(lines)


#: Inputs of the example: R1 at its initial pose of Section 4 following R0 at the origin.
EXAMPLE_INPUTS = {
    "leader_pose": (0.0, 0.0, 0.0), "leader_vel": (15.0, 3.0), "pose": (0.0, -1.0, math.pi / 7),
    "offset": (0.0, 0.0, 0.0), "gains": (2.0, 5.0),
}


#: The trajectory of the example: R0 from ``leader_pose`` with the constant ``leader_vel`` of
#: :data:`EXAMPLE_INPUTS`, R1 from ``pose`` with ``offset`` and ``gains``, ``steps`` RK4 steps of ``h`` [s].
EXAMPLE_TRAJECTORY = {"steps": 300, "h": 0.01}


def _main(prefix: str) -> str:
    a = {k: ", ".join(f"{x!r}" for x in v) for k, v in EXAMPLE_INPUTS.items()}
    steps, h = EXAMPLE_TRAJECTORY["steps"], EXAMPLE_TRAJECTORY["h"]
    return "\n".join([
        f"/* Example 1: one call of {prefix}_kinematic_controller, eq. (15).",
        " * R1 at (0, -1, pi/7) (Section 4) follows R0 at the origin with v0 = 15 m/s, w0 = 3 rad/s,",
        " * gains c1 = 2, c2 = 5.  Prints the commanded v [m/s] and w [rad/s].",
        f" * Example 2: the same R0 and R1 integrated over {steps} RK4 steps of h = {h!r} s with",
        f" * {prefix}_kinematic_step.  R0 is stepped as a robot following a copy of itself (zero errors,",
        " * so (15) gives v = v0, w = w0 exactly).  Prints the final time t [s] and R1's errors (13)",
        " * rotated by (2): e_x [m], e_y [m], e_th [rad].  Link with -lm. */",
        "#include <math.h>", "#include <stdio.h>", f'#include "{prefix}.h"', "",
        "int main(void) {",
        f"  const casadi_real leader_pose[3] = {{{a['leader_pose']}}};",
        f"  const casadi_real leader_vel[2] = {{{a['leader_vel']}}};",
        f"  const casadi_real pose[3] = {{{a['pose']}}};",
        f"  const casadi_real offset[3] = {{{a['offset']}}};",
        f"  const casadi_real gains[2] = {{{a['gains']}}};",
        "  const casadi_real zero[3] = {0.0, 0.0, 0.0};",
        f"  const casadi_real h[1] = {{{h!r}}};",
        "  casadi_real vw[2], r0[3], r1[3], next0[3], next1[3], ex, ey, c, s;",
        "  int k;",
        f"  if ({prefix}_kinematic_controller(leader_pose, leader_vel, pose, offset, gains, vw) != 0) return 1;",
        '  printf("v = %.17g\\nw = %.17g\\n", vw[0], vw[1]);',
        "  for (k = 0; k < 3; ++k) { r0[k] = leader_pose[k]; r1[k] = pose[k]; }",
        f"  for (k = 0; k < {steps}; ++k) {{",
        f"    if ({prefix}_kinematic_step(r0, leader_vel, r1, offset, gains, h, next1) != 0) return 1;",
        f"    if ({prefix}_kinematic_step(r0, leader_vel, r0, zero, gains, h, next0) != 0) return 1;",
        "    r0[0] = next0[0]; r0[1] = next0[1]; r0[2] = next0[2];",
        "    r1[0] = next1[0]; r1[1] = next1[1]; r1[2] = next1[2];",
        "  }",
        "  ex = r0[0] - r1[0] - offset[0];",
        "  ey = r0[1] - r1[1] - offset[1];",
        "  c = cos(r1[2]);",
        "  s = sin(r1[2]);",
        f'  printf("t = %.17g\\n", {steps} * h[0]);',
        '  printf("e_x = %.17g\\ne_y = %.17g\\ne_th = %.17g\\n", c * ex + s * ey, -s * ex + c * ey,',
        "         r0[2] - r1[2] - offset[2]);",
        "  return 0;", "}", ""])


def _cmake(prefix: str) -> str:
    P = prefix.upper()
    return "\n".join([
        f"# CMake build of the {prefix} C export (generated by formation_verify.codegen; do not edit).",
        f"#   cmake -S . -B build && cmake --build build   ->  lib{prefix} + {prefix}_example",
        "# Shared by default (-DBUILD_SHARED_LIBS=OFF for a static library).  Only the documented",
        f"# {prefix}_* functions are exported: CasADi's sources are compiled with hidden visibility and",
        f"# CASADI_SYMBOL_EXPORT empty; {P}_API in {prefix}.h marks the documented API.",
        "cmake_minimum_required(VERSION 3.10)",
        f"project({prefix} LANGUAGES C)",
        f'option(BUILD_SHARED_LIBS "Build lib{prefix} as a shared library" ON)',
        "",
        f"add_library({prefix} {prefix}.c {prefix}_casadi.c)",
        f"set_target_properties({prefix} PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF",
        "                      C_VISIBILITY_PRESET hidden)",
        f"target_compile_definitions({prefix} PRIVATE {P}_BUILDING \"CASADI_SYMBOL_EXPORT=\")",
        f"target_include_directories({prefix} PUBLIC ${{CMAKE_CURRENT_SOURCE_DIR}})",
        "find_library(M_LIBRARY m)",
        "if(M_LIBRARY)",
        f"  target_link_libraries({prefix} PUBLIC ${{M_LIBRARY}})",
        "endif()",
        "",
        f"add_executable({prefix}_example main.c)",
        f"set_target_properties({prefix}_example PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF)",
        f"target_link_libraries({prefix}_example PRIVATE {prefix})",
        "",
        'if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")',
        f"  target_compile_options({prefix} PRIVATE -Wall -Wextra -pedantic)",
        f"  target_compile_options({prefix}_example PRIVATE -Wall -Wextra -pedantic)",
        "endif()",
        ""])


def export_c(out_dir: str | Path, *, prefix: str = "fv", force: bool = False,
             sampled: SampledConstants | None = None) -> list[Path]:
    """Write the C export of the controllers (15), (26) and the RK4 steps.

    Parameters
    ----------
    out_dir : path
        Target directory; created if missing.
    prefix : str
        C identifier prefixing every exported symbol and file name.
    force : bool
        Allow writing into an existing non-empty directory (files are overwritten).
    sampled : SampledConstants, optional
        A certified sample time: ``<PREFIX>_SAMPLE_TIME``, ``<PREFIX>_SAMPLED_RATE`` and
        ``<PREFIX>_MAX_SAMPLE_TIME`` are defined, documented, in ``<prefix>.h``.

    Returns
    -------
    list of pathlib.Path
        The files written: ``<prefix>_casadi.c/.h``, ``<prefix>.h``, ``<prefix>.c``, ``main.c``,
        ``CMakeLists.txt``.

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
    for name, text in ((f"{prefix}.h", _header(prefix, fns, sampled)), (f"{prefix}.c", _source(prefix, fns)),
                       ("main.c", _main(prefix)), ("CMakeLists.txt", _cmake(prefix))):
        (out / name).write_text(text)
        files.append(out / name)
    return files
