"""Tests of ehas.design.codegen: C export, compilation and verification against Python."""

from __future__ import annotations

import dataclasses
import re
import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest
import scipy.sparse as sp

from ehas.design import codegen as cg
from ehas.errors import CodegenError, ParameterError

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


def _nonlinear_law(scale: float = 1.0) -> ca.Function:
    """A nonlinear 3-input / 2-output law with sin, sqrt, tanh, exp and a matrix input."""
    xc = ca.SX.sym("xc", 2)
    xp = ca.SX.sym("xp", 4)
    road = ca.SX.sym("road", 2, 2)
    g = ca.sqrt(1.0 + xp[0] ** 2 + road[0, 1] ** 2)
    hidden = ca.tanh(xp[1] * xc[0] - 0.3 * road[1, 0]) + ca.sin(xp[2]) * g
    xc_next = ca.vertcat(0.9 * xc[0] + 0.1 * hidden, ca.exp(-xc[1] ** 2) * scale + road[1, 1])
    command = ca.vertcat(
        1500.0 * hidden - 20.0 * xp[3] / g,
        ca.atan2(xp[0], 1.0 + xp[1] ** 2) + ca.fabs(road[0, 0]) * ca.cos(xc[1]),
        ca.log(1.0 + xc[0] ** 2) - ca.fmax(xp[3], 0.1),
    )
    return ca.Function("nl_law", [xc, xp, road], [xc_next, command],
                       ["controller_state", "plant_state", "road"],
                       ["controller_state_next", "command"])


def _sampler(rng: np.random.Generator) -> list[np.ndarray]:
    return [rng.uniform(-2, 2, 2), rng.uniform(-2, 2, 4), rng.uniform(-0.1, 0.1, (2, 2))]


def _flat(outputs) -> np.ndarray:
    return np.concatenate([np.asarray(o, dtype=float).ravel(order="F") for o in outputs])


@pytest.fixture(scope="module")
def double_build(tmp_path_factory):
    law = _nonlinear_law()
    docs_in = [
        cg.SignalDoc("xc", 2, "-", "filter states"),
        cg.SignalDoc("heave", 1, "m", "body heave"),
        cg.SignalDoc("pitch", 1, "rad", "body pitch"),
        cg.SignalDoc("rates", 2, "m/s", "heave rate, pitch rate"),
        cg.SignalDoc("road", 4, "m", "road heights, column-major"),
    ]
    docs_out = [cg.SignalDoc("xc_next", 2, "-", "next filter state"),
                cg.SignalDoc("force", 1, "N", "actuator force"),
                cg.SignalDoc("aux", 2, "-", "auxiliary commands")]
    out = tmp_path_factory.mktemp("double")
    export = cg.export_c(law, out, settings=cg.ExportSettings(name="nl_law_d"),
                         inputs=docs_in, outputs=docs_out)
    lib = cg.compile_shared(export)
    return law, export, lib


@pytest.fixture(scope="module")
def float_build(tmp_path_factory):
    law = _nonlinear_law()
    out = tmp_path_factory.mktemp("float")
    export = cg.export_c(law, out, settings=cg.ExportSettings(name="nl_law_f", precision="float"))
    lib = cg.compile_shared(export)
    return law, export, lib


def test_double_export_matches_python_on_1000_random_inputs(double_build):
    law, export, lib = double_build
    compiled = cg.load_compiled(lib, export.name)
    # rtol 1e-12: the C code performs the same operations in the same order as CasADi's
    # virtual machine, compiled at -O2 without -ffast-math and (with -std=c99) without FMA
    # contraction, on the same libm; only a different libm or FMA could differ, by a few ulp.
    report = cg.verify(law, compiled, _sampler, n=1000, rtol=1e-12, seed=3)
    assert report.passed and report.n_samples == 1000
    assert report.max_rel_error <= 1e-12
    # The ctypes loader is a second, independent way of calling the same library.
    report2 = cg.verify(law, cg.load_ctypes(lib, export.name), _sampler, n=200, seed=4)
    assert report2.passed
    # Work sizes and operation count are those of the exported Function.
    # Work sizes: those of the generated code, read back from the library's NAME_work,
    # never more than the Function's virtual machine needs.
    loaded = cg.load_ctypes(lib, export.name)
    code_work = (export.sz_arg, export.sz_res, export.sz_iw, export.sz_w)
    assert code_work == (loaded.sz_arg, loaded.sz_res, loaded.sz_iw, loaded.sz_w)
    assert all(c <= f for c, f in zip(code_work, export.function_work, strict=True))
    assert export.function_work == (export.function.sz_arg(), export.function.sz_res(),
                                    export.function.sz_iw(), export.function.sz_w())
    assert export.n_instructions == export.function.n_instructions() > 0
    assert export.c_size_bytes == export.c_file.stat().st_size


