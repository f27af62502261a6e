"""The two ``codegen`` rows of ``ehas check`` (:func:`ehas.checks.default_codegen_check`,
:func:`ehas.checks.mpc_codegen_check`) against expectations worked out by hand or by a
second route: each row PASSES for the right C library, FAILS for a wrong library and for a
mismatched output (with the figure the mismatch implies), and reports a missing compiler
as an ``error`` row with the compiler's message (never a traceback).

Cheap on purpose: the law has 20 inputs, the QP-MPC a horizon of 3 steps of 50 ms (10 solves
in each 0.5 s run), and every build goes through the compile cache (``EHAS_CACHE_DIR``),
so a re-export of the same C is a cache hit.  The compiler is never stubbed where the
comparison is the thing tested; only the test of how the MPC row adds up and words its two
reports stubs the export, the build, the runs and the comparison (the row only decides and
words there).  Spies pass every call on to the real function and record it.
"""

from __future__ import annotations

import re
import shutil

import casadi as ca
import numpy as np
import pytest

from ehas import checks
from ehas.checks import CheckResult, CheckSettings
from ehas.design import codegen as cg
from ehas.design.codegen.daqp import DAQPVerificationReport
from ehas.design.fullcar.mpc import DAQP_MAX_ITER, QPMPCController
from ehas.errors import ParameterError
from ehas.models.plant import Plant
from ehas.solvers.qp_mpc import MPCSettings
from ehas.studies import MPCSequence, StudyConfig

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

LAW_LIMIT = "<= 1e-12 relative"
MPC_LIMIT = "<= 1e-06 N first move, same active sets"
MPC_DT = 0.05
"""MPC period of the small QP-MPC [s]: 10 solves in each 0.5 s run (20 in each 1 s run)."""
HALF = tuple(0.01 * (k + 1) for k in range(18))
"""A region whose 18 half-widths all differ (x: 0.01 … 0.14, q: 0.15 … 0.18), so a draw
taken from the wrong entry shows."""
LONG_CC = "no-such-cc-" + "x" * 320
"""A compiler that does not exist, named so that its message is longer than 300 characters
(the rows keep the first 300)."""


def _law(gain: float = 1.0, *, n_out: int = 2, symbol: type = ca.SX) -> ca.Function:
    """A force law with the rows' signature: law state 2, body state 14, road 4."""
    c, x, q = symbol.sym("law_state", 2), symbol.sym("body_state", 14), symbol.sym("road", 4)
    force = gain * (-2.0e4 * x[7:11] - 1.5e3 * ca.tanh(x[0:4] - q) + 10.0 * c[0])
    outs = [ca.vertcat(0.9 * c[0] + x[7], 0.5 * c[1]), force][2 - n_out:]
    names = ["law_state_next", "force"][2 - n_out:]
    return ca.Function("force_law", [c, x, q], outs, ["law_state", "body_state", "road"], names)


