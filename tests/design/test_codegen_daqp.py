"""Tests of ehas.design.codegen.daqp: the C export of the QP-MPC's shipped DAQP route.

The reference is the controller's own Python route (QPMPC.solve on DAQP's Python package)
on compare's stored bump states, as recorded and scaled by 2.5 (soft limits active); an
independent one is ehas 0.1's explicit-slack QP solved tightly by Clarabel.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from ehas.design import codegen as cg
from ehas.design.fullcar.mpc import ForceLag, build_qp_mpc
from ehas.errors import CodegenError, ParameterError
from ehas.solvers.cvx import CvxMPC
from ehas.solvers.qp_mpc import MPCSettings
from ehas.studies import StudyConfig

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

DATA = Path(__file__).parent / "data" / "qp_mpc_bump_states.npz"
LAG = ForceLag(time_constant=0.0028, gain=0.998, fit_rms_error=0.0, force_rms=1.0)
"""The alleyne-hedrick loop's identified lag, fixed (as in test_fullcar_mpc.py)."""
SCALE = 2.5
"""States and road times 2.5: the soft stroke and tyre limits become active."""
BUDGET = 1.0
"""Time budget of the tested controllers [s] (the shipped one is 2.5 ms): on a loaded
host a preemption can push a 30 µs solve past 2.5 ms on one side only, which
``verify_daqp`` leaves out of the comparison; these tests compare the QP on every step."""


@pytest.fixture(scope="module")
def stored() -> tuple[np.ndarray, np.ndarray]:
    d = np.load(DATA)
    return d["states"], d["road"]


@pytest.fixture(scope="module")
def mpc():
    return build_qp_mpc(StudyConfig().params, force_lag=LAG,
                        settings=MPCSettings(max_iter=200, time_budget=BUDGET))


@pytest.fixture(scope="module")
def built(mpc, tmp_path_factory):
    export = cg.export_daqp(mpc, tmp_path_factory.mktemp("daqp") / "mpc", prefix="ehas_mpc")
    return export, cg.compile_daqp(export)


def test_export_holds_the_controllers_qp_and_compiles_under_strict_warnings(mpc, built):
    export, lib = built
    assert lib.exists() and export.library == lib
    # the sizes are the controller's: 80 scaled inputs, 80 bounds + 160 soft rows
    assert (export.n, export.m, export.n_theta) == (80, 240, 18 + 4 + 4)
    for name in ("daqp/api.c", "daqp/LICENSE", "ehas_mpc_data.c", "ehas_mpc.c",
                 "CMakeLists.txt", "README.md"):
        assert (export.out_dir / name).is_file(), name
    # every array printed with 17 significant digits: the C holds the controller's doubles
    text = (export.out_dir / "ehas_mpc_data.c").read_text()
    body = text.split("ehas_mpc_H[6400] = {", 1)[1].split("};", 1)[0]
    h = np.array([float(v) for v in body.replace("\n", "").split(",")])
    np.testing.assert_array_equal(h.reshape(80, 80), mpc.daqp_data().H)
    assert "-Werror" in cg.WARNING_FLAGS and "-pedantic" in cg.WARNING_FLAGS


def test_compiled_route_equals_the_python_route_on_stored_states(mpc, built, stored):
    export, _ = built
    X, Q = stored
    recorded = cg.verify_daqp(export, mpc, X, Q)
    scaled = cg.verify_daqp(export, mpc, X * SCALE, Q * SCALE)
    for r in (recorded, scaled):
        # 1e-6 N: both run DAQP's C on the same data and working set (FIRST_MOVE_TOL_N)
        assert r.passed and r.max_first_move_error <= 1e-6
        assert r.active_set_mismatches == 0 and r.fallback_mismatches == 0
        assert r.fallbacks == 0 and r.n_steps == X.shape[0] and r.timing_steps == 0
        assert r.iterations_max[0] >= 1
    # the scaled sequence really drives soft limits into the active set
    assert scaled.soft_active_steps >= 5


def test_compiled_first_move_equals_a_tight_clarabel_solve(mpc, built, stored):
    """Independent of DAQP: ehas 0.1's explicit-slack QP written in cvxpy and solved by
    Clarabel at 1e-10, every 6th stored step, scaled (soft limits active).  1 N: the
    issue's bound on the first move (Clarabel at 1e-10 is ~1e-4 N from the optimum)."""
    export, _ = built
    twin = CvxMPC(mpc.A, mpc.B, mpc.E, mpc.C_z, mpc.D_zu, mpc.D_zq, mpc.weights,
                  mpc.constraints, mpc.settings,
                  solver_options=dict(tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10))
    compiled = cg.load_daqp(export)
    compiled.reset()
    X, Q = stored
    worst, active = 0.0, 0
    for x, q in zip(X[::6] * SCALE, Q[::6] * SCALE, strict=True):
        got, ref = compiled.step(x, q), twin.solve(x, q)
        assert got.fallback is None and ref.status == "optimal"
        worst = max(worst, float(np.max(np.abs(got.u0 - ref.u0))))
        active += int(ref.slack_max > 1e-6)
    assert worst <= 1.0 and active >= 3


