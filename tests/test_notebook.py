"""The exploration notebook: its jupytext pair is in sync, and it runs without a cell error.

`notebooks/explore.py` (jupytext `py:percent`) is the reviewed source; `notebooks/explore.ipynb`
is generated from it with `jupytext --to ipynb notebooks/explore.py`. Execution takes about
two minutes on a 2-core CPU, most of it the JIT compile of the eq. 3 solver.
"""

import json
from pathlib import Path

import pytest

# The notebook runs end to end (about two minutes).
pytestmark = pytest.mark.slow

jupytext = pytest.importorskip("jupytext")
nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
SOURCE = NOTEBOOKS / "explore.py"
NOTEBOOK = NOTEBOOKS / "explore.ipynb"
REGENERATE = "regenerate it with `jupytext --to ipynb notebooks/explore.py`"


def cells(nb):
    return [(cell.cell_type, cell.source) for cell in nb.cells]


def test_notebook_is_paired_with_its_percent_source():
    source = jupytext.read(SOURCE)
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    for nb in (source, notebook):
        assert nb.metadata["jupytext"]["formats"] == "ipynb,py:percent"
    assert cells(notebook) == cells(source), f"explore.ipynb is out of date: {REGENERATE}"
    assert all(not cell.get("outputs") for cell in notebook.cells), (
        f"explore.ipynb is stored with outputs: {REGENERATE}"
    )


def test_notebook_runs_without_errors(tmp_path, monkeypatch):
    monkeypatch.setenv("EXPLORE_OUT", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = nbclient.NotebookClient(
        nb,
        timeout=600,
        kernel_name="python3",
        resources={"metadata": {"path": str(NOTEBOOKS)}},
    )
    client.execute()  # raises CellExecutionError naming the cell on the first error

    figures = ["pendulum_optimum", "tradeoff", "swings", "fits", "bridge_check", "sim_run"]
    for name in figures:
        assert (tmp_path / f"{name}.png").stat().st_size > 0, name
    profile = json.loads((tmp_path / "profiles" / "DISMM_90.json").read_text())
    assert profile["family"] == "dismm" and profile["provenance"]["cost"] == "eq3"
    assert (tmp_path / "sim_run.csv").read_text().count("\n") > 100
    summary = json.loads((tmp_path / "bridge_log" / "sim_run.summary.json").read_text())
    assert summary["faults"]["fault_rows"] == 0
    images = [
        output
        for cell in nb.cells
        for output in cell.get("outputs", [])
        if "image/png" in output.get("data", {})
    ]
    assert len(images) >= len(figures)  # the figures are drawn inline too
