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


def _cut(text: str, width: int | None) -> str:
    """``text`` on one line, cut to ``width`` with "..." (no cut when ``width`` is None)."""
    text = " ".join(str(text).split())
    return text if width is None or len(text) <= width else text[: width - 3] + "..."


def _correction(c: Claim) -> str:
    if c.correction is not None:
        return c.correction
    return "none given (a hypothesis of this set-up fails; see the evidence)"


def _claim_block(c: Claim) -> list[str]:
    """Every field of a claim, in full (``prove --verbose``); absent fields are left out."""
    verdict = c.verdict.value + ("*" if c.correction_verified else "")
    lines = [f"{c.id}  {' '.join(c.equations)}  {verdict}", f"    statement: {_cut(c.statement, None)}",
             f"    evidence: {_cut(c.evidence, None)}"]
    for name in ("residual", "condition"):
        if getattr(c, name) is not None:
            lines.append(f"    {name}: {_cut(getattr(c, name), None)}")
    if c.verdict in (REFUTED, CONDITIONAL):
        lines.append(f"    correction: {_cut(_correction(c), None)}")
        if c.correction is not None:
            lines.append(f"    correction verified: {'yes' if c.correction_verified else 'no'}")
    if c.assumptions:
        lines.append(f"    assumptions: {', '.join(c.assumptions)}")
    return lines


def claims_table(claims: Sequence[Claim], specs: Sequence = (), *, verbose: bool = False) -> str:
    """One line per claim: id, equations, verdict, one line of evidence; then the findings and the summary.

    With ``verbose`` every claim is printed in full instead (statement, evidence, residual,
    condition, correction, assumptions), nothing cut.
    """
    def cut(width: int) -> int | None:  # no cut in verbose mode
        return None if verbose else width

    lines = [f"set-up: {describe_spec(s)}" for s in specs]
    lines.append("")
    if verbose:
        for c in claims:
            lines += _claim_block(c) + [""]
    else:
        head = f"{'claim':<24} {'equations':<22} {'verdict':<13} evidence"
        lines += [head, "-" * len(head)]
        for c in claims:
            verdict = c.verdict.value + ("*" if c.correction_verified else "")
            lines.append(f"{c.id:<24} {_cut(' '.join(c.equations), 22):<22} {verdict:<13} {_cut(c.evidence, 110)}")
    findings = [c for c in claims if c.verdict in (REFUTED, CONDITIONAL)]
    if findings:
        lines += ["", "findings (* = the tool verified the correction):"]
        for c in findings:
            lines.append(f"- {c.id} {' '.join(c.equations)}: {_cut(c.statement, cut(140))}")
            if c.condition:
                lines.append(f"    holds iff: {_cut(c.condition, cut(140))}")
            lines.append(f"    correction: {_cut(_correction(c), cut(300))}")
    counts = {v: sum(c.verdict == v for c in claims) for v in VERDICTS}
    undecided = [c.id for c in claims if not c.decided]
    lines += ["", f"{len(claims)} claims: " + ", ".join(f"{n} {v}" for v, n in counts.items())
              + (f"; not settled (a failed hypothesis of this set-up, or undecided): {', '.join(undecided)}"
                 if undecided else "; every claim decided")]
    if not verbose and any(len(" ".join(str(c.evidence).split())) > 110 for c in claims):
        lines.append("(evidence cut at 110 characters: --verbose prints every claim in full, --json as data)")
    return "\n".join(lines) + "\n"


def claims_json(claims: Sequence[Claim], specs: Sequence = ()) -> dict:
    """The JSON document of ``prove --json``: set-ups, claims (:meth:`Claim.as_json`), all decided?"""
    return {
        "setups": [describe_spec(s) for s in specs],
        "claims": [c.as_json() for c in claims],
        "decided": all(c.decided for c in claims),
    }
