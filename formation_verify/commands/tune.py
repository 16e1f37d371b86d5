"""``formation-verify tune CONFIG --out TUNED.toml``: gains for the best certified rate (or ball) under limits."""
from __future__ import annotations

import argparse
import sys

from formation_verify.commands._common import (add_backend_arguments, add_config_arguments, check_output_path,
                                               specs_from_args)
from formation_verify.errors import SpecError

HELP = ("Search one gain set for all robots that maximizes the certified closed-loop rate (--objective rate) or the "
        "largest ball on which the actuator limits hold (--objective ball), subject to [limits] / --limits; writes "
        "the tuned config (--out) and its certificate (--cert, default TUNED.cert.json).")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser, allow_all=False)
    parser.add_argument("--out", required=True, metavar="TUNED.toml", help="the tuned config (written atomically)")
    parser.add_argument("--cert", default=None, metavar="PATH",
                        help="the tuned config's certificate (default: TUNED.cert.json beside --out)")
    parser.add_argument("--objective", default="rate", choices=("rate", "ball"),
                        help="maximize the certified rate (default) or the certified ball under the limits")
    parser.add_argument("--limits", default=None, metavar="KEY=VALUE[,KEY=VALUE]",
                        help="actuator limits overriding [limits], e.g. v_max=20,w_max=6 (kinematic) or "
                             "u1_max=50,u2_max=20 (dynamic)")
    add_backend_arguments(parser, "run the search's starts")


def _limits(text: str | None) -> dict[str, str]:
    if text is None:
        return {}
    out = {}
    for part in text.split(","):
        if "=" not in part:
            raise SpecError("--limits", f"expected KEY=VALUE[,KEY=VALUE], got {text!r}")
        k, v = (x.strip() for x in part.split("=", 1))
        if not k or k in out:
            raise SpecError("--limits", f"empty or repeated key in {text!r}")
        out[k] = v
    return out


def _cert_path(out: str, cert: str | None) -> str:
    if cert is not None:
        return cert
    from pathlib import Path

    p = Path(out)
    return str(p.with_name(p.stem + ".cert.json"))


def run(args: argparse.Namespace) -> int:
    check_output_path(args.out, "--out")  # before any computation
    cert_path = _cert_path(args.out, args.cert)
    check_output_path(cert_path, "--cert")
    from formation_verify.parallel import Backend

    backend = Backend(workers=args.workers, scheduler=args.scheduler)
    if args.model is None and args.config is None:
        args.model = "kinematic"
    (spec,) = specs_from_args(args, default_model="kinematic")
    overrides = _limits(args.limits)
    from formation_verify.certification.limits import limits_from_spec
    from formation_verify.certification.pipeline import options_from_spec
    from formation_verify.certification.tuning import tune, with_gains

    merged = with_gains(spec, {}, overrides) if overrides else spec
    limits_from_spec(merged)   # validated before any work
    options_from_spec(merged)
    if args.objective == "ball" and not limits_from_spec(merged):
        raise SpecError("--objective", "objective ball needs actuator limits ([limits] or --limits)")
    from formation_verify.commands._regions import engine_map

    result = tune(spec, objective=args.objective, limits=overrides or None, map_=engine_map(backend))
    cert = result.certificate
    gains = ", ".join(f"{k} = {v}" for k, v in result.gains.items())
    if not cert.certified:
        sys.stdout.write(f"NOT CERTIFIED: no tuned gain set certifies ({result.evaluations} evaluations): "
                         f"{cert.reason}; nothing written\n")
        return 1
    from formation_verify.certification import save_certificates
    from formation_verify.files import write_text_atomic
    from formation_verify.spec_toml import spec_to_toml

    what = (f"certified closed-loop rate {cert.closed_loop_rate:.6g}" if args.objective == "rate" else
            f"largest certified ball {result.value:.6g} (rate {cert.closed_loop_rate:.6g})")
    header = (f"tuned by formation-verify tune (objective {args.objective}): {gains}\n{what}; certificate: "
              f"{cert_path}")
    write_text_atomic(args.out, spec_to_toml(result.spec, header))
    save_certificates([cert], cert_path)
    limits = "" if cert.limits is None else (f"; limits {dict(cert.limits['limits'])} hold on the ball "
                                             f"{float(eval_q(cert.limits['largest_ball'])):.6g}")
    sys.stdout.write(f"tuned {gains}: {what}{limits} ({result.evaluations} evaluations); wrote {args.out} and "
                     f"{cert_path}\n")
    return 0


def eval_q(text: str) -> float:
    from fractions import Fraction

    return float(Fraction(text))