class _VerifySpy:
    """Records what the default row hands :func:`ehas.design.codegen.verify` (the reference,
    the keywords and every draw of its sampler) and returns the real verdict."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.real = cg.verify
        self.calls: list[tuple[ca.Function, dict]] = []
        self.draws: list[list[np.ndarray]] = []
        monkeypatch.setattr(cg, "verify", self)

    def __call__(self, reference, compiled, samples, **kwargs):
        self.calls.append((reference, kwargs))

        def recorded(rng):
            s = samples(rng)
            self.draws.append([np.array(a, dtype=float) for a in s])
            return s

        return self.real(reference, compiled, recorded, **kwargs)


def _export_spy(monkeypatch: pytest.MonkeyPatch) -> list:
    """Records every ExportResult of :func:`ehas.design.codegen.export_c`."""
    real, seen = cg.export_c, []

    def spy(*args, **kwargs):
        seen.append(real(*args, **kwargs))
        return seen[-1]

    monkeypatch.setattr(cg, "export_c", spy)
    return seen


# --------------------------------------------------------------------------------------------
# The row of a CasADi law
# --------------------------------------------------------------------------------------------


def _detail_figures(detail: str, n: int) -> tuple[float, int]:
    m = re.fullmatch(rf"{n} random inputs, compiled C against the law in CasADi's VM, max abs "
                     r"error (\S+), (\d+) instructions", detail)
    assert m, detail
    return float(m.group(1)), int(m.group(2))


def test_law_row_passes_for_the_right_library_on_draws_from_the_region(monkeypatch) -> None:
    spy, exports = _VerifySpy(monkeypatch), _export_spy(monkeypatch)
    law = _law()
    st = CheckSettings(codegen_samples=40, seed=3, region_half_widths=HALF)
    row = checks.default_codegen_check(law, st)
    # the double build performs CasADi's operations in the same order: within 1e-12
    assert row.name == "codegen" and row.passed is True and 0.0 <= row.figure <= 1e-12
    assert row.limit == LAW_LIMIT
    abs_err, n_instr = _detail_figures(row.detail, 40)
    assert n_instr == exports[0].n_instructions > 0
    # the velocities x[7:11] lie within 0.11, so |force| <= 2e4 * 0.11 + 1.5e3 + 10 < 5e3 N:
    # the largest error is within 1e-12 of that bound
    assert abs_err <= 1e-12 * 5e3
    # the reference is the law as an SX function, not the function the exporter prepared
    (reference, _), = spy.calls
    assert reference.is_a("SXFunction") and reference is not exports[0].function
    # 40 draws: law state in [-1, 1], body state and road in +-HALF, each entry its own
    # width; with 40 uniform draws the largest |value| falls below 0.7 of the half-width
    # with probability 0.7^40 < 1e-6 per entry (and the seed is fixed)
    assert len(spy.draws) == 40
    c, x, q = (np.array([d[k] for d in spy.draws]) for k in range(3))
    assert c.shape == (40, 2) and x.shape == (40, 14) and q.shape == (40, 4)
    for values, half in ((c, np.ones(2)), (x, np.array(HALF[:14])), (q, np.array(HALF[14:]))):
        assert np.all(np.abs(values) <= half)
        assert np.all(np.abs(values).max(axis=0) >= 0.7 * half)
        assert np.all(values.min(axis=0) < 0) and np.all(values.max(axis=0) > 0)


def test_law_row_draws_come_from_the_settings_seed(monkeypatch) -> None:
    spy = _VerifySpy(monkeypatch)
    for seed in (3, 3, 4):
        assert checks.default_codegen_check(_law(), CheckSettings(codegen_samples=5,
                                                                  seed=seed)).passed
    first, again, other = (np.concatenate([np.concatenate(d) for d in spy.draws[k:k + 5]])
                           for k in (0, 5, 10))
    assert np.array_equal(first, again)  # the same seed: the same inputs
    assert not np.any(first == other)  # another seed: other inputs


def test_law_row_expands_an_mx_law_for_its_reference(monkeypatch) -> None:
    spy = _VerifySpy(monkeypatch)
    law = _law(symbol=ca.MX)
    row = checks.default_codegen_check(law, CheckSettings(codegen_samples=5))
    assert row.passed and row.figure <= 1e-12, row
    (reference, _), = spy.calls
    assert reference.is_a("SXFunction") and not law.is_a("SXFunction")
    # the same law: the expansion performs the MX graph's operations (1e-14 leaves room for
    # a sum taken in another order)
    point = [np.linspace(-0.5, 0.5, 2), np.linspace(-0.05, 0.05, 14), np.full(4, 0.01)]
    for got, want in zip(reference(*point), law(*point), strict=True):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-14, atol=0)


def test_law_row_fails_for_a_mismatched_output_with_the_implied_figure(monkeypatch) -> None:
    """The exporter is handed a law whose force is 1 + 1e-9 times the right one: every force
    element is off by 1e-9 relative (1000 times the tolerance), the law state not at all."""
    spy = _VerifySpy(monkeypatch)
    real = cg.export_c
    monkeypatch.setattr(cg, "export_c", lambda law, out, **kw: real(_law(1.0 + 1e-9), out, **kw))
    law = _law()
    row = checks.default_codegen_check(law, CheckSettings(codegen_samples=30))
    assert row.passed is False and row.limit == LAW_LIMIT
    # relative error 1e-9; the rounding of the scaled force moves it by < 1e-6 of itself
    assert row.figure == pytest.approx(1e-9, rel=1e-6)
    # second route: the right law in CasADi's VM on the recorded draws, max |1e-9 force|
    forces = np.array([np.asarray(law(*d)[1]).ravel() for d in spy.draws])
    abs_err, _ = _detail_figures(row.detail, 30)
    assert abs_err == pytest.approx(1e-9 * np.abs(forces).max(), rel=5e-3)  # printed %.3g


@pytest.mark.parametrize(("change", "passed"), [(0.5e-12, True), (3e-12, False)])
def test_law_row_tolerance_is_1e_12_relative(monkeypatch, change, passed) -> None:
    """verify's test is |c - r| <= atol + rtol |r| with atol = rtol max|r| of the output, so at
    the largest force a relative change passes up to 2 rtol: 0.5e-12 passes, 3e-12 fails
    (the rounding of the scaled force, 1.1e-16 relative, moves neither across).  The figure
    is the change to 1e-3 of itself: 1 + 0.5e-12 is stored to 1.1e-16, 2.2e-4 of the change,
    and the product rounds once more."""
    real = cg.export_c
    monkeypatch.setattr(cg, "export_c",
                        lambda law, out, **kw: real(_law(1.0 + change), out, **kw))
    row = checks.default_codegen_check(_law(), CheckSettings(codegen_samples=20))
    assert row.passed is passed and row.figure == pytest.approx(change, rel=1e-3), row


def test_law_row_fails_for_a_wrong_library(monkeypatch, tmp_path) -> None:
    """The build hands back the library of another law under the same symbol: with the force
    of the opposite sign the relative error is |-f - f| / |f| = 2 exactly; with one output
    fewer the comparison cannot start and the row says why."""
    real = cg.compile_shared

    def library_of(law):
        def build(export, **kwargs):
            other = cg.export_c(law, tmp_path / f"other{len(list(tmp_path.iterdir()))}",
                                settings=cg.ExportSettings(name=export.name))
            return real(other, **kwargs)
        return build

    monkeypatch.setattr(cg, "compile_shared", library_of(_law(-1.0)))
    row = checks.default_codegen_check(_law(), CheckSettings(codegen_samples=10))
    assert row.passed is False and row.figure == 2.0 and row.limit == LAW_LIMIT
    monkeypatch.setattr(cg, "compile_shared", library_of(_law(n_out=1)))
    row = checks.default_codegen_check(_law(), CheckSettings(codegen_samples=10))
    assert row == CheckResult("codegen", False, "error", LAW_LIMIT,
                              "reference has 3 inputs / 2 outputs, compiled has 3 / 1")


def test_law_row_reports_a_missing_compiler(monkeypatch) -> None:
    monkeypatch.setenv("CC", LONG_CC)
    row = checks.default_codegen_check(_law(), CheckSettings(codegen_samples=5))
    message = f"C compiler '{LONG_CC}' not found; set CC or install gcc"
    assert len(message) > 300
    assert row == CheckResult("codegen", False, "error", LAW_LIMIT, message[:300])


# --------------------------------------------------------------------------------------------
# The row of a QP-MPC
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def study() -> StudyConfig:
    return StudyConfig()


def _qp_mpc(study: StudyConfig, *, horizon: int = 3, preview: bool = False,
            solver: str = "daqp") -> QPMPCController:
    """A small QP-MPC on ideal actuators, on the Python route (the row exports its own C)."""
    settings = MPCSettings(dt=MPC_DT, horizon=horizon, max_iter=DAQP_MAX_ITER, solver=solver)
    return QPMPCController(study.params, Plant(study.params, "ideal"), preview=preview,
                           settings=settings, runtime="python")


def _sequence_spy(monkeypatch: pytest.MonkeyPatch) -> list:
    """Records the arguments and the result of every :func:`ehas.studies.mpc_sequence`."""
    real, seen = checks.mpc_sequence, []

    def spy(controller, plant, study, **kwargs):
        seq = real(controller, plant, study, **kwargs)
        seen.append((kwargs, seq))
        return seq

    monkeypatch.setattr(checks, "mpc_sequence", spy)
    return seen


def _mpc_detail(detail: str, steps: int) -> tuple[int, int, int]:
    m = re.fullmatch(rf"DAQP route in C against Python on {steps} MPC steps \(recorded and "
                     r"scaled x2\.5, (\d+) with a soft limit active\): (\d+) active-set or "
                     r"fallback mismatches, iterations max (\d+)", detail)
    assert m, detail
    return int(m.group(1)), int(m.group(2)), int(m.group(3))


@pytest.mark.parametrize(("preview", "quick"), [(False, True), (True, False)])
def test_mpc_row_passes_for_the_right_library(monkeypatch, study, preview, quick) -> None:
    seen = _sequence_spy(monkeypatch)
    ctl = _qp_mpc(study, preview=preview)
    row = checks.mpc_codegen_check(ctl, ctl.plant, study, quick)
    seconds = 0.5 if quick else 1.0
    (kwargs, seq), = seen
    assert kwargs == {"runs": (("bump", seconds), ("iso-C", seconds))}
    # one solve per 50 ms of each run; the recorded sequence and its 2.5x copy
    per_run = round(seconds / MPC_DT)
    assert seq.states.shape[0] == 2 * per_run and (seq.previews is None) is not preview
    assert row.name == "codegen" and row.passed is True and row.limit == MPC_LIMIT
    assert 0.0 <= row.figure <= cg.FIRST_MOVE_TOL_N
    soft, misses, iterations = _mpc_detail(row.detail, 4 * per_run)
    # the 2.5x copy drives the car past its soft limits (why it is there), DAQP iterates
    assert misses == 0 and soft >= 1 and iterations >= 1


def test_mpc_row_fails_for_the_library_of_another_qp(monkeypatch, study) -> None:
    """The export is that of a controller with a horizon of 4 instead of 3.  Second route: the
    two controllers' Python routes run over the recorded inputs and their 2.5x copy (each
    from a cold start); their largest first-move difference is the row's figure to within
    the C route's own tolerance (1e-6 N)."""
    seen = _sequence_spy(monkeypatch)
    ctl, other = _qp_mpc(study), _qp_mpc(study, horizon=4)
    real = cg.export_daqp
    monkeypatch.setattr(cg, "export_daqp", lambda mpc, out, **kw: real(other.mpc, out, **kw))
    row = checks.mpc_codegen_check(ctl, ctl.plant, study, True)
    assert row.passed is False and row.limit == MPC_LIMIT
    (_, seq), = seen
    worst = 0.0
    for factor in (1.0, 2.5):
        ctl.mpc.reset()
        other.mpc.reset()
        for x, q in zip(seq.states * factor, seq.roads * factor, strict=True):
            a, b = ctl.mpc.solve(x, q), other.mpc.solve(x, q)
            worst = max(worst, float(np.max(np.abs(a.u0 - b.u0))))
    assert worst > 1e3 * cg.FIRST_MOVE_TOL_N
    assert row.figure == pytest.approx(worst, abs=2 * cg.FIRST_MOVE_TOL_N)
    _, misses, _ = _mpc_detail(row.detail, 40)
    assert misses >= 1  # the other QP's active sets differ too


