"""The notebook-facing API: lazy names and ``dir()``, fv.load / simulate / certify / prove on a path, a
Spec or a Scenario, LaTeX names, rich reprs of Claim and Trajectory, ``to_pandas``, and plots that
leave matplotlib's backend alone (checked in a real Jupyter kernel too)."""
from __future__ import annotations

import html
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

import formation_verify as fv
from formation_verify import api
from formation_verify.claims import Claim
from formation_verify.errors import SpecError
from formation_verify.numeric.compose import disturbance_channels
from formation_verify.scenarios import paper
from formation_verify.spec import paper_spec
from formation_verify.symbolic.latex import latex, latex_name
from formation_verify.symbolic.symbols import PAIR as P

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "formation_verify"


@pytest.fixture(scope="module")
def config(tmp_path_factory) -> Path:
    from formation_verify.cli import main
    path = tmp_path_factory.mktemp("api") / "mine.toml"
    assert main(["init", str(path)]) == 0
    return path


@pytest.fixture(scope="module")
def traj():
    return fv.simulate(paper("dynamic", disturbance=True))


# ------------------------------------------------------------------ lazy names
def test_dir_lists_the_lazy_api():
    names = dir(fv)
    for name in ("load", "simulate", "certify", "prove", "scenarios", "plots", "paper_spec", "init_printing",
                 "__version__"):
        assert name in names
    assert set(fv._LAZY) <= set(names)
    assert "importlib" not in names and "sys" not in names  # the module's own imports are not API


def test_no_lazy_function_shares_its_name_with_a_submodule():
    """A function-valued name that is also ``formation_verify/<name>.py`` or a folder would flip to the
    module once the submodule is imported (the old ``fv.certify`` bug)."""
    clashes = [name for name, (_, attr) in fv._LAZY.items()
               if attr is not None and ((PACKAGE / f"{name}.py").exists() or (PACKAGE / name).is_dir()
                                        or (name == "prove" and (ROOT / "proofs" / f"{name}.py").exists()))]
    assert clashes == []


ORDERS = [
    "import formation_verify.certification.pipeline",
    "from formation_verify.commands import certify as c, prove as p, simulate as s",
    "import formation_verify.proofs, formation_verify.simulation, formation_verify.report.plots",
    "from formation_verify import certify",
]