def test_verify_detects_a_tiny_change_of_the_law(double_build):
    law, export, lib = double_build
    compiled = cg.load_compiled(lib, export.name)
    wrong = _nonlinear_law(scale=1.0 + 1e-9)  # one coefficient changed by 1e-9 relative
    with pytest.raises(CodegenError, match="controller_state_next"):
        cg.verify(wrong, compiled, _sampler, n=50)
    report = cg.verify(wrong, compiled, _sampler, n=50, raise_on_fail=False)
    assert not report.passed
    bad = {o.name: o for o in report.outputs}
    assert not bad["controller_state_next"].passed and bad["command"].passed
    # The figures: exp(-xc1^2) * 1e-9 is at least exp(-4) * 1e-9 = 1.8e-11 absolute.
    assert bad["controller_state_next"].max_abs_error >= 1.8e-11


def test_float_build_uses_float_maths_and_meets_its_tolerance(float_build):
    law, export, lib = float_build
    text = export.c_file.read_text()
    assert "#define casadi_real float" in text and "#include <tgmath.h>" in text
    imported = set(cg.undefined_symbols(lib))
    assert {"sinf", "tanhf", "sqrtf", "expf"} <= imported
    assert not {"sin", "tanh", "sqrt", "exp"} & imported
    with pytest.raises(CodegenError, match="casadi_real"):
        cg.load_compiled(lib, export.name)  # casadi.external would misread float silently
    compiled = cg.load_ctypes(lib, export.name)
    assert compiled.precision == "float"
    report = cg.verify(law, compiled, _sampler, n=1000, seed=5)
    assert report.passed
    assert report.rtol == pytest.approx(4 * law.n_instructions() * 2.0**-24, rel=0.5)
    # The float build must really be float: its error is far above double round-off.
    assert report.max_rel_error > 1e-9


def test_float_build_fails_against_a_wrong_reference(float_build):
    _, export, lib = float_build
    compiled = cg.load_ctypes(lib, export.name)
    wrong = _nonlinear_law(scale=1.001)  # 1e-3 relative change, far above float round-off
    with pytest.raises(CodegenError, match="OUT OF TOLERANCE"):
        cg.verify(wrong, compiled, _sampler, n=100)


def test_no_dynamic_allocation_and_no_casadi_at_run_time(double_build):
    _, export, lib = double_build
    text = export.c_file.read_text()
    assert not re.search(r"\b(malloc|calloc|realloc|free)\s*\(", text)
    includes = set(re.findall(r"#include\s*<([^>]+)>", text))
    assert includes <= {"math.h"}
    imported = set(cg.undefined_symbols(lib))
    assert not imported & {"malloc", "calloc", "realloc", "free"}
    ldd = shutil.which("ldd")
    if ldd:
        deps = subprocess.run([ldd, str(lib)], capture_output=True, text=True).stdout
        assert "casadi" not in deps


def test_readme_documents_signature_units_order_and_work_sizes(double_build):
    _, export, _ = double_build
    readme = export.readme.read_text()
    assert "nl_law_d: (controller_state[2x1], plant_state[4x1], road[2x2])" in readme
    assert f"`nl_law_d_SZ_W` | {export.sz_w} |" in readme
    assert f"`nl_law_d_SZ_ARG` | {export.sz_arg} |" in readme
    # Units and order: heave (m) is CSV column 2, pitch (rad) column 3.
    assert re.search(r"\| 2–2 \| `arg\[1\]` \(plant_state\) \| 0–0 \| heave \| m \|", readme)
    assert re.search(r"\| 3–3 \| `arg\[1\]` \(plant_state\) \| 1–1 \| pitch \| rad \|", readme)
    assert "| force | N |" in readme
    assert export.input_columns[:4] == ("xc[0]", "xc[1]", "heave", "pitch")
    header = export.h_file.read_text()
    assert f"#define nl_law_d_SZ_W {export.sz_w}" in header