def test_mpc_row_reports_a_missing_compiler(monkeypatch, study) -> None:
    monkeypatch.setenv("CC", LONG_CC)
    ctl = _qp_mpc(study)
    row = checks.mpc_codegen_check(ctl, ctl.plant, study, True)
    message = f"C compiler '{LONG_CC}' not found; set CC or install gcc"
    assert row == CheckResult("codegen", False, "error", MPC_LIMIT, message[:300])


def test_mpc_row_reports_a_controller_off_the_daqp_route(study) -> None:
    ctl = _qp_mpc(study, solver="osqp")
    row = checks.mpc_codegen_check(ctl, ctl.plant, study, True)
    assert row == CheckResult("codegen", False, "error", MPC_LIMIT,
                              "MPCSettings.solver: received 'osqp'; daqp_data needs the "
                              "'daqp' route")


def test_an_upper_case_prefix_is_refused_before_any_c_is_written(study, tmp_path) -> None:
    """Found by the row's mutant that exports with the prefix in upper case: the data header's
    include guard ``EHAS_CHECK_MPC_H`` then replaced the Hessian array ``EHAS_CHECK_MPC_H``
    and gcc failed on the export (``expected identifier before '[' token``)."""
    ctl = _qp_mpc(study)
    with pytest.raises(ParameterError) as err:
        cg.export_daqp(ctl.mpc, tmp_path / "upper", prefix="EHAS_CHECK_MPC")
    assert str(err.value) == (
        "prefix = 'EHAS_CHECK_MPC' is not allowed; expected a C identifier with a lower-case "
        "letter (the macros of the export are named by its upper case, EHAS_CHECK_MPC_H, "
        "EHAS_CHECK_MPC_N, ..., and would replace its arrays of the same names)")
    assert not (tmp_path / "upper").exists()


