"""The folder ``ehas codegen`` writes for the default RMPC law (issue #15, item 7): the
README names the shipped files, the 115 law states are documented with their initial
values, the EH command has its true unit, and ``make check`` passes."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from ehas.cli import main
from ehas.studies import StudyConfig, build_controller

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                                reason="needs gcc and make")


def test_rmpc_export_folder(tmp_path, capsys) -> None:
    out = tmp_path / "rmpc"
    assert main(["codegen", "--controller", "rmpc", "--out", str(out), "--no-compile"]) == 0
    capsys.readouterr()
    readme = (out / "README.md").read_text()
    assert "./main example_inputs.csv" in readme and "./main inputs.csv" not in readme
    # the initial state: one row per law state, with the controller's own values
    controller, _ = build_controller("rmpc", StudyConfig())
    x0 = controller.initial_state()
    rows = (out / "initial_state.csv").read_text().splitlines()[1:]
    # the force-rate RMPC: 4 held forces, 7 x 8 FLS weights, 7 robust gains, 52 force loop
    assert len(rows) == x0.size == 119
    np.testing.assert_array_equal([float(r.split(",")[2]) for r in rows], x0)
    names = [r.split(",")[1] for r in rows]
    assert len(set(names)) == 119 and names[0] == "held_force.FL"
    assert names[4] == "fls_weight.channel0.rule0"
    assert names[-1] == "force_loop.RR.anti_windup"
    assert f"| 118 | {names[-1]} | 0.0 |" in readme
    # the command is the normalised valve command, clipped to the command limit, not A
    h = StudyConfig().params.hydraulics
    row = next(ln for ln in readme.splitlines() if "`res[1]` (command)" in ln)
    assert "| command | - |" in row and f"clipped to ±{h.command_limit:g}" in row
    assert " A " not in row and "| A |" not in row
    expected = np.loadtxt(out / "expected_outputs.csv", delimiter=",", skiprows=1)
    assert np.max(np.abs(expected[:, -4:])) <= h.command_limit
    proc = subprocess.run(["make", "check"], cwd=out, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0 and "PASS" in proc.stdout, proc.stdout + proc.stderr
