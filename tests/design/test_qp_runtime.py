"""Tests of ehas.design.codegen.daqp_runtime: the exported C step as the QP-MPC's runtime.

The reference is the controller's own Python route (QPMPC.solve on DAQP's Python package)
on compare's stored bump states, as recorded and scaled by 2.5 (soft limits active).  Both
routes run DAQP's C code from the same data and working set, so they differ by round-off
(measured: below 1e-9 N): 1e-6 N is ``FIRST_MOVE_TOL_N`` of the export's verification.
"""

from __future__ import annotations

import dataclasses
import gc
import shutil
import tracemalloc
import warnings
from pathlib import Path

import numpy as np
import pytest

from ehas.design import codegen as cg
from ehas.design.codegen import daqp as daqp_module
from ehas.design.codegen import daqp_runtime as daqp_runtime_module
from ehas.design.fullcar.mpc import ForceLag, QPMPCController, build_qp_mpc, mpc_model
from ehas.errors import CodegenError, ParameterError
from ehas.models.plant import Plant
from ehas.solvers import qp_mpc as qp_mpc_module
from ehas.solvers.qp_mpc import QPMPC, MPCSettings, MPCWeights
from ehas.studies import StudyConfig, _force_feedback, run_one

needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None,
                               reason="needs a C compiler (gcc) for the C route")

DATA = Path(__file__).parent / "data" / "qp_mpc_bump_states.npz"
LAG = ForceLag(time_constant=0.0028, gain=0.998, fit_rms_error=0.0, force_rms=1.0)
"""The alleyne-hedrick loop's identified lag, fixed (as in test_fullcar_mpc.py)."""
SCALE = 2.5
"""States and road times 2.5: the soft stroke and tyre limits become active."""
BUDGET = 1.0
"""Time budget of the compared controllers [s]: a preempted solve on a loaded host must
not fall back on one route only (the shipped 2.5 ms is tested in test_fullcar_mpc.py)."""
TOL_N = cg.FIRST_MOVE_TOL_N


@pytest.fixture(scope="module")
def stored() -> tuple[np.ndarray, np.ndarray]:
    d = np.load(DATA)
    return d["states"], d["road"]


def _rate_preview_mpc() -> QPMPC:
    """The shipped model with preview, a rate limit of 400 N per step and an iteration cap
    of 3: preview, u_prev and fallbacks (the shifted plan and the LQR move) in one QP."""
    m = mpc_model(StudyConfig().params, force_lag=LAG)
    cons = dataclasses.replace(m.constraints, du_max=400.0)
    return QPMPC(m.A, m.B, m.E, m.C_z, m.D_zu, m.D_zq,
                 MPCWeights(Q_z=np.diag(m.q_z), R=1e-12 * np.eye(4)), cons,
                 MPCSettings(preview=True, max_iter=3, time_budget=BUDGET))


@pytest.fixture(scope="session")
def pairs() -> dict[str, tuple[QPMPC, QPMPC]]:
    """(Python route, C route) of two QPs; each C route is compiled once per session."""
    out = {}
    for key, make in (("shipped", lambda: build_qp_mpc(
            StudyConfig().params, force_lag=LAG,
            settings=MPCSettings(max_iter=200, time_budget=BUDGET))),
                      ("rate-preview", _rate_preview_mpc),
                      ("blocked", lambda: build_qp_mpc(
                          StudyConfig().params, force_lag=LAG, settings=MPCSettings(
                              input_blocks=(1, 1, 2, 4, 12), constraint_stride=2,
                              max_iter=200, time_budget=BUDGET)))):
        py, c = make(), make()
        if shutil.which("gcc") is not None:
            assert cg.attach_runtime(c, "c") == "c"
        out[key] = (py, c)
    return out