def test_main_example_builds_runs_and_matches_python(double_build, tmp_path):
    law, export, _ = double_build
    binary = cg.build_example(export)
    assert binary.exists()
    rng = np.random.default_rng(11)
    samples = [_sampler(rng) for _ in range(40)]
    rows = np.array([_flat(s) for s in samples])
    out = cg.run_example(export, rows)
    expected = np.array([_flat(law(*s)) for s in samples])
    # main prints %.17g, which round-trips binary64 exactly; the law itself agrees to the
    # same 1e-12 as the shared library (same code, same flags).
    np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
    # A CSV written by hand, with a header line and spaces, through the Makefile's ./main.
    csv = tmp_path / "hand.csv"
    csv.write_text(",".join(export.input_columns) + "\n" +
                   ", ".join(repr(float(v)) for v in rows[0]) + "\n")
    proc = subprocess.run([str(binary), str(csv)], capture_output=True, text=True, check=True)
    lines = proc.stdout.strip().splitlines()
    assert lines[0] == ",".join(export.output_columns)
    np.testing.assert_allclose([float(v) for v in lines[1].split(",")], expected[0],
                               rtol=1e-12, atol=1e-12 * np.abs(expected).max())
    # A malformed row is rejected with exit code 2 and the row number.
    csv.write_text("h\n1,2,3\n")
    proc = subprocess.run([str(binary), str(csv)], capture_output=True, text=True)
    assert proc.returncode == 2 and "row 1" in proc.stderr


def test_stateful_filter_step_over_a_trajectory(tmp_path):
    # Discrete second-order low-pass (Tustin, 10 Hz at 1 kHz) as (state, u) -> (state+, y).
    a = np.array([[1.87820, -0.88250], [1.0, 0.0]])
    b = np.array([1.0, 0.0])
    c = np.array([0.000931, 0.000930])
    x = ca.MX.sym("x", 2)
    u = ca.MX.sym("u")
    law = ca.Function("filt", [x, u], [ca.mtimes(ca.DM(a), x) + ca.DM(b) * u,
                                       ca.dot(ca.DM(c), x) + 0.000233 * u])
    export = cg.export_c(law, tmp_path, settings=cg.ExportSettings(name="filt"))
    compiled = cg.load_compiled(cg.compile_shared(export), "filt")
    rng = np.random.default_rng(2)
    u_seq = rng.standard_normal(1000)
    xr = xc = np.zeros(2)
    yr, yc = [], []
    for uk in u_seq:
        xr_next, y_r = law(xr, uk)
        xc_next, y_c = compiled(xc, uk)
        xr, xc = np.array(xr_next).ravel(), np.array(xc_next).ravel()
        yr.append(float(y_r))
        yc.append(float(y_c))
    # The filter is stable (|eig| < 1), so per-step round-off differences do not grow;
    # 1e-12 relative to the signal scale, as for a single call.
    scale = np.abs(yr).max()
    np.testing.assert_allclose(yc, yr, rtol=0, atol=1e-12 * scale)
    # An independent twin: the same recursion in numpy.
    xn, yn = np.zeros(2), []
    for uk in u_seq:
        yn.append(c @ xn + 0.000233 * uk)
        xn = a @ xn + b * uk
    np.testing.assert_allclose(yr, yn, rtol=0, atol=1e-12 * scale)


def test_sparse_signals_are_exported_dense(tmp_path):
    x = ca.SX.sym("x", 3)
    out = ca.SX(4, 1)
    out[0] = ca.sin(x[0])
    out[2] = x[1] * x[2]
    law = ca.Function("sparse_law", [x], [out])
    assert not law.sparsity_out(0).is_dense()
    export = cg.export_c(law, tmp_path)
    compiled = cg.load_compiled(cg.compile_shared(export), "sparse_law")
    xv = np.array([0.3, -1.2, 2.0])
    np.testing.assert_array_equal(np.array(compiled(xv)).ravel(),
                                  [np.sin(0.3), 0.0, -2.4, 0.0])