def test_verifier_fails_on_one_perturbed_matrix_entry(mpc, stored, tmp_path):
    """H[0, 0] of the exported data times 1.001: the verifier must FAIL."""
    bad = cg.export_daqp(mpc, tmp_path / "bad", prefix="ehas_bad")
    path = bad.out_dir / "ehas_bad_data.c"
    head, rest = path.read_text().split("ehas_bad_H[6400] = {\n  ", 1)
    first, tail = re.split(r"(?=,)", rest, maxsplit=1)
    path.write_text(f"{head}ehas_bad_H[6400] = {{\n  {float(first) * 1.001!r}{tail}")
    cg.compile_daqp(bad, optimisation="-O0")  # -O0: a quicker build; the QP is what differs
    X, Q = stored
    report = cg.verify_daqp(bad, mpc, X[:40] * SCALE, Q[:40] * SCALE, raise_on_fail=False)
    assert not report.passed and report.max_first_move_error > cg.FIRST_MOVE_TOL_N
    with pytest.raises(CodegenError, match="disagrees with the Python route"):
        cg.verify_daqp(bad, mpc, X[:40] * SCALE, Q[:40] * SCALE)


def test_missing_compiler_is_a_typed_error(built):
    export, _ = built
    with pytest.raises(CodegenError, match="not found"):
        cg.compile_daqp(export, cc="ehas-no-such-compiler")


def test_osqp_route_and_bad_arguments_are_refused(mpc, tmp_path):
    osqp_mpc = build_qp_mpc(StudyConfig().params, force_lag=LAG,
                            settings=MPCSettings(solver="osqp", horizon=3))
    with pytest.raises(ParameterError, match="daqp"):
        cg.export_daqp(osqp_mpc, tmp_path / "osqp")
    with pytest.raises(ParameterError, match="QPMPC"):
        cg.export_daqp("qp-mpc", tmp_path / "str")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="prefix"):
        cg.export_daqp(mpc, tmp_path / "p", prefix="bad-prefix")


def test_fallback_in_c_is_the_python_routes(stored, tmp_path):
    """An iteration cap of 2 (DAQP exit −4 on 26 of the 120 scaled steps): the C takes the
    same fallbacks as the Python route, the shifted plan and, from a cold start on a
    failing step, the saturated LQR move clip(−K x0) (checked against that formula)."""
    mpc = build_qp_mpc(StudyConfig().params, force_lag=LAG,
                       settings=MPCSettings(max_iter=2, time_budget=BUDGET))
    export = cg.export_daqp(mpc, tmp_path / "cap", prefix="ehas_cap")
    cg.compile_daqp(export, optimisation="-O0")  # -O0: a quicker build
    X, Q = stored[0] * SCALE, stored[1] * SCALE
    report = cg.verify_daqp(export, mpc, X, Q)
    assert report.passed and report.fallbacks >= 10 and report.fallback_mismatches == 0
    # from a cold start on the first step that fails: no plan yet, so the LQR move
    mpc.reset()
    k0 = next(k for k, (x, q) in enumerate(zip(X, Q, strict=True))
              if mpc.solve(x, q).used_fallback)
    compiled = cg.load_daqp(export)
    compiled.reset()
    mpc.reset()
    got, ref = compiled.step(X[k0], Q[k0]), mpc.solve(X[k0], Q[k0])
    assert got.fallback == "solver exit flag" and got.exitflag == -4 and ref.used_fallback
    lqr = np.clip(-mpc.lqr_gain @ X[k0], -mpc.u_max, mpc.u_max)
    np.testing.assert_allclose(got.u0, lqr, rtol=1e-12, atol=1e-9)
    assert compiled.fallback_count == 1


def test_preview_route_takes_the_road_over_the_horizon(stored, tmp_path):
    """``preview=True`` (ideal-force model, 14 states): θ holds q_0..q_N row by row.  The
    previews are the stored road rows ahead of each step (the last one held), scaled by
    2.5 with the states (soft limits active)."""
    mpc = build_qp_mpc(StudyConfig().params,
                       settings=MPCSettings(preview=True, max_iter=200,
                                            time_budget=BUDGET))
    export = cg.export_daqp(mpc, tmp_path / "preview", prefix="ehas_preview")
    assert export.n_theta == 14 + (mpc.N + 1) * 4 + 4 and export.n_road == (mpc.N + 1) * 4
    cg.compile_daqp(export, optimisation="-O0")  # -O0: a quicker build
    X, Q = stored[0][:, :14] * SCALE, stored[1] * SCALE
    ahead = np.vstack([Q, np.repeat(Q[-1:], mpc.N, axis=0)])
    previews = [ahead[k:k + mpc.N + 1] for k in range(X.shape[0])]
    report = cg.verify_daqp(export, mpc, X, Q, previews=previews)
    assert report.passed and report.max_first_move_error <= cg.FIRST_MOVE_TOL_N
    assert report.soft_active_steps >= 5


def test_every_vendored_file_is_package_data():
    """The export copies the vendored DAQP sources from the installed package: each file
    must match a package-data glob of pyproject.toml (else a wheel would lack it)."""
    import fnmatch
    import tomllib

    root = Path(__file__).resolve().parents[2]
    globs = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"]["ehas.design.codegen"]
    vendor = cg.daqp.vendored_sources()
    files = [p.relative_to(vendor.parents[1]).as_posix() for p in vendor.rglob("*")
             if p.is_file()]
    assert len([f for f in files if f.endswith(".c")]) == 11 and "vendor/daqp/LICENSE" in files
    # setuptools' "*" does not cross a "/"
    patterns = [re.compile(fnmatch.translate(g).replace(".*", "[^/]*")) for g in globs]
    missing = [f for f in files if not any(pat.match(f) for pat in patterns)]
    assert not missing, missing
    assert "MIT License" in (vendor / "LICENSE").read_text()