def _run_both(py: QPMPC, c: QPMPC, X: np.ndarray, Q: np.ndarray, *,
              fail: frozenset[int] = frozenset(), u_prev_every: int = 0) -> dict:
    """Both routes from a cold start on the same steps; the largest differences."""
    py.reset()
    c.reset()
    N = py.N
    worst = {"u0": 0.0, "u_plan": 0.0, "x_plan": 0.0, "slack_max": 0.0}
    u_prev = None
    for k in range(X.shape[0]):
        preview = None
        if py.settings.preview:  # the road ahead: the stored rows, the last one held
            rows = np.arange(k, k + N + 1).clip(max=X.shape[0] - 1)
            preview = Q[rows]
        if u_prev_every and k % u_prev_every == 0:
            u_prev = np.full(4, 300.0 * np.sin(k))
        else:
            u_prev = None
        kw = dict(q_preview=preview, u_prev=u_prev,
                  fail_status="injected" if k in fail else None)
        a, b = py.solve(X[k], Q[k], **kw), c.solve(X[k], Q[k], **kw)
        assert (a.status, a.used_fallback, a.iterations) == (b.status, b.used_fallback,
                                                             b.iterations), k
        worst["u0"] = max(worst["u0"], float(np.max(np.abs(a.u0 - b.u0))))
        worst["u_plan"] = max(worst["u_plan"], float(np.max(np.abs(a.u_plan - b.u_plan))))
        # the plan's states: 1e-6 of their scale (m, m/s, N for the force states)
        scale = np.maximum(np.max(np.abs(a.x_plan), axis=0), 1e-3)
        worst["x_plan"] = max(worst["x_plan"], float(np.max(np.abs(a.x_plan - b.x_plan)
                                                            / scale)))
        worst["slack_max"] = max(worst["slack_max"], abs(a.slack_max - b.slack_max))
    assert py.fallback_count == c.fallback_count
    assert py.fallback_reasons == c.fallback_reasons
    assert py.iterations_max == c.iterations_max
    return {**worst, "fallbacks": py.fallback_count, "reasons": dict(py.fallback_reasons)}


@needs_gcc
def test_c_route_equals_the_python_route_on_stored_states(pairs, stored):
    """The shipped QP: first move and plan to 1e-6 N, the plan's states to 1e-6 of their
    scale, statuses, iterations and fallbacks equal; two injected failures (the qp-fail
    fault) take the counted fallback on both routes alike."""
    py, c = pairs["shipped"]
    assert (py.runtime, c.runtime) == ("python", "c")
    X, Q = stored
    for scale in (1.0, SCALE):
        worst = _run_both(py, c, X * scale, Q * scale, fail=frozenset({30, 31, 90}))
        assert worst["u0"] <= TOL_N and worst["u_plan"] <= TOL_N
        assert worst["x_plan"] <= 1e-6 and worst["slack_max"] <= 1e-9
        assert worst["reasons"] == {"injected": 3}
    # the scaled run has the soft limits active (the diagnostics saw violations)
    c.reset()
    assert max(c.solve(x, q).slack_max for x, q in zip(X * SCALE, Q * SCALE,
                                                       strict=True)) > 1e-3


@needs_gcc
def test_c_route_takes_the_same_fallbacks_preview_and_rate_limit(pairs, stored):
    """Preview, a rate limit with u_prev given on every 7th step, an iteration cap of 3:
    shifted plans, LQR moves and the rate clip of the fallback's first move, on both
    routes alike (to 1e-6 N)."""
    py, c = pairs["rate-preview"]
    X, Q = stored
    worst = _run_both(py, c, X * SCALE, Q * SCALE, fail=frozenset({5}), u_prev_every=7)
    assert worst["u0"] <= TOL_N and worst["u_plan"] <= TOL_N and worst["x_plan"] <= 1e-6
    assert worst["reasons"].get("iteration limit reached", 0) >= 5
    assert worst["reasons"]["injected"] == 1
    # a reset is the cold start on both: the same first step again
    py.reset()
    c.reset()
    a = py.solve(X[60] * SCALE, Q[60] * SCALE, q_preview=np.tile(Q[60] * SCALE, (21, 1)))
    b = c.solve(X[60] * SCALE, Q[60] * SCALE, q_preview=np.tile(Q[60] * SCALE, (21, 1)))
    assert np.max(np.abs(a.u0 - b.u0)) <= TOL_N and (py.fallback_count, c.fallback_count) \
        == (int(a.used_fallback),) * 2


@needs_gcc
def test_qp_of_the_last_step_is_the_same_on_both_routes(pairs, stored):
    """qp_matrices() without arguments is the QP of the last step: after a step with
    u_prev given (the first move's rate rows bounded) it equals the QP built explicitly
    from that step's inputs, on the C route as on the Python route; after a step without
    u_prev, following a reset, the rate rows of the first move are free (±inf)."""
    py, c = pairs["rate-preview"]
    X, Q = stored
    x, q = X[60] * SCALE, Q[60] * SCALE
    kw = dict(q_preview=np.tile(q, (py.N + 1, 1)), u_prev=np.full(4, 100.0))
    n_inf = {}
    for free in (False, True):
        up = None if free else kw["u_prev"]
        py.reset()
        c.reset()
        ref = py.qp_matrices(x, q, q_preview=kw["q_preview"], u_prev=up)  # before the step
        for m in (py, c):
            m.solve(x, q, q_preview=kw["q_preview"], u_prev=up)
        n_inf[free] = int(np.sum(np.isinf(ref.l)))
        for m in (py, c):
            got = m.qp_matrices()
            for name in ("q", "l", "u"):
                np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), name)
            assert (got.A != ref.A).nnz == 0 and (got.P != ref.P).nnz == 0
    assert n_inf[True] == n_inf[False] + 4  # the first move's 4 rate rows, free without u_prev