def test_missing_compiler_and_compile_error(double_build, tmp_path):
    law, _, _ = double_build
    export = cg.export_c(law, tmp_path, settings=cg.ExportSettings(name="nl_bad"))
    missing = cg.ExportSettings(name="nl_bad", compiler="no-such-cc-9000")
    with pytest.raises(CodegenError, match="C compiler 'no-such-cc-9000' not found; set CC"):
        cg.compile_shared(export, settings=missing)
    bad_flags = cg.ExportSettings(name="nl_bad", compiler="gcc",
                                  cflags=("-O2", "-fno-such-flag-xyz"))
    # gcc's own diagnostic, not just our echo of the command line, must be in the message.
    with pytest.raises(CodegenError, match="unrecognized command[- ]line option"):
        cg.compile_shared(export, settings=bad_flags)
    broken = tmp_path / "nl_bad.c"
    broken.write_text(broken.read_text() + "\nthis is not C;\n")
    with pytest.raises(CodegenError, match=r"nl_bad.c:\d+:\d+: error: unknown type name .this."):
        cg.compile_shared(export, settings=cg.ExportSettings(name="nl_bad", compiler="gcc"))


def test_compiler_default_comes_from_cc(monkeypatch):
    monkeypatch.setenv("CC", "clang-from-env")
    assert cg.ExportSettings().compiler == "clang-from-env"
    monkeypatch.delenv("CC")
    assert cg.ExportSettings().compiler == "gcc"


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"precision": "half"}, "precision"),
        ({"name": "3law"}, "name"),
        ({"name": "int"}, "name"),
        ({"compiler": " "}, "compiler"),
        ({"cflags": "-O2"}, "cflags"),
        ({"int_type": "short"}, "int_type"),
    ],
)
def test_settings_validation(kwargs, field):
    with pytest.raises(ParameterError, match=field):
        cg.ExportSettings(**kwargs)


def test_signal_doc_validation_and_tiling(tmp_path):
    with pytest.raises(ParameterError, match="size"):
        cg.SignalDoc("a", 0)
    with pytest.raises(ParameterError, match="name"):
        cg.SignalDoc("a,b", 1)
    law = _nonlinear_law()
    with pytest.raises(ParameterError, match="covers 3 elements; the law has 10"):
        cg.export_c(law, tmp_path, inputs=[cg.SignalDoc("a", 3)])
    straddle = [cg.SignalDoc("a", 3), cg.SignalDoc("b", 7)]
    with pytest.raises(ParameterError, match="straddles"):
        cg.export_c(law, tmp_path, inputs=straddle)
    with pytest.raises(ParameterError, match="example_inputs_csv"):
        cg.export_c(law, tmp_path, example_inputs_csv=np.zeros((2, 9)))
    with pytest.raises(ParameterError, match="NaN"):
        cg.export_c(law, tmp_path, example_inputs_csv=np.full((1, 10), np.nan))


def test_example_csv_and_int_build(tmp_path):
    law = _nonlinear_law()
    rows = np.random.default_rng(8).uniform(-1, 1, (3, 10))
    export = cg.export_c(law, tmp_path, example_inputs_csv=rows,
                         settings=cg.ExportSettings(name="nl_int", int_type="int"))
    lines = export.example_csv.read_text().splitlines()
    assert lines[0] == ",".join(export.input_columns) and len(lines) == 4
    np.testing.assert_array_equal([float(v) for v in lines[2].split(",")], rows[1])
    lib = cg.compile_shared(export)
    with pytest.raises(CodegenError, match="casadi_int"):
        cg.load_compiled(lib, "nl_int")
    assert cg.verify(law, cg.load_ctypes(lib, "nl_int"), _sampler, n=100).passed