@pytest.mark.parametrize("first", ORDERS)
def test_entry_points_are_functions_in_every_import_order(first):
    code = (f"{first}\nimport formation_verify as fv, formation_verify.api as api\n"
            "for n in ('certify', 'simulate', 'prove', 'load'):\n"
            "    f = getattr(fv, n)\n"
            "    assert callable(f) and f is getattr(api, n), (n, f)\n"
            "print('ok')\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


# ------------------------------------------------------------------ fv.load and the entry points
def test_load_gives_the_spec_and_every_entry_point_takes_a_path_spec_or_scenario(config):
    spec = fv.load(config)
    assert spec == fv.load_spec(config) and spec.source == str(config)
    by_path, by_spec = fv.simulate(config), fv.simulate(api.as_scenario(spec))
    assert np.array_equal(by_path.errors, by_spec.errors)
    assert by_path.scenario.name == "mine"
    ids = [c.id for c in fv.prove(config)]
    assert ids == [c.id for c in fv.prove(spec)] == [c.id for c in fv.prove(by_path.scenario)]
    a, b = fv.certify(config, necessity=False), fv.certify(by_path.scenario, necessity=False)
    assert a.certified and a.to_json() == b.to_json()


@pytest.mark.parametrize("bad", [42, None, ["formation.toml"], b"formation.toml"])
def test_entry_points_reject_what_is_not_a_set_up(bad):
    for f in (fv.simulate, fv.certify, fv.prove):
        with pytest.raises(SpecError) as err:
            f(bad)
        assert err.value.key == "setup" and "a config path, a Spec or a Scenario" in str(err.value)


def test_load_of_a_missing_file_is_a_keyed_error(tmp_path):
    with pytest.raises(SpecError) as err:
        fv.load(tmp_path / "nope.toml")
    assert "no such file" in str(err.value)


# ------------------------------------------------------------------ LaTeX names
def test_symbols_print_with_greek_names_and_keep_their_sympy_names():
    assert latex(P.e_th) == r"e_{\theta}" and P.e_th.name == "e_th"
    assert latex(P.dth) == r"\Delta\theta" and P.dth.name == "dth"
    assert latex(P.wL) == r"\omega_{L}" and latex(P.w0) == r"\omega_{0}" and latex(P.e_w) == r"e_{\omega}"
    assert latex(P.wL_dot) == r"\dot{\omega}_{L}" and latex(P.dx) == r"\Delta x"
    assert latex(sp.Symbol("e_th_3")) == r"e_{\theta,3}"
    assert latex(sp.cos(P.e_th + P.dth)) == r"\cos{\left(\Delta\theta + e_{\theta} \right)}"
    # names without a known part print exactly as sympy prints them
    for name in ("c1", "v_L", "e_x", "Psi_2", "x_3"):
        assert latex(sp.Symbol(name)) == sp.latex(sp.Symbol(name)) and latex_name(name) is None


# ------------------------------------------------------------------ reprs
@pytest.fixture(scope="module")
def claims():
    return {c.id: c for c in fv.prove(paper_spec("kinematic"))}


def test_claim_html_shows_the_full_evidence_and_latex_expressions(claims):
    c = claims["P31.eq14"]
    page = c._repr_html_()
    assert html.escape(c.evidence) in page and html.escape(c.correction) in page and "..." not in c.evidence
    assert "$$" in page and r"\Delta\theta" in page and c.verdict.value in page


def test_claim_latex_is_one_balanced_math_block(claims):
    text = claims["P31.eq14"]._repr_latex_()
    assert text.startswith("$") and text.endswith("$") and text.count("$") == 2
    assert text.count("{") == text.count("}") and r"\Delta\theta" in text
    odd = Claim("a_b%#", ("(1)",), "s", "verified", "e", expressions={"x": P.e_th})
    assert r"a\_b\%\#" in odd._repr_latex_()


def test_trajectory_repr_is_short_and_html_lists_the_robots(traj):
    text = repr(traj)
    assert len(text) < 200 and "array" not in text and "paper-dynamic-disturbed" in text
    page = traj._repr_html_()
    assert page.count("<tr>") == traj.n + 1 and "R5" in page and "[m]" in page


def test_to_pandas_columns_hold_the_arrays(traj):
    pd = pytest.importorskip("pandas", reason="pandas is optional (the [test] extra installs it)")
    df = traj.to_pandas()
    assert isinstance(df, pd.DataFrame) and df.index.name == "t" and np.array_equal(df.index.to_numpy(), traj.t)
    assert np.array_equal(df["e_th_3"].to_numpy(), traj.errors[:, 2, 2])
    assert np.array_equal(df["x_0"].to_numpy(), traj.states[:, 0, 0])
    assert np.array_equal(df["v_2"].to_numpy(), traj.states[:, 2, 3])      # dynamic: v is a state
    assert np.array_equal(df["u1_cmd_4"].to_numpy(), traj.commands[:, 3, 0])
    v = disturbance_channels(traj.scenario.model).index("v")
    assert np.array_equal(df["d_v_2"].to_numpy(), traj.disturbance[:, 1, v])  # R2's delta_v, the only one
    assert [c for c in df.columns if c.startswith("d_")] == ["d_v_2"]
    assert df.shape == (traj.t.size, 6 * 5 + 5 * (3 + 2 + 3) + 1)


# ------------------------------------------------------------------ backend
def test_library_plots_leave_the_backend_alone(tmp_path):
    """After plots (shown, saved as png/pdf/svg) the backend a user selected is still selected."""
    code = f"""
import matplotlib
matplotlib.use("svg")
import formation_verify as fv
from formation_verify.scenarios import paper
traj = fv.simulate(paper("kinematic").with_options(duration=5.0, switches=()))
fig = fv.plots.plot_paths(traj)
for ext in ("png", "pdf", "svg"):
    fv.plots.save(fig, r"{tmp_path}/paths." + ext)
fv.plots.plot_overview(traj, r"{tmp_path}/errors.png")
assert matplotlib.get_backend() == "svg", matplotlib.get_backend()
print("ok")
"""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
    assert len(list(tmp_path.iterdir())) == 4


def test_the_backend_check_sees_a_forced_backend(tmp_path):
    """Deliberately broken: a plot that forces Agg (the old library code) is caught by the same check."""
    code = """
import matplotlib
matplotlib.use("svg")
matplotlib.use("Agg", force=True)
assert matplotlib.get_backend() == "svg", matplotlib.get_backend()
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode != 0 and "agg" in out.stderr.lower()


def test_no_library_module_selects_a_backend_or_imports_pyplot():
    pattern = re.compile(r"^\s*(import matplotlib\.pyplot|from matplotlib import .*pyplot|from matplotlib\.pyplot )"
                         r"|matplotlib\.use\(|\bplt\.", re.M)
    hits = [str(p.relative_to(ROOT)) for p in sorted(PACKAGE.rglob("*.py"))
            if "commands" not in p.parts and pattern.search(p.read_text())]
    assert hits == []
    assert pattern.search("import matplotlib\nmatplotlib.use('Agg', force=True)\n")  # the old plots.py


@pytest.mark.slow
def test_inline_figures_still_show_in_a_kernel_after_a_library_plot():
    """notebooks/simulate.py in a Jupyter kernel: the library Figure and a pyplot figure after it both display."""
    jupytext = pytest.importorskip("jupytext")
    from nbclient import NotebookClient

    nb = jupytext.read(ROOT / "notebooks" / "simulate.py")
    NotebookClient(nb, timeout=600, kernel_name="python3").execute()
    code = [c for c in nb.cells if c.cell_type == "code"]
    lib = next(c for c in code if "plot_paths" in c.source)
    after = next(c for c in code if "plt.show()" in c.source)
    assert any("image/png" in o.get("data", {}) for o in lib.outputs)
    assert any("image/png" in o.get("data", {}) for o in after.outputs)
    shown = [o for c in code for o in c.outputs if "text/latex" in o.get("data", {})]
    assert shown and r"\Delta\theta" in shown[-1]["data"]["text/latex"]
