"""Execute notebooks/02_fopid_actuator.ipynb end to end (plots suppressed)."""

from pathlib import Path

import nbformat
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "02_fopid_actuator.ipynb"


def test_notebook_02_runs_without_errors(monkeypatch):
    monkeypatch.setenv("EHAS_NO_PLOTS", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = NotebookClient(nb, kernel_name="python3", timeout=120,
                            resources={"metadata": {"path": str(NOTEBOOK.parent)}})
    client.execute()  # raises CellExecutionError on the first failing cell
    outputs = "".join(
        out.get("text", "") for cell in nb.cells if cell.cell_type == "code"
        for out in cell.get("outputs", []))
    # The notebook checks the published Oustaloup value and prints both step comparisons.
    assert "expected 45.02" in outputs
    assert "fopid: rise" in outputs and "pid  : rise" in outputs