def _mpc_problem(seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    n = 12
    m_mat = rng.standard_normal((n, n))
    p_mat = m_mat @ m_mat.T + np.eye(n)
    a_mat = np.vstack([np.eye(n), rng.standard_normal((4, n))])
    lo = np.concatenate([-np.ones(n), [-np.inf, -np.inf, 0.2, 0.2]])
    up = np.concatenate([np.ones(n), [1.0, 1.0, 0.2, 0.2]])
    return {"P": sp.csc_matrix(p_mat), "q": rng.standard_normal(n),
            "A": sp.csc_matrix(a_mat), "l": lo, "u": up}


@pytest.fixture(scope="module")
def osqp_build(tmp_path_factory):
    # built through the trusted compile cache (no cmake needed); the shipped CMake project
    # is for targets
    settings = {"eps_abs": 1e-8, "eps_rel": 1e-8, "max_iter": 20000, "polishing": False}
    out = tmp_path_factory.mktemp("osqp")
    export = cg.export_osqp(_mpc_problem(), settings, out / "mpc", prefix="ehas_mpc")
    return export, cg.compile_osqp(export)


def test_osqp_embedded_code_matches_python_osqp(osqp_build):
    export, lib = osqp_build
    assert lib.exists()
    assert not set(cg.undefined_symbols(lib)) & {"malloc", "calloc", "realloc", "free"}
    report = cg.verify_osqp(export, n=60, seed=1)
    # Same code compiled twice, same updates and warm starts: tolerance 1e-9 (see the
    # docstring of verify_osqp), far below eps_abs = 1e-8 times the solution scale.
    assert report.passed and report.all_solved and report.max_x_error <= 1e-9
    # Independent check of the embedded solution: KKT conditions of one QP by hand.
    solver = cg.load_osqp(export)
    prob = export.problem
    q = prob["q"] + 0.05
    x, y, _, status = solver.solve(q, prob["l"], prob["u"])
    assert status == 1
    p_full = (prob["P"] + prob["P"].T - sp.diags(prob["P"].diagonal())).toarray()
    a_mat = prob["A"].toarray()
    # Stationarity P x + q + A' y = 0 and feasibility to 1e-6: the solver stops at
    # eps 1e-8 on scaled residuals; unscaling with |P|, |A| ~ 10 gives < 1e-6.
    np.testing.assert_allclose(p_full @ x + q + a_mat.T @ y, 0, atol=1e-6)
    ax = a_mat @ x
    assert np.all(ax >= prob["l"] - 1e-6) and np.all(ax <= prob["u"] + 1e-6)
    # The solve above moved the embedded iterates; a second verification must cold-start
    # the embedded solver to retrace Python's iterations exactly.
    assert cg.verify_osqp(export, n=10, seed=2).iterations_equal


def test_osqp_verification_fails_for_a_different_problem(osqp_build):
    export, _ = osqp_build
    other = dict(export.problem)
    other["P"] = (2.0 * export.problem["P"]).tocsc()  # reference with a different cost
    wrong = dataclasses.replace(export, problem=other)
    with pytest.raises(CodegenError, match="disagrees with Python OSQP"):
        cg.verify_osqp(wrong, n=5)


def test_osqp_input_validation(tmp_path):
    prob = _mpc_problem()
    with pytest.raises(ParameterError, match="adaptive_rho"):
        cg.export_osqp(prob, {"adaptive_rho": True}, tmp_path)
    bad = dict(prob, l=prob["u"] + 1.0)
    with pytest.raises(ParameterError, match="l <= u"):
        cg.export_osqp(bad, {}, tmp_path)
    with pytest.raises(ParameterError, match="'q'"):
        cg.export_osqp(dict(prob, q=np.full(12, np.nan)), {}, tmp_path)
    with pytest.raises(ParameterError, match="prefix"):
        cg.export_osqp(prob, {}, tmp_path, prefix="bad-prefix")


@pytest.mark.skipif(shutil.which("cmake") is None, reason="needs cmake")
def test_cmake_project_builds_the_same_law(double_build, tmp_path):
    law, export, _ = double_build
    src = tmp_path / "src"
    shutil.copytree(export.out_dir, src)
    build = tmp_path / "build"
    subprocess.run(["cmake", "-S", str(src), "-B", str(build)], check=True,
                   capture_output=True)
    subprocess.run(["cmake", "--build", str(build)], check=True, capture_output=True)
    lib = build / f"lib{export.name}.so"
    # The CMake build (Release, -O3) of the same C code: same operations in the same
    # order without -ffast-math, so the 1e-12 of the Makefile build holds.
    assert cg.verify(law, cg.load_compiled(lib, export.name), _sampler, n=200).passed
    rows = np.array([_flat(_sampler(np.random.default_rng(k))) for k in range(3)])
    csv = tmp_path / "in.csv"
    csv.write_text(",".join(export.input_columns) + "\n"
                   + "\n".join(",".join(repr(float(v)) for v in r) for r in rows) + "\n")
    proc = subprocess.run([str(build / "main"), "-"], input=csv.read_text(),
                          capture_output=True, text=True, check=True)
    got = np.array([[float(v) for v in ln.split(",")]
                    for ln in proc.stdout.strip().splitlines()[1:]])
    expected = np.array([_flat(law(*_sampler(np.random.default_rng(k)))) for k in range(3)])
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