@needs_gcc
def test_bad_step_inputs_are_refused_before_the_c(pairs):
    """A NaN or an inf never reaches the C: the same typed errors as on the Python route."""
    _, c = pairs["shipped"]
    x = np.zeros(18)
    x[3] = np.nan
    with pytest.raises(ParameterError, match="x0: received .* must be finite"):
        c.solve(x, np.zeros(4))
    with pytest.raises(ParameterError, match="q0: received .* must be finite"):
        c.solve(np.zeros(18), np.array([0.0, np.inf, 0.0, 0.0]))
    with pytest.raises(ParameterError, match="x0: received length 17, expected 18"):
        c.solve(np.zeros(17), np.zeros(4))


@needs_gcc
def test_c_route_follows_move_blocking(pairs, stored):
    """Move blocking (5 blocks over N = 20, soft limits every 2nd step): step k of the C's
    plan holds its block's input, as the Python route's U = M V (to 1e-6 N)."""
    py, c = pairs["blocked"]
    X, Q = stored
    worst = _run_both(py, c, X * SCALE, Q * SCALE)
    assert worst["u0"] <= TOL_N and worst["u_plan"] <= TOL_N and worst["x_plan"] <= 1e-6
    c.reset()
    plan = c.solve(X[60] * SCALE, Q[60] * SCALE).u_plan
    np.testing.assert_array_equal(plan[8:], np.repeat(plan[8:9], 12, axis=0))


@needs_gcc
def test_verification_still_runs_the_python_route_when_c_is_attached(pairs, stored,
                                                                       tmp_path):
    """verify_daqp detaches the C runtime for its reference (else it would compare C with
    C): one Hessian entry changed by 0.1 % must still fail, and the runtime stays C."""
    _, c = pairs["shipped"]
    bad = cg.export_daqp(c, tmp_path / "bad", prefix="ehas_rt_bad")
    path = bad.out_dir / "ehas_rt_bad_data.c"
    head, rest = path.read_text().split("ehas_rt_bad_H[6400] = {\n  ", 1)
    first, tail = rest.split(",", 1)
    path.write_text(f"{head}ehas_rt_bad_H[6400] = {{\n  {float(first) * 1.001!r},{tail}")
    cg.compile_daqp(bad, optimisation="-O0")
    X, Q = stored
    report = cg.verify_daqp(bad, c, X[:40] * SCALE, Q[:40] * SCALE, raise_on_fail=False)
    assert not report.passed and report.max_first_move_error > TOL_N
    assert c.runtime == "c"


def test_auto_falls_back_to_python_with_a_warning_without_a_compiler(monkeypatch):
    """No compiler (``CC`` names none): "auto" warns once and runs Python; "c" raises."""
    monkeypatch.setenv("CC", "ehas-no-such-compiler")
    mpc = build_qp_mpc(StudyConfig().params, force_lag=LAG, settings=MPCSettings(horizon=3))
    with pytest.warns(RuntimeWarning, match="not available.*ehas-no-such-compiler.*Python"):
        assert cg.attach_runtime(mpc, "auto") == "python"
    assert mpc.runtime == "python" and mpc.step_backend is None
    assert mpc.solve(np.zeros(18), np.zeros(4)).status == "solved"
    with pytest.raises(CodegenError, match="not found"):
        cg.attach_runtime(mpc, "c")


def test_runtime_values_are_checked_and_python_is_forced_by_the_environment(monkeypatch):
    mpc = build_qp_mpc(StudyConfig().params, force_lag=LAG, settings=MPCSettings(horizon=3))
    with pytest.raises(ParameterError, match=r"runtime: received 'fast', allowed "
                                             r"\('auto', 'c', 'python'\)"):
        cg.attach_runtime(mpc, "fast")
    monkeypatch.setenv(cg.RUNTIME_ENV, "gpu")
    with pytest.raises(ParameterError, match="runtime .from EHAS_QP_RUNTIME.: received 'gpu'"):
        cg.attach_runtime(mpc, None)
    monkeypatch.setenv(cg.RUNTIME_ENV, "python")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # forcing Python is silent
        assert cg.attach_runtime(mpc, None) == "python"
    # the OSQP route has no C step: "c" is refused, "auto" stays in Python
    osqp = build_qp_mpc(StudyConfig().params, force_lag=LAG,
                        settings=MPCSettings(solver="osqp", horizon=3))
    with pytest.raises(ParameterError, match="runtime: received 'c' for solver='osqp'"):
        cg.attach_runtime(osqp, "c")
    assert cg.attach_runtime(osqp, "auto") == "python"
    with pytest.raises(ParameterError, match="attach_step"):
        osqp.attach_step(cg.CompiledStep(None))  # type: ignore[arg-type]


