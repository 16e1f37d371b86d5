"""The README's Python examples run as printed (an example that can be wrong must fail a test)."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()


def _python_blocks(section: str) -> list[str]:
    start = README.index(f"## {section}")
    end = README.find("\n## ", start + 3)
    body = README[start:end if end > 0 else None]
    return re.findall(r"```python\n(.*?)```", body, flags=re.S)


@pytest.mark.slow
def test_python_api_example_runs(tmp_path, monkeypatch):
    """Run as a user would: in a folder where `formation-verify init` wrote formation.toml."""
    from matplotlib.figure import Figure

    from formation_verify.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["init"]) == 0 and (tmp_path / "formation.toml").is_file()
    blocks = _python_blocks("Python API")
    assert len(blocks) >= 2
    for code in blocks:
        ns = {"my_axes": Figure().add_subplot()}
        exec(compile(code, "README.md (Python API)", "exec"), ns)
    assert (tmp_path / "errors.pdf").is_file()


@pytest.mark.slow
def test_own_robot_model_example_runs_and_certifies():
    from formation_verify.models import unregister_model

    (code,) = _python_blocks("Your own robot model")
    ns: dict = {}
    try:
        exec(compile(code, "README.md (Your own robot model)", "exec"), ns)
        assert all(c.decided for c in ns["claims"]) and any(c.id.startswith("CAS.cross.") for c in ns["claims"])
        assert ns["cert"].certified, ns["cert"].reason
        assert abs(ns["traj"].errors[-1]).max() < abs(ns["traj"].errors[0]).max()
    finally:
        unregister_model("cross")
