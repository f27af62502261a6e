"""Execute notebooks/04_lyapunov_checks.ipynb end to end (plots suppressed)."""

import os
import time
from pathlib import Path

import nbformat
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "04_lyapunov_checks.ipynb"


def test_notebook_04_runs_without_errors(monkeypatch):
    monkeypatch.setenv("EHAS_NO_PLOTS", "1")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = NotebookClient(nb, kernel_name="python3", timeout=120,
                            resources={"metadata": {"path": str(NOTEBOOK.parent)}})
    start = time.perf_counter()
    client.execute()  # raises CellExecutionError on the first failing cell
    elapsed = time.perf_counter() - start
    outputs = "".join(
        out.get("text", "") for cell in nb.cells if cell.cell_type == "code"
        for out in cell.get("outputs", []))
    # The Hurwitz table marks (5, 0) unstable; the scalar example's code and hand values
    # agree to the printed digits; each bad design prints a FAIL of its named check.
    assert "      5        NO     yes     yes     yes" in outputs
    assert "bound    code 0.100000   hand 0.100000" in outputs
    for name in ("sampled_data", "hurwitz", "decoupling.rank"):
        assert any(line.startswith("FAIL") and f" {name} " in line
                   for line in outputs.splitlines()), name
    assert os.environ["EHAS_NO_PLOTS"] == "1"
    assert elapsed < 60.0  # the brief's budget for this notebook
