"""``ehas check``'s generated-code row compares the compiled C with the law evaluated
independently, so it can fail (the audit's mutant: it compared the export with itself)."""

from __future__ import annotations

import shutil

import casadi as ca
import pytest

from ehas import checks
from ehas.design import codegen as cg

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


def _force_law(gain: float = 1.0) -> ca.Function:
    """A small law with the force-law signature (state 2, body state 14, road 4)."""
    c = ca.SX.sym("law_state", 2)
    x = ca.SX.sym("body_state", 14)
    q = ca.SX.sym("road", 4)
    force = gain * (-2.0e4 * x[7:11] - 1.5e3 * ca.tanh(x[0:4] - q) + 10.0 * c[0])
    return ca.Function("force_law", [c, x, q], [ca.vertcat(0.9 * c[0] + x[7], 0.5 * c[1]),
                                                force],
                       ["law_state", "body_state", "road"], ["law_state_next", "force"])


def test_the_codegen_row_passes_for_a_faithful_export() -> None:
    row = checks.default_codegen_check(_force_law(), checks.CheckSettings(codegen_samples=50))
    assert row.passed and row.figure <= 1e-12, row
    assert "CasADi's VM" in row.detail


def test_the_codegen_row_fails_when_the_compiled_function_differs(monkeypatch) -> None:
    real_export = cg.export_c

    def wrong_export(law, out_dir, **kwargs):
        # the exporter generates C for a law whose force differs by 1e-9 relative
        return real_export(_force_law(1.0 + 1e-9), out_dir, **kwargs)

    monkeypatch.setattr(cg, "export_c", wrong_export)
    row = checks.default_codegen_check(_force_law(), checks.CheckSettings(codegen_samples=50))
    # a 1e-9 relative change is 1000 times the 1e-12 tolerance
    assert not row.passed and row.figure >= 5e-10, row


@pytest.mark.slow
def test_the_qp_mpc_codegen_row_runs_the_c_beside_the_python_route() -> None:
    """The QP-MPC's row (ideal actuators: no force loop to identify): the DAQP route in C
    against the controller's Python route on its own closed-loop MPC inputs."""
    from ehas.design.fullcar.mpc import QPMPCController
    from ehas.models.plant import Plant
    from ehas.studies import StudyConfig

    study = StudyConfig()
    plant = Plant(study.params, "ideal")
    row = checks.mpc_codegen_check(QPMPCController(study.params, plant), plant, study,
                                   quick=True)
    assert row.name == "codegen" and row.passed, row
    assert row.figure <= cg.FIRST_MOVE_TOL_N and "0 active-set or fallback" in row.detail
