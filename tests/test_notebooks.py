"""The notebooks in notebooks/: every one is stored executed (at its normal size, with its
outputs and figures), and every one executes again at small size (GHZ_NOTEBOOK_SMALL=1), where
its assertion cells check what it shows."""

import importlib.util
import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOK_DIR = ROOT / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
MAX_BYTES = int(1.5 * 2**20)  # a stored notebook, outputs included
PLOTTING = ("plt.", "plot_", "Figure(", "atlas_figure", "corner_plot")  # code that draws figures


def test_the_notebooks_exist():
    names = {p.name for p in NOTEBOOKS}
    for want in ("01_quickstart.ipynb", "02_parameter_space.ipynb", "03_gradients.ipynb",
                 "04_boundary.ipynb", "05_emcee.ipynb", "06_fermi_atlas.ipynb",
                 "07_explorer.ipynb"):
        assert want in names


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_is_stored_executed(path):
    """Run top to bottom in one kernel (execution counts 1..n, none skipped), without errors,
    its figures inline, and small enough to commit."""
    assert path.stat().st_size < MAX_BYTES, (path.name, path.stat().st_size)
    book = nbformat.read(path, as_version=4)
    nbformat.validate(book)
    code = [c for c in book.cells if c.cell_type == "code"]
    assert code, path.name
    assert [c.execution_count for c in code] == list(range(1, len(code) + 1)), path.name
    outputs = [o for c in code for o in c.outputs]
    errors = [o for o in outputs if o.output_type == "error"]
    assert not errors, (path.name, [(o.ename, o.evalue) for o in errors])
    assert book.cells[0].cell_type == "markdown", path.name  # it opens with what it shows
    if any(marker in c.source for c in code for marker in PLOTTING):
        images = [o for o in outputs if "image/png" in o.get("data", {})]
        assert images, f"{path.name} draws figures but stores none"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes_at_small_size(path, tmp_path, monkeypatch):
    monkeypatch.setenv("GHZ_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("GHZ_EMCEE_BACKEND", str(tmp_path / "chain.h5"))
    # The kernel imports ghz_jax from this checkout, installed or not.
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(
        p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p))
    before = sorted(p.name for p in NOTEBOOK_DIR.iterdir())
    book = nbformat.read(path, as_version=4)
    NotebookClient(book, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    assert sorted(p.name for p in NOTEBOOK_DIR.iterdir()) == before  # no stray files
    if path.name == "07_explorer.ipynb" and importlib.util.find_spec("ipywidgets"):
        views = [o for c in book.cells if c.cell_type == "code" for o in c.outputs
                 if "application/vnd.jupyter.widget-view+json" in o.get("data", {})]
        assert views, "the explorer's sliders were not displayed"
