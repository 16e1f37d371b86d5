"""Text tables and JSON documents of the claims that ``prove`` decides."""
from __future__ import annotations

from typing import Sequence

from formation_verify.claims import CONDITIONAL, REFUTED, VERDICTS, Claim

__all__ = ["claims_table", "claims_json", "describe_spec"]


def describe_spec(spec) -> str:
    """One line naming a set-up: model, number of robots, reference (v0, w0) and where it came from."""
    ref = spec.reference
    return (f"{spec.model} model, {spec.robots} robots, v0 = {ref.v0}, w0 = {ref.w0}, "
            f"from {spec.source}")


def _cut(text: str, width: int) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= width else text[: width - 3] + "..."


def claims_table(claims: Sequence[Claim], specs: Sequence = ()) -> str:
    """One line per claim: id, equations, verdict, one line of evidence; then the summary."""
    lines = [f"set-up: {describe_spec(s)}" for s in specs]
    lines.append("")
    head = f"{'claim':<24} {'equations':<22} {'verdict':<13} evidence"
    lines += [head, "-" * len(head)]
    for c in claims:
        verdict = c.verdict.value + ("*" if c.correction_verified else "")
        lines.append(f"{c.id:<24} {_cut(' '.join(c.equations), 22):<22} {verdict:<13} {_cut(c.evidence, 110)}")
    findings = [c for c in claims if c.verdict in (REFUTED, CONDITIONAL)]
    if findings:
        lines += ["", "findings (* = the tool verified the correction):"]
        for c in findings:
            lines.append(f"- {c.id} {' '.join(c.equations)}: {_cut(c.statement, 140)}")
            if c.condition:
                lines.append(f"    holds iff: {_cut(c.condition, 140)}")
            lines.append(f"    correction: {_cut(c.correction, 300)}")
    counts = {v: sum(c.verdict == v for c in claims) for v in VERDICTS}
    undecided = [c.id for c in claims if not c.decided]
    lines += ["", f"{len(claims)} claims: " + ", ".join(f"{n} {v}" for v, n in counts.items())
              + (f"; not settled (a failed hypothesis of this set-up, or undecided): {', '.join(undecided)}"
                 if undecided else "; every claim decided")]
    return "\n".join(lines) + "\n"


def claims_json(claims: Sequence[Claim], specs: Sequence = ()) -> dict:
    """The JSON document of ``prove --json``: set-ups, claims (:meth:`Claim.as_json`), all decided?"""
    return {
        "setups": [describe_spec(s) for s in specs],
        "claims": [c.as_json() for c in claims],
        "decided": all(c.decided for c in claims),
    }
