"""The README's tour runs as printed, and prints what the comparison reports."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_tour_runs_and_matches_run_one() -> None:
    from ehas.studies import StudyConfig, run_one

    tour = re.search(r"## A tour\n\n```python\n(.*?)```", README.read_text(), re.S).group(1)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(tour, "README tour", "exec"), {})
    first = out.getvalue().splitlines()[0]
    peaks = np.array([float(v) for v in first.strip("[]").split("]")[0].split()])
    # the tour's hand-built loop is the study's `lqr` on `bump` (same loop, same road), so
    # the peaks agree to the digits numpy prints (8 significant: 1e-6 relative is loose)
    m = run_one("lqr", "bump", StudyConfig()).metrics
    expected = [m["peak_heave_acc"], m["peak_pitch_acc"], m["peak_roll_acc"]]
    np.testing.assert_allclose(peaks, expected, rtol=1e-6)
    assert out.getvalue().splitlines()[-1] == "(14, 14)"
