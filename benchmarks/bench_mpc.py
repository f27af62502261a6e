"""Per-step time of the full-car QP-MPC: the shipped DAQP route against its anchors.

Prints JSON only (on stdout); progress goes to stderr.  Full car, N = 20, 5 ms step.

State sequence (compare's closed loop): ``ehas.studies.run_one("qp-mpc", ...)`` through the
EH actuators on the bump test and on the ISO-C road (``--iso-duration`` of it); every MPC
step's 14 body states, 4 cylinder forces and 4 road heights are recorded.  Every route then
solves that same sequence, side by side in one run, each warm-starting from its own
previous solution:

- ``shipped``: :class:`~ehas.solvers.qp_mpc.QPMPC` as ``qp-mpc`` builds it (the
  actuator-aware model, DAQP on the reduced dense QP, iteration cap and time budget) on
  its default runtime route (``shipped.runtime``: ``"c"``, the exported C step through
  ``ctypes``, when a compiler is found), timed around ``QPMPC.solve``, the call the
  controller makes in the simulation (input checks, the C step, the counts);
- ``anchors.python_daqp``: the same QP on the Python route (DAQP's Python package,
  ``runtime="python"``), the shipped route before the C runtime;
- ``anchors.osqp_today``: the route of ehas 0.1 (ideal-force model, per-step slacks,
  condensed, OSQP eps 1e-3, no time budget) on the body states of the same sequence;
- ``anchors.cvxpy``: the cvxpy twin of the shipped QP (:class:`~ehas.solvers.cvx.CvxMPC`,
  Clarabel);
- ``anchors.do_mpc``: do-mpc (IPOPT) on the same linear model, weights and bounds (soft
  limits as do-mpc soft constraints; optional extra ``bench``; skipped when absent);
- ``candidates``: other solvers on the shipped QP's explicit-slack form
  (:meth:`QPMPC.qp_matrices`, scaled as DAQP sees it) on a window of ``--window`` steps
  around the bump: OSQP, PIQP (dense), ProxSuite (dense), and CasADi's qpOASES (bounds as
  variable bounds, and as rows; and ehas 0.1's QP, where it failed), DAQP and HPIPM
  plugins; and OSQP on the shipped model with ehas 0.1's per-step-slack QP;
- ``exactness``: the first move of every route against a tight Clarabel solve of the
  twin on the window;
- ``one_khz``: the shipped route at 1 ms with the same 100 ms horizon (N = 100), on the
  default runtime route (``one_khz.runtime``) and on Python (``one_khz.python``);
- ``anchors.c_daqp``: the shipped route exported to C (:func:`~ehas.design.codegen.export_daqp`,
  compiled at -O3), verified against the Python route on the whole sequence
  (:func:`~ehas.design.codegen.verify_daqp`), then timed on it: each step measured inside
  the C (``c_step_*``: θ maps, update, solve, fallback) and around the ``ctypes`` call
  (``median_s``, ...), beside the Python route's wall and CPU times of the same run.
  ``--only-c`` runs the shipped route and this anchor alone;
- ``python_overhead``: the shipped step's sections per step (:func:`python_overhead`: the
  input checks and θ, the C call, the rest), in a second pass over the same states;
  ``shipped.gc_in_timed_pass``: the garbage collections inside the timed pass, by
  generation (the collector is on, as in a simulation).

Wall times (``perf_counter``) include preemption by other processes on this shared
machine; ``cpu_*`` figures (``thread_time``) do not.  The load average is recorded.
Usage::

    python benchmarks/bench_mpc.py [--iso-duration 5] [--window 200] [--no-do-mpc] [--only-c]
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import importlib.metadata
import importlib.util
import json
import os
import sys
import tempfile
import time
import warnings
from collections.abc import Iterator
from pathlib import Path

import casadi as ca
import numpy as np
from bench_mpc_qp import stats, stdout_to_stderr, versions

from ehas.design import codegen as cg
from ehas.design.codegen import attach_runtime
from ehas.design.fullcar.baselines import RideWeights
from ehas.design.fullcar.mpc import QPMPCController, build_qp_mpc
from ehas.models.plant import Plant
from ehas.models.vehicle import N_BODY_STATES
from ehas.solvers.cvx import CvxMPC
from ehas.solvers.qp_mpc import QPMPC, MPCSettings
from ehas.studies import StudyConfig, _force_feedback, run_one

__all__ = ["closed_loop_sequence", "qp_mpc_sequence", "twin", "time_route", "c_daqp_anchor",
           "gc_pauses", "python_overhead", "measure", "main"]

Sequence = list[tuple[np.ndarray, np.ndarray]]
TIGHT_CLARABEL = dict(tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)


def _log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def closed_loop_sequence(config: StudyConfig, dt: float, bump_duration: float,
                         iso_duration: float) -> list[tuple[np.ndarray, np.ndarray, None]]:
    """Step data ``(x0 (14), q0 (4), None)`` every ``dt`` seconds of two ``lqr@ideal`` runs
    (the bump, then ISO-C): the body-state sequence of ehas 0.1's benchmark, kept for
    ``bench_codegen.py``."""
    period = int(round(dt / config.control_dt))
    seq = []
    for scenario, duration in (("bump", bump_duration), ("iso-C", iso_duration)):
        res = run_one("lqr@ideal", scenario, config, duration=duration).result
        for k in range(0, res.time.size, period):
            seq.append((res.states[k, :N_BODY_STATES].copy(), res.road[k].copy(), None))
    return seq


def qp_mpc_sequence(config: StudyConfig, iso_duration: float) -> tuple[Sequence, int]:
    """``(x (18: body states, cylinder forces), q (4))`` at every MPC step of ``qp-mpc``
    through EH on the bump and ISO-C; also the index of the first ISO-C step."""
    seq: Sequence = []
    n_bump = 0
    for scenario, duration in (("bump", None), ("iso-C", iso_duration)):
        res = run_one("qp-mpc", scenario, config, duration=duration).result
        for k in range(0, res.time.size, 5):
            x = np.concatenate([res.states[k, :N_BODY_STATES], res.signals["forces"][k]])
            seq.append((x, res.road[k].copy()))
        if scenario == "bump":
            n_bump = len(seq)
    return seq, n_bump


def twin(mpc: QPMPC, options: dict | None = None) -> CvxMPC:
    """The cvxpy twin of ``mpc`` from its own model matrices (continuous A, B, E)."""
    return CvxMPC(mpc.A, mpc.B, mpc.E, mpc.C_z, mpc.D_zu, mpc.D_zq,
                  mpc.weights, mpc.constraints, mpc.settings, solver_options=options)


def time_route(solve, seq: Sequence) -> tuple[list[float], list[float], np.ndarray, list]:
    """Wall and CPU time of ``solve(x, q)`` on every step; the first moves; the results."""
    wall, cpu, u0, out = [], [], [], []
    for x, q in seq:
        c0, t0 = time.thread_time(), time.perf_counter()
        r = solve(x, q)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
        u0.append(r.u0)
        out.append(r)
    return wall, cpu, np.array(u0), out


def _stats(wall: list[float], cpu: list[float] | None = None) -> dict:
    a = np.asarray(wall)
    d = {**stats(wall), "max_s": float(a.max()), "steps": int(a.size)}
    if cpu is not None:
        c = np.asarray(cpu)
        d.update(cpu_median_s=float(np.median(c)), cpu_p99_s=float(np.percentile(c, 99)),
                 cpu_max_s=float(c.max()))
    return d


def c_daqp_anchor(mpc: QPMPC, seq: Sequence, repeats: int = 3) -> dict:
    """The shipped route in C on ``seq``: verified against ``mpc``'s Python route, then timed.

    ``repeats`` passes over the sequence, each from a cold start (the first pass is the
    verification's); per step the C's own measure of the whole step and the wall time of
    the ``ctypes`` call.
    """
    with tempfile.TemporaryDirectory(prefix="ehas-bench-daqp-") as tmp:
        t0 = time.perf_counter()
        export = cg.export_daqp(mpc, Path(tmp) / "c", prefix="ehas_bench_mpc")
        t1 = time.perf_counter()
        cg.compile_daqp(export)
        t2 = time.perf_counter()
        X = np.array([x for x, _ in seq])
        Q = np.array([q for _, q in seq])
        report = cg.verify_daqp(export, mpc, X, Q, raise_on_fail=False)
        compiled = cg.load_daqp(export)
        c_step, c_cpu, call, iters, fallbacks = [], [], [], [], 0
        for _ in range(repeats):
            compiled.reset()
            for x, q in seq:
                c0 = time.perf_counter()
                r = compiled.step(x, q)
                call.append(time.perf_counter() - c0)
                c_step.append(r.step_time)
                c_cpu.append(r.step_cpu_time)
                iters.append(r.iterations)
            fallbacks += compiled.fallback_count
    c, cc = np.asarray(c_step), np.asarray(c_cpu)
    return {**_stats(call), "c_step_median_s": float(np.median(c)),
            "c_step_p99_s": float(np.percentile(c, 99)), "c_step_max_s": float(c.max()),
            "c_step_cpu_median_s": float(np.median(cc)),
            "c_step_cpu_p99_s": float(np.percentile(cc, 99)),
            "c_step_cpu_max_s": float(cc.max()),
            "passes": repeats, "fallbacks": int(fallbacks),
            "iterations_max": int(max(iters)),
            "export_s": t1 - t0, "compile_s": t2 - t1,
            "verify": {"passed": report.passed, "steps": report.n_steps,
                       "max_first_move_error_N": report.max_first_move_error,
                       "first_move_tol_N": report.tol,
                       "active_set_mismatches": report.active_set_mismatches,
                       "fallback_mismatches": report.fallback_mismatches,
                       "timing_steps": report.timing_steps,
                       "iterations_equal": report.iterations_equal,
                       "iterations_max_c_python": list(report.iterations_max),
                       "soft_active_steps": report.soft_active_steps},
            "flags": ["-O3", *cg.WARNING_FLAGS, *cg.DAQP_FLAGS],
            "note": "median_s/p99_s/max_s: wall time around the ctypes call (includes "
                    "its ~µs overhead); c_step_*: wall time measured inside the C, "
                    "c_step_cpu_*: its CPU time (no preemption)"}


@contextlib.contextmanager
def gc_pauses() -> Iterator[list[tuple[int, float]]]:
    """(generation, pause [s]) of every garbage collection inside the block
    (``gc.callbacks``; the collector stays on)."""
    pauses: list[tuple[int, float]] = []
    start = [0.0]

    def note(phase: str, info: dict) -> None:
        if phase == "start":
            start[0] = time.perf_counter()
        else:
            pauses.append((int(info["generation"]), time.perf_counter() - start[0]))
    gc.callbacks.append(note)
    try:
        yield pauses
    finally:
        gc.callbacks.remove(note)


def _pause_stats(pauses: list[tuple[int, float]], steps: int) -> dict:
    out: dict = {"steps": steps}
    for g in sorted({g for g, _ in pauses}):
        p = [t for gg, t in pauses if gg == g]
        out[f"gen{g}"] = {"collections": len(p), "median_s": float(np.median(p)),
                          "max_s": float(max(p))}
    return out


def python_overhead(mpc: QPMPC, seq: Sequence) -> dict:
    """Where the shipped step's time goes, per step (wall, ``perf_counter``): the input
    checks and θ (``QPMPC._parse``), the C call (``CompiledDAQP.run``: the inputs copied
    into the bound buffers, ``ctypes`` and the C step), and the rest (the plan read and
    copied, ``BackendStep``, the counts, ``MPCSolution``).  The two sections are timed by
    wrappers set on the instances for this pass (about 0.2 µs each, in the whole step's
    figure too); a cold start, the same states as ``shipped``, every solution kept."""
    backend = mpc.step_backend
    if backend is None or not hasattr(backend, "compiled"):
        return {"skipped": f"runtime {mpc.runtime!r} has no C call to time"}
    compiled = backend.compiled
    parse_t: list[float] = []
    run_t: list[float] = []
    parse, run = mpc._parse, compiled.run

    def timed_parse(*a: object) -> object:
        t0 = time.perf_counter()
        r = parse(*a)
        parse_t.append(time.perf_counter() - t0)
        return r

    def timed_run(*a: object, **kw: object) -> int:
        t0 = time.perf_counter()
        r = run(*a, **kw)
        run_t.append(time.perf_counter() - t0)
        return r
    mpc._parse, compiled.run = timed_parse, timed_run
    try:
        mpc.reset()
        with gc_pauses() as pauses:
            wall, _, _, kept = time_route(lambda x, q: mpc.solve(x, q), seq)
    finally:
        del mpc._parse, compiled.run  # the class's methods again
    w, pa, ru = np.asarray(wall), np.asarray(parse_t), np.asarray(run_t)
    rest = w - pa - ru

    def q(a: np.ndarray) -> dict:
        return {"median_s": float(np.median(a)), "p99_s": float(np.percentile(a, 99))}
    return {"whole_step": q(w), "checks_and_theta": q(pa), "c_call": q(ru),
            "rest": q(rest), "gc_in_pass": _pause_stats(pauses, len(kept)),
            "note": "wall per step; c_call holds the C step (anchors.c_daqp times it "
                    "alone); rest = whole_step - checks_and_theta - c_call"}


# ----------------------------------------------------------------------------- candidates
def _scaled(mpc: QPMPC, x: np.ndarray, q: np.ndarray) -> tuple:
    """The shipped QP's explicit-slack form, inputs scaled by u_max (as DAQP sees them),
    slacks unscaled (dimensionless): (P dense, g, A dense, l, u, n_inputs)."""
    d = mpc.qp_matrices(x, q)
    nU = mpc.N * mpc.nu
    sc = np.ones(mpc.n_variables)
    sc[:nU] = np.tile(mpc.u_max, mpc.N)
    P = sc[:, None] * d.P.toarray() * sc[None, :]
    A = d.A.toarray() * sc[None, :]
    lo = np.maximum(d.l, -1e20)
    up = np.minimum(d.u, 1e20)
    return P, sc * d.q, A, lo, up, nU, sc


def _window_solver(kind: str, mpc: QPMPC, seq: Sequence) -> dict:
    """One candidate on ``seq``: solver-call times, first moves, statuses."""
    P, _, A, _, _, _, _ = _scaled(mpc, *seq[0])
    n = P.shape[0]
    times, u0, fails, status0 = [], [], 0, None
    if kind == "piqp":
        import piqp
        s = piqp.DenseSolver()
        s.settings.verbose = False
    elif kind == "proxsuite":
        import proxsuite
        s = proxsuite.proxqp.dense.QP(n, 0, A.shape[0])
        s.settings.eps_abs = 1e-8
        s.settings.verbose = False
        s.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
    first = True
    w_prev = np.zeros(n)
    for x, q in seq:
        _, g, _, lo, up, _, _ = _scaled(mpc, x, q)
        t0 = time.perf_counter()
        if kind == "piqp":
            # rows as two-sided inequalities h_l <= G w <= h_u; the leading identity rows are
            # the variable bounds
            if first:
                s.setup(P, g, None, None, A, lo, up)
            else:
                s.update(c=g, h_l=lo, h_u=up)
            status = s.solve()
            w, ok, st = np.asarray(s.result.x), status == piqp.PIQP_SOLVED, str(status)
        else:
            if first:
                s.init(P, g, None, None, A, lo, up)
            else:
                s.update(g=g, l=lo, u=up)
            s.solve()
            w = np.asarray(s.results.x)
            st = str(s.results.info.status)
            ok = "SOLVED" in st
        times.append(time.perf_counter() - t0)
        first = False
        if not ok:
            fails += 1
            status0 = status0 or st
        w_prev = w if ok else w_prev
        u0.append(w_prev[: mpc.nu] * mpc.u_max)
    return {"times": times, "u0": np.array(u0), "failures": fails, "first_failure": status0}


def _casadi_solver(plugin: str, mpc: QPMPC, seq: Sequence, bounds_as_variables: bool,
                   old: QPMPC | None = None) -> dict:
    """``casadi.conic(plugin)``; with ``bounds_as_variables`` the input and slack bounds are
    lbx/ubx (the QP's leading identity rows removed), else every bound is a row.  ``old``:
    solve ehas 0.1's per-step-slack QP instead (scaled as inside it)."""
    m = old if old is not None else mpc
    if old is not None:
        nS = m.n_variables - m.N * m.nu
        sc = np.concatenate([np.tile(m.u_max, m.N), np.full(nS, 1.0 / m.weights.slack_l1)])

        def data(x, q):
            d = m.qp_matrices(x[:N_BODY_STATES], q)
            return (sc[:, None] * d.P.toarray() * sc[None, :], sc * d.q,
                    d.A.toarray() * sc[None, :], d.l, d.u)
    else:
        def data(x, q):
            return _scaled(m, x, q)[:5]
        sc = None
    P, _, A, _, _ = data(*seq[0])
    n = P.shape[0]
    # leading rows of A that are single-variable bounds
    single = [i for i in range(A.shape[0]) if np.count_nonzero(A[i]) == 1 and
              A[i, np.flatnonzero(A[i])[0]] == 1.0]
    use_lbx = bounds_as_variables and plugin != "hpipm"
    rows = np.setdiff1d(np.arange(A.shape[0]), single) if use_lbx else np.arange(A.shape[0])
    var_of = {i: int(np.flatnonzero(A[i])[0]) for i in single}
    H = ca.DM(P)
    Ar = ca.DM(A[rows])
    opts: dict = {"error_on_fail": False}
    if plugin == "qpoases":
        opts.update(printLevel="none", nWSR=100000)
    if plugin == "hpipm":
        return {"skipped": "casadi's hpipm plugin needs the OCP stage structure (N, nx, nu, "
                "ng per stage); the condensed QP has none"}
    try:
        solver = ca.conic("S", plugin, {"h": H.sparsity(), "a": Ar.sparsity()}, opts)
    except RuntimeError as exc:
        return {"skipped": f"{exc}"[:300]}
    times, u0, fails, status0 = [], [], 0, None
    w_prev = np.zeros(n)
    for x, q in seq:
        _, g, _, lo, up = data(x, q)
        lbx, ubx = np.full(n, -np.inf), np.full(n, np.inf)
        if use_lbx:
            for i in single:
                lbx[var_of[i]] = max(lbx[var_of[i]], lo[i])
                ubx[var_of[i]] = min(ubx[var_of[i]], up[i])
        t0 = time.perf_counter()
        r = solver(h=H, g=g, a=Ar, lba=lo[rows], uba=up[rows], lbx=lbx, ubx=ubx, x0=w_prev)
        times.append(time.perf_counter() - t0)
        st = solver.stats()
        if not st.get("success", False):
            fails += 1
            status0 = status0 or str(st.get("return_status"))
        w = np.asarray(r["x"]).ravel()
        w_prev = w if np.all(np.isfinite(w)) else np.zeros(n)
        u0.append(w[: m.nu] * (m.u_max if sc is None else sc[: m.nu]))
    return {"times": times, "u0": np.array(u0), "failures": fails, "first_failure": status0}


# ----------------------------------------------------------------------------- do-mpc
def _do_mpc(mpc: QPMPC, seq: Sequence) -> dict:
    """do-mpc (IPOPT) on the same linear model, weights and input bounds, soft limits as
    do-mpc soft constraints (linear penalty ρ₁ on a slack per limit and step)."""
    import do_mpc

    model = do_mpc.model.Model("discrete")
    nx, nu, nq = mpc.nx, mpc.nu, mpc.nq
    x = model.set_variable("_x", "x", (nx, 1))
    u = model.set_variable("_u", "u", (nu, 1))
    q = model.set_variable("_tvp", "q", (nq, 1))
    model.set_rhs("x", ca.DM(mpc.Ad) @ x + ca.DM(mpc.Bd) @ u + ca.DM(mpc.Ed) @ q)
    z = ca.DM(mpc.C_z) @ x + ca.DM(mpc.D_zu) @ u + ca.DM(mpc.D_zq) @ q
    model.set_expression("stage", ca.mtimes([z.T, ca.DM(mpc.weights.Q_z), z])
                         + ca.mtimes([u.T, ca.DM(mpc.weights.R), u]))
    model.set_expression("terminal", ca.mtimes([x.T, ca.DM(mpc.terminal_weight), x]))
    c = (ca.DM(mpc.C_c) @ x + ca.DM(mpc.D_cq) @ q) / ca.DM(mpc.c_max)
    model.set_expression("c_up", c)
    model.set_expression("c_lo", -c)
    model.setup()
    ctl = do_mpc.controller.MPC(model)
    ctl.settings.n_horizon = mpc.N
    ctl.settings.t_step = mpc.settings.dt
    ctl.settings.store_full_solution = False
    ctl.settings.nlpsol_opts = {"ipopt.print_level": 0, "print_time": 0,
                                "ipopt.sb": "yes"}
    ctl.set_objective(lterm=model.aux["stage"], mterm=model.aux["terminal"])
    ctl.set_rterm(u=0.0)
    ctl.bounds["lower", "_u", "u"] = -mpc.u_max
    ctl.bounds["upper", "_u", "u"] = mpc.u_max
    ctl.set_nl_cons("c_up", model.aux["c_up"], ub=1.0, soft_constraint=True,
                    penalty_term_cons=mpc.weights.slack_l1)
    ctl.set_nl_cons("c_lo", model.aux["c_lo"], ub=1.0, soft_constraint=True,
                    penalty_term_cons=mpc.weights.slack_l1)
    tvp = ctl.get_tvp_template()
    holder = {"q": np.zeros(nq)}

    def tvp_fun(t_now: float) -> object:
        for k in range(mpc.N + 1):
            tvp["_tvp", k, "q"] = holder["q"]
        return tvp

    ctl.set_tvp_fun(tvp_fun)
    ctl.setup()
    times, u0 = [], []
    for i, (xv, qv) in enumerate(seq):
        holder["q"] = qv
        if i == 0:
            ctl.x0 = xv
            ctl.set_initial_guess()
        t0 = time.perf_counter()
        uk = ctl.make_step(xv.reshape(-1, 1))
        times.append(time.perf_counter() - t0)
        u0.append(np.asarray(uk).ravel())
    return {"times": times, "u0": np.array(u0)}


# ----------------------------------------------------------------------------- flops
def solve_flops(mpc: QPMPC, iterations: float) -> float:
    """Floating-point operations of one shipped solve (estimate).

    The step vectors: ``f = f0 + F θ`` and the two bound vectors, 2·n_θ·(n + 2 m) FLOPs.
    DAQP (dense LDP form, Arnström et al. 2022): the update of ``f`` and ``b`` maps them
    through the Cholesky factor (n² + 2 m n), each active-set iteration costs a
    row-times-vector pass over the constraints (2 m n) and a rank-one update of the LDL'
    factor of the active set (≈ 3 n_A², n_A ≤ n), and the primal recovery one triangular
    solve (n²).
    """
    n = mpc.N * mpc.nu
    m = mpc._A_daqp.shape[0]
    n_theta = mpc._F_theta.shape[1]
    vectors = 2.0 * n_theta * (n + 2 * (n + m))
    daqp_setup = n * n + 2.0 * m * n + n * n
    per_iter = 2.0 * m * n + 3.0 * n * n
    return vectors + daqp_setup + iterations * per_iter


def _core_peak_flops() -> tuple[float, str]:
    """Peak double-precision FLOP/s of one core: 2 FMA units × 4 doubles (AVX2) × 2 at the
    clock read from /proc/cpuinfo."""
    mhz = None
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("cpu MHz"):
                    mhz = float(line.split(":")[1])
                    break
    except OSError:
        mhz = None
    if mhz is None:
        return float("nan"), "clock unknown"
    return mhz * 1e6 * 16.0, f"{mhz:.0f} MHz x 16 DP FLOP/cycle (AVX2, 2 FMA units)"


# ----------------------------------------------------------------------------- measure
def measure(args: argparse.Namespace) -> dict:
    """Run every route on the recorded sequence; return the JSON document."""
    load_start = os.getloadavg()
    config = StudyConfig(seed=args.seed)
    params = config.params
    t0 = time.perf_counter()
    seq, n_bump = qp_mpc_sequence(config, args.iso_duration)
    _log(f"state sequence: {len(seq)} steps in {time.perf_counter() - t0:.1f} s")
    plant = Plant(params, "eh")
    ctrl = QPMPCController(params, plant, feedback=_force_feedback(config, plant),
                           control_dt=config.control_dt)
    shipped_mpc = ctrl.mpc
    python_mpc = build_qp_mpc(params, force_lag=ctrl.force_lag, settings=shipped_mpc.settings)
    attach_runtime(python_mpc, "python")
    period = shipped_mpc.settings.dt
    out: dict = {"meta": {
        "system": "full car, alleyne-hedrick preset, qp-mpc through EH: 14 body states + 4 "
                  "force-loop states, 4 force demands, 8 soft limits, N = 20, 5 ms",
        "sequence": f"qp-mpc through EH: bump {config.bump_duration} s + iso-C "
                    f"{args.iso_duration} s (seed {args.seed}), every 5 ms",
        "steps": len(seq), "bump_steps": n_bump,
        "loadavg_start": list(load_start), "cpu_count": os.cpu_count(),
        **versions(),
        "note": "wall times include preemption on a shared machine; cpu_* do not",
    }}

    # shipped
    shipped_mpc.reset()
    with gc_pauses() as pauses:
        wall, cpu, u_ship, res = time_route(lambda x, q: shipped_mpc.solve(x, q), seq)
    iters = np.array([r.iterations for r in res])
    out["shipped"] = {
        **_stats(wall, cpu),
        "fallbacks": int(shipped_mpc.fallback_count),
        "fallback_reasons": dict(shipped_mpc.fallback_reasons),
        "fallbacks_bump": int(sum(r.used_fallback for r in res[:n_bump])),
        "fallbacks_iso": int(sum(r.used_fallback for r in res[n_bump:])),
        "iterations_max": int(iters.max()), "iterations_median": float(np.median(iters)),
        "control_period_s": period, "time_budget_s": shipped_mpc.settings.solve_budget,
        "iteration_cap": shipped_mpc.settings.max_iter,
        "solver": "daqp", "daqp_version": importlib.metadata.version("daqp"),
        "runtime": shipped_mpc.runtime,
        "n_variables_daqp": shipped_mpc.N * shipped_mpc.nu,
        "n_general_rows_daqp": int(shipped_mpc._A_daqp.shape[0]),
        "n_variables_explicit_slack": shipped_mpc.n_variables,
        "n_constraints_explicit_slack": shipped_mpc.n_constraints,
        "force_lag_s": ctrl.force_lag.time_constant,
    }
    out["shipped"]["p99_over_period"] = out["shipped"]["p99_s"] / period
    out["shipped"]["cpu_p99_over_period"] = out["shipped"]["cpu_p99_s"] / period
    out["shipped"]["gc_in_timed_pass"] = _pause_stats(pauses, len(res))
    _log("shipped done")
    out["python_overhead"] = python_overhead(shipped_mpc, seq)

    anchors: dict = {}
    python_mpc.reset()
    wall, cpu, u_py, res_py = time_route(lambda x, q: python_mpc.solve(x, q), seq)
    anchors["python_daqp"] = {
        **_stats(wall, cpu), "runtime": python_mpc.runtime,
        "fallbacks": int(python_mpc.fallback_count),
        "iterations_max": int(max(r.iterations for r in res_py)),
        "max_abs_du0_vs_shipped_N": float(np.max(np.abs(u_py - u_ship)))}
    _log("python route done")
    c_route = c_daqp_anchor(shipped_mpc, seq)
    c_route["python_median_over_c_step"] = out["shipped"]["median_s"] / c_route[
        "c_step_median_s"]
    c_route["python_p99_over_c_step"] = out["shipped"]["p99_s"] / c_route["c_step_p99_s"]
    c_route["python_cpu_median_over_c_cpu"] = out["shipped"]["cpu_median_s"] / c_route[
        "c_step_cpu_median_s"]
    c_route["python_cpu_p99_over_c_cpu"] = out["shipped"]["cpu_p99_s"] / c_route[
        "c_step_cpu_p99_s"]
    c_route["c_cpu_p99_over_period"] = c_route["c_step_cpu_p99_s"] / period
    anchors["c_daqp"] = c_route
    _log("c_daqp done")
    if args.only_c:
        out["anchors"] = anchors
        out["meta"]["loadavg_end"] = list(os.getloadavg())
        return out
    # ehas 0.1: ideal-force model, LQR weights, OSQP eps 1e-3 (as QPMPCController ran it)
    today = build_qp_mpc(params, weights=RideWeights(), settings=MPCSettings(
        solver="osqp", eps_abs=1e-3, eps_rel=1e-3, time_budget=10.0))
    wall, cpu, _, res_t = time_route(lambda x, q: today.solve(x[:N_BODY_STATES], q), seq)
    anchors["osqp_today"] = {**_stats(wall, cpu), "fallbacks": today.fallback_count,
                             "iterations_max": int(max(r.iterations for r in res_t)),
                             "n_variables": today.n_variables,
                             "n_constraints": today.n_constraints}
    _log("osqp today done")
    cvx = twin(shipped_mpc)
    cseq = seq[: args.cvxpy_steps]
    wall, cpu, u_cvx, _ = time_route(lambda x, q: cvx.solve(x, q), cseq)
    anchors["cvxpy"] = {**_stats(wall, cpu), "solver": "CLARABEL (cvxpy defaults)",
                        "max_abs_du0_vs_shipped_N":
                            float(np.max(np.abs(u_cvx - u_ship[: len(cseq)])))}
    _log("cvxpy done")
    if args.no_do_mpc:
        anchors["do_mpc"] = {"skipped": "--no-do-mpc"}
    elif importlib.util.find_spec("do_mpc") is None:
        anchors["do_mpc"] = {"skipped": "do-mpc not installed (pip install -e '.[bench]')"}
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            dm = _do_mpc(shipped_mpc, seq[: args.do_mpc_steps])
        anchors["do_mpc"] = {**_stats(dm["times"]),
                             "note": "soft limits as do-mpc soft constraints (linear "
                                     "penalty only): the same model, weights and bounds",
                             "max_abs_du0_vs_shipped_N": float(np.max(np.abs(
                                 dm["u0"] - u_ship[: len(dm["u0"])])))}
        _log("do-mpc done")
    out["anchors"] = anchors
    base = out["shipped"]["median_s"]
    out["ratios"] = {
        "osqp_today_median_over_shipped": anchors["osqp_today"]["median_s"] / base,
        "osqp_today_p99_over_shipped": anchors["osqp_today"]["p99_s"]
        / out["shipped"]["p99_s"],
        "osqp_today_cpu_p99_over_shipped": anchors["osqp_today"]["cpu_p99_s"]
        / out["shipped"]["cpu_p99_s"],
        "cvxpy_median_over_shipped": anchors["cvxpy"]["median_s"] / base,
        "python_daqp_median_over_shipped": anchors["python_daqp"]["median_s"] / base,
        "python_daqp_p99_over_shipped": anchors["python_daqp"]["p99_s"]
        / out["shipped"]["p99_s"],
        "python_daqp_cpu_p99_over_shipped": anchors["python_daqp"]["cpu_p99_s"]
        / out["shipped"]["cpu_p99_s"],
    }
    if "median_s" in anchors["do_mpc"]:
        out["ratios"]["do_mpc_median_over_shipped"] = anchors["do_mpc"]["median_s"] / base

    # exactness and candidates on a window around the bump
    lo = max(0, min(args.window_start, len(seq) - args.window))
    window = seq[lo: lo + args.window]
    tight = twin(shipped_mpc, TIGHT_CLARABEL)
    _, _, u_tight, _ = time_route(lambda x, q: tight.solve(x, q), window)
    # the shipped route on the window from its own warm state, as in the loop
    u_ship_w = u_ship[lo: lo + len(window)]
    exact = {"window": [lo, lo + len(window)],
             "shipped_max_abs_du0_vs_tight_clarabel_N":
                 float(np.max(np.abs(u_ship_w - u_tight))),
             "soft_limit_active_steps": int(sum(r.slack_max > 1e-9
                                                for r in res[lo: lo + len(window)]))}
    cands: dict = {}
    # OSQP on the shipped model with ehas 0.1's per-step-slack QP (its own scaling)
    osqp_new = build_qp_mpc(params, force_lag=ctrl.force_lag, settings=MPCSettings(
        solver="osqp", eps_abs=1e-3, eps_rel=1e-3, time_budget=10.0))
    for x, q in seq[:lo]:
        osqp_new.solve(x, q)  # the same warm state as in the loop
    wall, cpu, u_o, _ = time_route(lambda x, q: osqp_new.solve(x, q), window)
    cands["osqp_per_step_slacks"] = {**_stats(wall, cpu),
                                     "fallbacks": osqp_new.fallback_count,
                                     "max_abs_du0_vs_tight_clarabel_N":
                                         float(np.max(np.abs(u_o - u_tight)))}
    for kind in ("piqp", "proxsuite"):
        if importlib.util.find_spec(kind) is None:
            cands[kind] = {"skipped": f"{kind} not installed (pip install -e '.[bench]')"}
            continue
        try:
            r = _window_solver(kind, shipped_mpc, window[: args.casadi_steps])
        except Exception as exc:  # report a solver's failure instead of aborting
            cands[kind] = {"skipped": f"{type(exc).__name__}: {exc}"[:300]}
            continue
        cands[kind] = {**_stats(r["times"]), "failures": r["failures"],
                       "first_failure": r["first_failure"],
                       "max_abs_du0_vs_tight_clarabel_N":
                           float(np.max(np.abs(r["u0"] - u_tight[: len(r["u0"])])))}
        _log(f"candidate {kind} done")
    for plugin, as_vars, use_old in (("qpoases", True, False), ("qpoases", False, False),
                                     ("qpoases", False, True), ("daqp", True, False),
                                     ("hpipm", True, False)):
        key = f"casadi_{plugin}" + ("_bounds_as_variables" if as_vars else "_bounds_as_rows")
        if use_old:
            key = f"casadi_{plugin}_ehas01_qp"
        if not ca.has_conic(plugin):
            cands[key] = {"skipped": f"casadi {ca.__version__} has no {plugin!r} plugin"}
            continue
        # ehas 0.1's QP has no force states: its candidate runs on the body states
        r = _casadi_solver(plugin, shipped_mpc, window[: args.casadi_steps], as_vars,
                           old=None if not use_old else _old_ideal(params))
        if "skipped" in r:
            cands[key] = r
            continue
        entry = {**_stats(r["times"]), "failures": r["failures"],
                 "first_failure": r["first_failure"]}
        if not use_old:
            entry["max_abs_du0_vs_tight_clarabel_N"] = float(np.nanmax(np.abs(
                r["u0"] - u_tight[: len(r["u0"])])))
        cands[key] = entry
        _log(f"candidate {key} done")
    out["candidates"] = cands
    out["exactness"] = exact

    # 1 kHz: the same 100 ms horizon at 1 ms
    one_khz = MPCSettings(dt=0.001, horizon=100, max_iter=200, time_budget=10.0)
    fast = build_qp_mpc(params, force_lag=ctrl.force_lag, settings=one_khz)
    t_build = time.perf_counter()
    attach_runtime(fast, "auto")
    t_build = time.perf_counter() - t_build
    wall, cpu, u_fast, res_f = time_route(lambda x, q: fast.solve(x, q),
                                          seq[: args.one_khz_steps])
    fast_py = build_qp_mpc(params, force_lag=ctrl.force_lag, settings=one_khz)
    wall_p, cpu_p, u_fast_p, res_p = time_route(lambda x, q: fast_py.solve(x, q),
                                                seq[: args.one_khz_steps])
    out["one_khz"] = {**_stats(wall, cpu), "horizon": 100, "dt_s": 0.001,
                      "runtime": fast.runtime, "runtime_build_s": t_build,
                      "p99_over_period": float(np.percentile(wall, 99)) / 0.001,
                      "cpu_p99_over_period": float(np.percentile(cpu, 99)) / 0.001,
                      "iterations_max": int(max(r.iterations for r in res_f)),
                      "fallbacks": int(fast.fallback_count),
                      "python": {**_stats(wall_p, cpu_p),
                                 "iterations_max": int(max(r.iterations for r in res_p)),
                                 "max_abs_du0_vs_runtime_N":
                                     float(np.max(np.abs(u_fast_p - u_fast)))},
                      "note": "sequence of 5 ms states, each solved as a 1 ms step"}

    # FLOPs
    flops = solve_flops(shipped_mpc, float(np.median(iters)))
    peak, how = _core_peak_flops()
    out["flops"] = {"per_solve_estimate": flops,
                    "rate_at_cpu_median_flop_per_s": flops / out["shipped"]["cpu_median_s"],
                    "core_peak_flop_per_s": peak, "core_peak_basis": how,
                    "fraction_of_core_peak": flops / out["shipped"]["cpu_median_s"] / peak}
    out["targets"] = {
        "median_ge_5x_osqp_today": out["ratios"]["osqp_today_median_over_shipped"] >= 5,
        "median_ge_15x_osqp_today": out["ratios"]["osqp_today_median_over_shipped"] >= 15,
        "p99_ge_50x_osqp_today": out["ratios"]["osqp_today_p99_over_shipped"] >= 50,
        "p99_over_period_le_0.5": out["shipped"]["p99_over_period"] <= 0.5,
        "cvxpy_ge_50x": out["ratios"]["cvxpy_median_over_shipped"] >= 50,
        "do_mpc_ge_100x": (out["ratios"].get("do_mpc_median_over_shipped", 0.0) >= 100
                           if "do_mpc_median_over_shipped" in out["ratios"] else None),
        "zero_fallbacks": out["shipped"]["fallbacks"] == 0,
        "first_move_within_1N_of_tight_clarabel":
            exact["shipped_max_abs_du0_vs_tight_clarabel_N"] <= 1.0,
    }
    out["meta"]["loadavg_end"] = list(os.getloadavg())
    return out


def _old_ideal(params: object) -> QPMPC:
    """ehas 0.1's QP: ideal-force model, the LQR baseline's weights, per-step slacks."""
    return build_qp_mpc(params, weights=RideWeights(),
                        settings=MPCSettings(solver="osqp", time_budget=10.0))


def main(argv: list[str] | None = None) -> int:
    """Parse the command line, measure, print the JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iso-duration", type=float, default=5.0, help="ISO-C run [s]")
    ap.add_argument("--seed", type=int, default=0, help="seed of the ISO road")
    ap.add_argument("--window", type=int, default=200, help="steps of the candidate window")
    ap.add_argument("--window-start", type=int, default=40,
                    help="first step of the window (40: 0.2 s, before the bump)")
    ap.add_argument("--casadi-steps", type=int, default=60,
                    help="steps of the window run by the slow candidates (PIQP, ProxSuite, "
                    "CasADi plugins)")
    ap.add_argument("--cvxpy-steps", type=int, default=400)
    ap.add_argument("--do-mpc-steps", type=int, default=100)
    ap.add_argument("--one-khz-steps", type=int, default=200)
    ap.add_argument("--no-do-mpc", action="store_true")
    ap.add_argument("--only-c", action="store_true",
                    help="the shipped route and its C export only (anchors.c_daqp)")
    args = ap.parse_args(argv)
    with stdout_to_stderr():
        out = measure(args)
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
