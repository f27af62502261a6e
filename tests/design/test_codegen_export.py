"""The export folder: warning-free C, the README, the initial state, ``make check``, Blocks,
the shared compile path (issues #15 item 7, #16 items 7 and 11)."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from ehas.design import codegen as cg
from ehas.errors import CodegenError, ParameterError
from ehas.solvers.block import CasadiBlock, PythonBlock, Signal

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                                reason="needs gcc and make")

STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]


def _law() -> ca.Function:
    """A stateful law (state 3, inputs 4 + 2, outputs 3 + 2) with nonlinear maths."""
    c = ca.SX.sym("law_state", 3)
    x = ca.SX.sym("plant_state", 4)
    q = ca.SX.sym("road", 2)
    hidden = ca.tanh(x[0] - 0.5 * c[0]) + ca.sin(x[1]) * ca.sqrt(1 + q[0] ** 2)
    c_next = ca.vertcat(0.9 * c[0] + 0.1 * hidden, ca.exp(-c[1] ** 2) + q[1], 0.5 * c[2])
    command = ca.vertcat(ca.fmin(ca.fmax(2.0 * hidden - x[3], -1.0), 1.0),
                         ca.atan2(x[2], 1 + c[2] ** 2))
    return ca.Function("law", [c, x, q], [c_next, command],
                       ["law_state", "plant_state", "road"], ["law_state_next", "command"])


def _rows(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1.5, 1.5, (n, 9))


X0 = np.array([0.25, -1.0, 3.0])
NAMES = ["filter.a", "filter.b", "gain"]


@pytest.fixture(scope="module", params=["double", "float"])
def export(request, tmp_path_factory):
    out = tmp_path_factory.mktemp(request.param) / "law"
    return cg.export_c(_law(), out, settings=cg.ExportSettings(name=f"law_{request.param}",
                                                               precision=request.param),
                       example_inputs_csv=_rows(25), initial_state=X0, state_names=NAMES)


def test_generated_c_compiles_without_a_warning(export) -> None:
    # -Wall -Wextra -Werror -pedantic -std=c99: the law (whose CasADi signature carries
    # unused iw, w, mem), the example program and the check program.
    for source in (export.c_file, export.main_file, export.out_dir / "check.c"):
        proc = subprocess.run(["gcc", *STRICT, "-c", source.name, "-o", "/dev/null"],
                              cwd=export.out_dir, capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0 and proc.stderr == "", (source.name, proc.stderr)


def test_unused_parameters_are_cast_to_void() -> None:
    with_casts = cg.silence_unused_parameters(
        "static int casadi_f0(const casadi_real** arg, casadi_real** res, casadi_int* iw, "
        "casadi_real* w, int mem) {\n  return 0;\n}\n"
        "CASADI_SYMBOL_EXPORT void law_release(int mem) {\n}\n")
    assert "(void)arg; (void)res; (void)iw; (void)w; (void)mem;" in with_casts
    assert "  (void)mem;\n}" in with_casts


def test_raw_casadi_code_warns(tmp_path) -> None:
    # The raw CasADi output does warn (the probe of #16 item 11), so the warning-free
    # test above does not pass by accident.
    cgen = ca.CodeGenerator("raw.c", {"with_header": True})
    cgen.add(_law())
    cgen.generate(str(tmp_path) + "/")
    proc = subprocess.run(["gcc", *STRICT, "-c", "raw.c", "-o", "/dev/null"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and "unused parameter" in proc.stderr


def test_make_check_passes_and_can_fail(export, tmp_path) -> None:
    proc = subprocess.run(["make", "check"], cwd=export.out_dir, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "25 rows, 5 columns" in proc.stdout and "PASS" in proc.stdout
    # The same folder with one expected value moved by 100 times the stated tolerance
    # (relative) must fail: the check is not a formality.
    bad = tmp_path / "bad"
    shutil.copytree(export.out_dir, bad)
    lines = (bad / "expected_outputs.csv").read_text().splitlines()
    cells = lines[3].split(",")
    value = float(cells[3])
    cells[3] = repr(value + 100 * export.check_rtol * max(abs(value), 1.0))
    lines[3] = ",".join(cells)
    (bad / "expected_outputs.csv").write_text("\n".join(lines) + "\n")
    proc = subprocess.run(["make", "check"], cwd=bad, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode != 0 and "FAIL" in proc.stdout and "row 3" in proc.stdout


def test_expected_outputs_are_the_python_twin(export) -> None:
    # expected_outputs.csv against a second, independent evaluation: the law called
    # directly (for float builds at the inputs rounded to float, as main reads them).
    rows = _rows(25)
    if export.settings.precision == "float":
        rows = rows.astype(np.float32).astype(np.float64)
    law = _law()
    want = np.array([np.concatenate([np.asarray(o).ravel() for o in
                                     law(r[:3], r[3:7], r[7:])]) for r in rows])
    text = export.expected_csv.read_text().splitlines()
    assert text[0] == ",".join(export.output_columns)
    got = np.array([[float(v) for v in ln.split(",")] for ln in text[1:]])
    np.testing.assert_array_equal(got, want)  # repr round-trips binary64 exactly
    assert export.check_rtol == (1e-12 if export.settings.precision == "double"
                                 else cg.float_rtol(export.function))


def test_readme_names_the_shipped_files_and_the_initial_state(export) -> None:
    readme = export.readme.read_text()
    assert "./main example_inputs.csv" in readme and "./main inputs.csv" not in readme
    for name in ("example_inputs.csv", "expected_outputs.csv", "initial_state.csv",
                 "check.c", "make check"):
        assert name in readme
        if name.endswith((".csv", ".c")):
            assert (export.out_dir / name).exists()
    rows = export.initial_state_csv.read_text().splitlines()
    assert rows[0] == "index,name,initial_value"
    assert [r.split(",")[1] for r in rows[1:]] == NAMES
    np.testing.assert_array_equal([float(r.split(",")[2]) for r in rows[1:]], X0)
    assert "| 2 | gain | 3.0 |" in readme
    assert f"rtol = {export.check_rtol:.3g}" in readme


def test_no_example_means_no_check_and_a_readme_that_says_so(tmp_path) -> None:
    export = cg.export_c(_law(), tmp_path / "bare")
    readme = export.readme.read_text()
    assert export.example_csv is None and export.expected_csv is None
    assert "no example inputs" in readme and "example_inputs.csv" not in readme
    proc = subprocess.run(["make", "check"], cwd=export.out_dir, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode != 0 and "no example inputs" in proc.stderr


def test_bad_initial_state_is_refused(tmp_path) -> None:
    with pytest.raises(ParameterError, match="initial_state has 2 elements"):
        cg.export_c(_law(), tmp_path / "a", initial_state=[0.0, 1.0])
    with pytest.raises(ParameterError, match="state_names"):
        cg.export_c(_law(), tmp_path / "b", initial_state=X0, state_names=["a", "b,c", "d"])
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_shared_library_comes_from_the_trusted_cache(export, tmp_path, monkeypatch) -> None:
    cache = tmp_path / "cache"
    monkeypatch.setenv("EHAS_CACHE_DIR", str(cache))
    lib = cg.compile_shared(export)
    manifests = list(cache.glob(f"lib{export.name}_*.json"))
    assert len(manifests) == 1
    manifest = json.loads(manifests[0].read_text())
    assert hashlib.sha256(lib.read_bytes()).hexdigest() == manifest["sha256"]
    assert manifest["flags"] == list(export.settings.cflags)
    # and the library computes the law (verification against the law as given)
    compiled = cg.load_ctypes(lib, export.name)
    rng = np.random.default_rng(1)
    samples = [[r[:3], r[3:7], r[7:]] for r in rng.uniform(-1.5, 1.5, (50, 9))]
    assert cg.verify(_law(), compiled, samples).passed


def _blocks() -> tuple[CasadiBlock, PythonBlock]:
    plant = Signal("plant_state", 4, "mixed", ("m", "rad", "m/s", "N"),
                   ("z", "theta", "z_dot", "U"))
    road = Signal("road", 2, "m")
    command = Signal("command", 2, "-")
    casadi_block = CasadiBlock(_law(), [plant, road], [command], 1e-3, x0=X0, name="law")
    python_block = PythonBlock("qp", 1e-3, [plant, road], [command],
                               lambda x, xp, q: (x, xp[:2]))
    return casadi_block, python_block


def test_a_block_is_exported_with_its_signals_and_state(tmp_path) -> None:
    casadi_block, python_block = _blocks()
    export = cg.export_c(casadi_block, tmp_path / "block",
                         settings=cg.ExportSettings(name="block_law"),
                         example_inputs_csv=_rows(5))
    assert export.input_columns[3:7] == ("plant_state.z", "plant_state.theta",
                                         "plant_state.z_dot", "plant_state.U")
    readme = export.readme.read_text()
    assert "| plant_state.theta | rad |" in readme
    rows = export.initial_state_csv.read_text().splitlines()
    np.testing.assert_array_equal([float(r.split(",")[2]) for r in rows[1:]], X0)
    # the compiled block steps like the block itself (numeric step, CasADi's VM)
    compiled = cg.load_ctypes(cg.compile_shared(export), "block_law")
    r = _rows(1, seed=4)[0]
    want = casadi_block.step(r[:3], r[3:7], r[7:])
    got = compiled(r[:3], r[3:7], r[7:])
    for w, g in zip(want, got, strict=True):
        np.testing.assert_allclose(np.ravel(g), w, rtol=1e-12, atol=1e-12)
    with pytest.raises(CodegenError, match="'qp'.*not exportable"):
        cg.export_c(python_block, tmp_path / "python")
    assert not (tmp_path / "python").exists()
    with pytest.raises(ParameterError, match="casadi.Function or an exportable Block"):
        cg.export_c(object(), tmp_path / "other")


def test_a_re_export_leaves_no_stale_check_files(tmp_path) -> None:
    out = tmp_path / "again"
    first = cg.export_c(_law(), out, example_inputs_csv=_rows(3), initial_state=X0)
    assert first.expected_csv.exists() and first.initial_state_csv.exists()
    second = cg.export_c(_law(), out)  # the folder is its own: no --force needed
    assert second.expected_csv is None
    for name in ("example_inputs.csv", "expected_outputs.csv", "check.c",
                 "initial_state.csv"):
        assert not (out / name).exists(), name
