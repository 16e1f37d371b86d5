"""``formation-verify check CERT.json``: re-check a saved certificate exactly, without any solver."""
from __future__ import annotations

import argparse
import sys

HELP = ("Re-check a certificate file (one certificate or several, as written by `certify --json`) in exact "
        "rational/ball arithmetic (no solver); exit 0 if every certificate holds, 1 if one is rejected, 2 for an "
        "unreadable file.")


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
    from formation_verify.certification import load_certificates, recheck
    from formation_verify.certification.certificate import MalformedCertificate

    from formation_verify.errors import SpecError

    _check_size(args.certificate)
    from formation_verify.commands import _regions
    if _regions.is_regions_file(args.certificate):
        return _regions.check_file(args.certificate)
    try:
        certs = load_certificates(args.certificate)
    except MalformedCertificate as err:
        sys.stdout.write(f"REJECTED: {args.certificate}: {' '.join(str(err).split())}\n")
        return 1
    except RecursionError:  # e.g. "[[[[...]]]]": the JSON parser recurses per level
        raise SpecError(args.certificate, "invalid certificate: nested too deeply") from None
    ok = True
    for k, cert in enumerate(certs):
        result = recheck(cert)
        label = f"[{k + 1}/{len(certs)} {cert.model}] " if len(certs) > 1 else ""
        for m in result.messages:
            sys.stdout.write(label + m + "\n")
        ok &= result.ok
        if not result.ok:
            sys.stdout.write(f"REJECTED: {args.certificate}: {label}{result.reason}\n")
    if ok:
        sys.stdout.write(f"VALID: {args.certificate}" + (f" ({len(certs)} certificates)" if len(certs) > 1 else "")
                         + "\n")
    return 0 if ok else 1
