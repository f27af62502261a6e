"""Execute notebooks/01_derive_rmpc.ipynb end to end (plots suppressed)."""

import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "01_derive_rmpc.ipynb"


def test_notebook_01_runs_without_errors(monkeypatch):
    monkeypatch.setenv("EHAS_NO_PLOTS", "1")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = NotebookClient(nb, kernel_name="python3", timeout=120,
                            resources={"metadata": {"path": str(NOTEBOOK.parent)}})
    client.execute()  # raises CellExecutionError on the first failing cell
    outputs = "".join(
        out.get("text", "") for cell in nb.cells if cell.cell_type == "code"
        for out in cell.get("outputs", []))
    # The notebook prints the derived relative degrees and the locked-suspension warning.
    assert "'z': 2" in outputs and "'z': 4" in outputs
    assert "DesignWarning" in outputs
    assert os.environ["EHAS_NO_PLOTS"] == "1"


if __name__ == "__main__":  # pragma: no cover
    pytest.main([__file__])