@needs_gcc
def test_closed_loop_bump_is_the_same_on_both_routes():
    """compare's qp-mpc through EH, 0.8 s of the bump (front and rear wheels over it): every
    metric of the C route equals the Python route's to 1e-6 relative (round-off of a
    first move within 1e-9 N), both with 0 fallbacks."""
    config = StudyConfig()
    plant = Plant(config.params, "eh")
    fb = _force_feedback(config, plant)
    runs = {}
    for runtime in ("python", "c"):
        ctrl = QPMPCController(config.params, plant, feedback=fb, force_lag=LAG,
                               runtime=runtime)
        assert ctrl.runtime == runtime
        runs[runtime] = run_one("qp-mpc", "bump", config, duration=0.8, outer=ctrl)
        assert runs[runtime].result.meta["qp_runtime"] == runtime
        assert runs[runtime].result.meta["qp_fallbacks"] == 0
    a, b = runs["python"].metrics, runs["c"].metrics
    keys = [k for k, v in a.items() if isinstance(v, float) and "time" not in k]
    assert "peak_pitch_acc" in keys and "max_actuator_force" in keys
    for k in keys:
        assert b[k] == pytest.approx(a[k], rel=1e-6, abs=1e-12), k


STEPS_KEPT = 100
"""Steps whose solutions the allocation test keeps (as the benchmark and a logger do)."""
TRACKED_PER_STEP = 1
"""GC-tracked objects a kept step leaves: its MPCSolution, nothing else.  NumPy arrays are
not tracked by the garbage collector; a closure (its function, cells and tuple) or a
tuple of the diagnostics' inputs would be.  CPython collects its youngest generation after
700 net new tracked objects, so one a step is a collection every 700 steps (0.14 % of them,
outside the p99); the closure of ehas 0.1's step left 9, a collection every ~80 steps
(1.3 %, measured ~40 µs each: inside the p99)."""
BLOCKS_PER_STEP = 19
"""Memory blocks (tracemalloc, in the step's three modules) a kept step leaves, the bound:
the solution (1) and the six arrays it keeps, u0, the plan and θ, and the views of θ and
of the plan that its lazy diagnostics read, x0, the road and the flat plan, at most three
blocks each (NumPy's object, data and shape blocks; a view has no data block): 19.
Measured 16–17; the step before the lean path left 29."""


@needs_gcc
def test_c_route_step_leaves_only_its_solution_behind(pairs, stored):
    """Steady state (warm start, after 20 steps), 100 kept solutions: at most one GC-tracked
    object and 19 memory blocks per step (the bounds' reasons above); the diagnostics are
    still those of the step (the lazy inputs are the step's own, not a later step's)."""
    py, c = pairs["shipped"]
    X, Q = stored
    c.reset()
    for k in range(20):
        c.solve(X[k], Q[k])
    steps = list(zip(X[20:20 + STEPS_KEPT], Q[20:20 + STEPS_KEPT], strict=True))
    gc.collect()
    enabled = gc.isenabled()
    gc.disable()  # no collection inside the count (it could untrack or free objects)
    try:
        n0 = len(gc.get_objects())
        kept = [c.solve(x, q) for x, q in steps]
        n1 = len(gc.get_objects())
    finally:
        if enabled:
            gc.enable()
    assert (n1 - n0 - 1) / STEPS_KEPT <= TRACKED_PER_STEP  # 1: the list `kept`
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot()
        more = [c.solve(x, q) for x, q in steps]
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    own = [tracemalloc.Filter(True, str(Path(m.__file__).resolve()))
           for m in (qp_mpc_module, daqp_module, daqp_runtime_module)]
    blocks = sum(s.count_diff for s in after.filter_traces(own).compare_to(
        before.filter_traces(own), "filename"))
    assert blocks / STEPS_KEPT <= BLOCKS_PER_STEP
    # the kept solutions' diagnostics are their own steps': the Python route, step by step
    py.reset()
    c.reset()
    for k in range(20):
        py.solve(X[k], Q[k])
        c.solve(X[k], Q[k])
    ref = [py.solve(x, q) for x, q in steps[:10]]
    got = [c.solve(x, q) for x, q in steps[:10]]
    for a, b in zip(ref, got, strict=True):
        np.testing.assert_allclose(b.x_plan, a.x_plan, rtol=1e-9, atol=1e-9)
    assert len(kept) == len(more) == STEPS_KEPT