def _report(steps: int, err: float, active: int, fallback: int, soft: int,
            iterations: tuple[int, int], passed: bool) -> DAQPVerificationReport:
    return DAQPVerificationReport(
        n_steps=steps, max_first_move_error=err, active_set_mismatches=active,
        fallback_mismatches=fallback, fallbacks=0, timing_steps=0, iterations_equal=False,
        iterations_max=iterations, soft_active_steps=soft, solve_times=(), step_times=(),
        step_cpu_times=(), passed=passed)


@pytest.mark.parametrize("passed", [(True, True), (True, False), (False, True)])
def test_mpc_row_adds_up_its_two_reports(monkeypatch, passed) -> None:
    """How the row decides and words two comparisons, on reports made up by hand: the
    largest error of either, the sums of steps, soft steps and mismatches, the largest
    iteration count of the C side, PASS only when both passed."""
    seq = MPCSequence(np.full((3, 14), 0.01), np.full((3, 4), 0.02), None)
    reports = [_report(7, 5e-7, 2, 3, 4, (5, 9), passed[0]),
               _report(11, 2e-7, 1, 4, 6, (8, 2), passed[1])]
    calls = []
    export = object()
    monkeypatch.setattr(cg, "export_daqp", lambda mpc, out, **kw: calls.append(
        ("export", mpc)) or export)
    monkeypatch.setattr(cg, "compile_daqp", lambda export: calls.append(("compile", export)))
    monkeypatch.setattr(checks, "mpc_sequence",
                        lambda *a, **kw: calls.append(("sequence", a, kw)) or seq)

    def verify(export, mpc, states, roads, **kwargs):
        calls.append(("verify", export, mpc, states, roads, kwargs))
        return reports[len(calls) - 4]

    monkeypatch.setattr(cg, "verify_daqp", verify)
    ctl = type("Ctl", (), {"mpc": "the-mpc"})()
    row = checks.mpc_codegen_check(ctl, "plant", "study", False)
    assert row == CheckResult(
        "codegen", all(passed), 5e-7, MPC_LIMIT,
        "DAQP route in C against Python on 18 MPC steps (recorded and scaled x2.5, 10 with "
        "a soft limit active): 10 active-set or fallback mismatches, iterations max 8")
    assert calls[:3] == [("export", "the-mpc"), ("compile", export),
                         ("sequence", (ctl, "plant", "study"),
                          {"runs": (("bump", 1.0), ("iso-C", 1.0))})]
    for (what, got_export, mpc, states, roads, kwargs), factor in zip(calls[3:], (1.0, 2.5),
                                                                        strict=True):
        assert (what, got_export, mpc) == ("verify", export, "the-mpc")
        np.testing.assert_array_equal(states, np.full((3, 14), 0.01 * factor))
        np.testing.assert_array_equal(roads, np.full((3, 4), 0.02 * factor))
        # no previews recorded: none handed on; a report asked for, not an exception
        assert kwargs["previews"] is None and not kwargs.get("raise_on_fail", True)
