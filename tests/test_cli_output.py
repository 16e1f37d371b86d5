"""What the commands print: ``prove --verbose`` cuts nothing, no Python ``None`` in prove's text,
``simulate --no-plots`` does not claim plots."""
from __future__ import annotations

import re

import pytest

from formation_verify.cli import main
from formation_verify.proofs import prove
from formation_verify.report.text import claims_table
from formation_verify.spec import paper_spec, spec_from_dict

NONE = re.compile(r"\bNone\b")


@pytest.fixture(scope="module")
def refused(tmp_path_factory):
    """A set-up whose reference is not PE: claims without a correction (they printed ``correction: None``)."""
    path = tmp_path_factory.mktemp("out") / "bad.toml"
    path.write_text('model = "kinematic"\nrobots = 2\n[reference]\nv0 = "1"\nw0 = "exp(-t)"\n'
                    '[gains]\nc1 = 2\nc2 = 5\n')
    return path


def test_prove_verbose_prints_every_claim_in_full(capsys):
    assert main(["prove", "--model", "dynamic", "--verbose"]) == 0
    out = capsys.readouterr().out
    for c in prove(paper_spec("dynamic")):
        for text in (c.statement, c.evidence, c.residual, c.condition, c.correction):
            if text is not None:
                assert " ".join(text.split()) in out, (c.id, text[:60])
    assert not NONE.search(out)


def test_the_table_says_where_the_cut_evidence_is(capsys):
    assert main(["prove", "--model", "dynamic"]) == 0
    out = capsys.readouterr().out
    assert "..." in out and "--verbose prints every claim in full" in out


def test_prove_prints_no_none_for_a_failed_hypothesis(refused, capsys):
    for extra in ([], ["--verbose"]):
        assert main(["prove", str(refused), *extra]) == 1
        out = capsys.readouterr().out
        assert "P31.eq11" in out and not NONE.search(out)
        assert "correction: none given" in out


def test_the_none_check_sees_a_leak():
    """Deliberately broken: a correction that is None, printed with an f-string, is caught."""
    (c,) = [c for c in prove(spec_from_dict({"model": "kinematic", "robots": 1, "reference": {"w0": "exp(-t)"},
                                             "gains": {"c1": 2, "c2": 5}})) if c.id == "P31.eq11"]
    assert c.correction is None and NONE.search(f"correction: {c.correction}")
    assert not NONE.search(claims_table([c]))


def test_verbose_and_json_are_exclusive(capsys):
    assert main(["prove", "--verbose", "--json"]) == 2


def test_simulate_no_plots_does_not_say_it_wrote_plots(tmp_path, capsys):
    assert main(["simulate", "--duration", "2", "--no-plots", "--no-progress", "--out", str(tmp_path / "a")]) == 0
    out = capsys.readouterr().out
    wrote = out.strip().splitlines()[-1]
    assert wrote.endswith("summary.json, summary.csv") and ".png" not in out and not NONE.search(out)
    assert not list((tmp_path / "a").glob("*.png"))
    assert main(["simulate", "--duration", "2", "--no-progress", "--out", str(tmp_path / "b")]) == 0
    out = capsys.readouterr().out
    assert "errors.png and paths.png" in out
    assert {p.name for p in (tmp_path / "b").glob("*.png")} == {"errors.png", "paths.png"}
