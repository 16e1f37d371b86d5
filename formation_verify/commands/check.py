"""``formation-verify check CERT.json``: re-check a saved certificate exactly, without any solver."""
from __future__ import annotations

import argparse
import sys

HELP = ("Re-check a certificate file in exact rational/ball arithmetic (no solver); exit 0 if it holds, "
        "1 if it is rejected, 2 for an unreadable file.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("certificate", metavar="CERT.json", help="a file written by `certify --json`")


def _check_size(path: str) -> None:
    """Refuse a certificate file above ``MAX_CERTIFICATE_BYTES`` before anything parses it (exit 2)."""
    import os

    from formation_verify.defaults import MAX_CERTIFICATE_BYTES
    from formation_verify.errors import SpecError
    try:
        size = os.stat(path).st_size
    except OSError:
        return  # missing / unreadable: load_certificate reports it
    except (TypeError, ValueError):
        raise SpecError("certificate", f"expected a file path, got {path!r}") from None
    if size > MAX_CERTIFICATE_BYTES:
        raise SpecError(path, f"the file has {size} bytes; the limit for a certificate file is "
                              f"{MAX_CERTIFICATE_BYTES}")


def run(args: argparse.Namespace) -> int:
    from formation_verify.certification import load_certificate, recheck

    from formation_verify.errors import SpecError

    _check_size(args.certificate)
    try:
        cert = load_certificate(args.certificate)
    except RecursionError:  # e.g. "[[[[...]]]]": the JSON parser recurses per level
        raise SpecError(args.certificate, "invalid certificate: nested too deeply") from None
    result = recheck(cert)
    ok = result.ok
    for m in result.messages:
        sys.stdout.write(m + "\n")
    sys.stdout.write(("VALID" if ok else "REJECTED") + f": {args.certificate}\n")
    return 0 if ok else 1
