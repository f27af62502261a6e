"""Every notebook under notebooks/ is executed end to end (plots suppressed).

Each test runs one notebook with nbclient in a fresh kernel and then checks figures that
the notebook prints against what the library computes independently of it.  The executed
notebook is saved to ``build/notebooks/`` (``tools/execute_notebooks.py``), which the
documentation site renders with its outputs.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from pathlib import Path

import nbformat
import numpy as np
import pytest
from nbclient import NotebookClient
from scipy.integrate import trapezoid

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"
EXECUTED = ROOT / "build" / "notebooks"


def save_executed(nb: nbformat.NotebookNode, name: str) -> Path:
    """Write ``nb`` to ``build/notebooks/name`` by renaming a complete temporary file over
    it: the documentation build (tests/test_docs.py, possibly on another xdist worker at the
    same time) copies these files and must never read half a notebook."""
    EXECUTED.mkdir(parents=True, exist_ok=True)
    fd, partial = tempfile.mkstemp(dir=EXECUTED, prefix=f".{name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o644)  # as a plain write would leave it (mkstemp gives 0600)
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            nbformat.write(nb, handle)
        os.replace(partial, EXECUTED / name)
    finally:
        Path(partial).unlink(missing_ok=True)
    return EXECUTED / name


def execute(name: str, monkeypatch: pytest.MonkeyPatch) -> str:
    """Run ``notebooks/name`` (cwd = notebooks/) and return the text it printed."""
    monkeypatch.setenv("EHAS_NO_PLOTS", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    path = NOTEBOOKS / name
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(nb, kernel_name="python3", timeout=300,
                            resources={"metadata": {"path": str(NOTEBOOKS)}})
    client.execute()  # raises CellExecutionError on the first failing cell
    save_executed(nb, name)
    return "".join(out.get("text", "") for cell in nb.cells if cell.cell_type == "code"
                   for out in cell.get("outputs", []))


def test_every_notebook_is_tested() -> None:
    tested = {"01_derive_rmpc.ipynb", "02_fopid_actuator.ipynb",
              "03_compare_controllers.ipynb", "04_lyapunov_checks.ipynb",
              "05_design_space.ipynb"}
    assert {p.name for p in NOTEBOOKS.glob("*.ipynb")} == tested


def test_notebook_01_derive_rmpc(monkeypatch: pytest.MonkeyPatch) -> None:
    from ehas.studies import StudyConfig, run_one

    outputs = execute("01_derive_rmpc.ipynb", monkeypatch)
    # the derived relative degrees (force level 2, spool level 4) and the
    # locked-suspension warning of the deflections-only design
    assert "'z': 2" in outputs and "'z': 4" in outputs
    assert "DesignWarning" in outputs
    # the conclusion's reductions equal independent runs of the same bump (1-decimal print)
    line = next(ln for ln in outputs.splitlines() if ln.startswith("2. With ideal actuators"))
    printed = [float(v) for v in re.search(r"by ([-\d.]+) / ([-\d.]+) / ([-\d.]+) %",
                                           line).groups()]
    cfg = StudyConfig(bump_duration=3.0)
    ref = run_one("passive", "bump", cfg).metrics
    rmpc = run_one("rmpc@ideal", "bump", cfg).metrics
    keys = ("peak_heave_acc", "peak_pitch_acc", "peak_roll_acc")
    expected = [100 * (1 - rmpc[k] / ref[k]) for k in keys]
    assert printed == pytest.approx(expected, abs=0.051)
    assert ("Every peak is reduced" in line) == all(e > 0 for e in expected)


def test_notebook_02_fopid_actuator(monkeypatch: pytest.MonkeyPatch) -> None:
    outputs = execute("02_fopid_actuator.ipynb", monkeypatch)
    # the published Oustaloup check value, and both step comparisons
    assert "expected 45.02" in outputs
    assert "fopid: rise" in outputs and "pid  : rise" in outputs
    # the conclusion's comparison words follow the step table the notebook printed first
    table = {}
    for ln in outputs.splitlines():
        m = re.match(r"(fopid|pid)\s*: rise\s+([\d.]+) ms, overshoot\s+([-\d.]+) %, "
                     r"ITAE\s+([\d.]+)", ln)
        if m:
            table[m.group(1)] = [float(v) for v in m.groups()[1:]]
    conclusion = next(ln for ln in outputs.splitlines() if ln.startswith("CONCLUSION "))
    patterns = (r"rise time [\d.]+ ms \((lower|higher)", r"overshoot is [-\d.]+ % \((lower|higher)",
                r"ITAE of [\d.]+, (lower|higher)")
    for i, pattern in enumerate(patterns):
        word = "lower" if table["fopid"][i] < table["pid"][i] else "higher"
        assert re.search(pattern, conclusion).group(1) == word, pattern


def _stationary_rms_by_spectrum(params, gain: np.ndarray, road_class: str,
                                speed: float) -> float:
    """RMS heave acceleration [m/s^2] of the linear car under U = -K x on an ISO road, by
    frequency: each track's height is an Ornstein-Uhlenbeck process of two-sided PSD
    b^2/(w^2 + a^2) (ehas.models.road.ou_coefficients), the rear wheel sees it e^{-jw tau}
    later, the left and right tracks are independent, and
    var = (1/pi) int_0^inf sum_tracks |H(jw)|^2 S_q(w) dw, H = c (jwI - A)^-1 e + d."""
    from ehas.models.road import ISO8608_CLASSES, ou_coefficients
    from ehas.models.vehicle import FullCar

    car = FullCar(params.vehicle)
    lin = car.linear()
    a_cl = lin.A - lin.B @ gain
    c_z, d_zu, d_zq = car.linear_performance()
    c = (c_z - d_zu @ gain)[0]
    d = d_zq[0]
    a_ou, b_ou = ou_coefficients(ISO8608_CLASSES[road_class], speed)
    tau = params.vehicle.wheelbase / speed
    lam, vecs = np.linalg.eig(a_cl)
    left = c @ vecs
    right = np.linalg.solve(vecs, lin.E)  # modal road inputs, columns FL, FR, RL, RR
    # 0 .. 4000 rad/s in steps of 0.02 rad/s (the modes lie below 600 rad/s, the narrowest
    # is ~10 rad/s wide; the integrand falls as w^-4 beyond), in chunks to bound memory
    w = np.linspace(0.0, 4000.0, 200_001)
    total = np.zeros_like(w)
    for k in range(0, w.size, 20_000):
        jw = 1j * w[k:k + 20_000, None]
        delay = np.exp(-jw[:, 0] * tau)
        for front, rear in ((0, 2), (1, 3)):
            h = ((left * right[:, front]) / (jw - lam)).sum(axis=1) + d[front] + (
                ((left * right[:, rear]) / (jw - lam)).sum(axis=1) + d[rear]) * delay
            total[k:k + 20_000] += np.abs(h) ** 2
    integrand = total * b_ou ** 2 / (w ** 2 + a_ou ** 2)
    return float(np.sqrt(trapezoid(integrand, w) / np.pi))


def test_notebook_03_compare_controllers(monkeypatch: pytest.MonkeyPatch) -> None:
    from ehas.design.fullcar.baselines import LQR, TUNED_LQR_WEIGHTS, stationary_rms
    from ehas.studies import StudyConfig, run_one

    outputs = execute("03_compare_controllers.ipynb", monkeypatch)
    doc = json.loads(next(ln for ln in outputs.splitlines()
                          if ln.startswith("RESULTS "))[len("RESULTS "):])
    cfg = StudyConfig()  # the scenarios of `ehas compare`
    # the notebook's passive figures are those of compare's bump (3 s: all three events, so
    # the peak pitch is the rear-wheel event's, not the 1.5 s cut's) and ISO-C (20 s)
    for scenario in ("bump", "iso-C"):
        ref = run_one("passive", scenario, cfg).metrics
        for key, value in doc["metrics"][scenario]["passive"].items():
            assert value == pytest.approx(ref[key], rel=1e-9), (scenario, key)
    # the conclusion's EH-against-ideal classification, from independent runs of lqr
    peaks = ("peak_heave_acc", "peak_pitch_acc", "peak_roll_acc")
    ref = run_one("passive", "bump", cfg).metrics
    eh, ideal = (run_one(n, "bump", cfg).metrics for n in ("lqr", "lqr@ideal"))
    gaps = [abs(100 * (eh[k] - ideal[k]) / ref[k]) for k in peaks]
    assert ("lqr" in doc["far"]) == (max(gaps) > 5.0)
    # the printed bound (stationary_rms: a Lyapunov equation of the car, the road filter and
    # the delayed rear track) against a second route: the integral of |H(jw)|^2 S_q(w) over
    # frequency, with the delay as e^{-jw tau} (Wiener-Khinchin)
    p = cfg.params
    gain = LQR(p, TUNED_LQR_WEIGHTS, discrete=False).gain
    spectral = _stationary_rms_by_spectrum(p, gain, "C", 72 / 3.6)
    printed = float(outputs.split("rms_heave_acc   bound ", 1)[1].split()[0])
    assert printed == pytest.approx(spectral, abs=6e-5)  # printed to 4 decimals
    lyapunov = stationary_rms(p, gain, "C", 72 / 3.6)["rms_heave_acc"]
    assert lyapunov == pytest.approx(spectral, rel=1e-5)  # quadrature of the integral
    # the simulated ISO-C RMS of lqr@ideal: a 20 s record of a random road scatters by a
    # few % (measured -1.3 %)
    simulated = doc["metrics"]["iso-C"]["lqr@ideal"]["rms_heave_acc"]
    assert abs(simulated / spectral - 1) < 0.05


def test_notebook_04_lyapunov_checks(monkeypatch: pytest.MonkeyPatch) -> None:
    outputs = execute("04_lyapunov_checks.ipynb", monkeypatch)
    # the Hurwitz table marks (5, 0) unstable; the scalar example's code and hand values
    # agree to the printed digits; each bad design prints a FAIL of its named check
    assert "      5        NO     yes     yes     yes" in outputs
    assert "bound    code 0.100000   hand 0.100000" in outputs
    # the trajectory row's figure (informative margin) against the closed form, computed by
    # the notebook from e_k = a + (1 - a)(1 - K dt)^k: equal to the printed digits
    margin = next(ln for ln in outputs.splitlines() if ln.startswith("margin   code ")).split()
    assert margin[2] == margin[4], margin
    assert 0.0 < float(margin[2]) < 1e-6  # V ends at its (exact) bound: round-off only
    for name in ("sampled_data", "hurwitz", "decoupling.rank"):
        assert any(line.startswith("FAIL") and f" {name} " in line
                   for line in outputs.splitlines()), name
    # the conclusion names, for each bad design, the check that its table printed as FAIL
    conclusion = next(ln for ln in outputs.splitlines() if ln.startswith("CONCLUSION "))
    for design, name in (("bad_design_short_horizon.toml", "sampled_data"),
                         ("bad_design_rho5.toml", "hurwitz"),
                         ("bad_design_singular.toml", "decoupling.rank")):
        part = conclusion.split(design + " -> ", 1)[1].split(";")[0]
        assert name in part, (design, part)


def test_notebook_05_design_space(monkeypatch: pytest.MonkeyPatch) -> None:
    outputs = execute("05_design_space.ipynb", monkeypatch)
    lines = outputs.splitlines()
    assert "tasks: {'done': 24, 'failed': 0, 'skipped': 0}" in outputs
    assert "store: records.parquet with 24 records" in outputs
    # the conclusion's figures and words follow the tables printed before it
    table = {}
    for name in ("passive", "skyhook", "rmpc"):
        m = re.search(rf"^{name} +peak heave median ([0-9.]+) +worst ([0-9.]+) m/s\^2 "
                      r"\(sample (\d+),", outputs, re.M)
        t = re.search(rf"^{name} +limits broken: stroke (\d+)/8, tyre_load (\d+)/8",
                      outputs, re.M)
        assert m and t, name
        table[name] = (float(m[1]), float(m[2]), int(m[3]), int(t[1]), int(t[2]))
    robust = next(ln for ln in lines if ln.startswith("CONCLUSION robustness:"))
    (rm_med, rm_worst, rm_sample, _, rm_tyre) = table["rmpc"]
    (pa_med, pa_worst, *_), sk_tyre = table["passive"], table["skyhook"][4]
    side = "below" if rm_med < pa_med else "above"
    assert f"rmpc median heave peak {rm_med:.3f} m/s^2, {side} passive {pa_med:.3f}" in robust
    side = "below" if rm_worst < pa_worst else "above"
    assert f"worst {rm_worst:.3f}, {side} passive worst {pa_worst:.3f} (sample {rm_sample})" \
        in robust
    assert f"tyre limit broken on {rm_tyre}/8 cars (skyhook {sk_tyre}/8)" in robust
    strokes = sum(v[3] for v in table.values())
    assert f"stroke limit broken in {strokes} runs" in robust
    top = re.search(r"^passive +strongest parameter for peak_heave_acc: (\w+) \(rho = "
                    r"([-+][0-9.]+)\)", outputs, re.M)
    assert top and f"passive heave peak: {top[1]} (rho = {top[2]})" in robust
    # the physics the sampled box must show: the heave peak falls as the sprung mass grows
    assert top[1] == "sprung_mass" and float(top[2]) < -0.8
    tuning = next(ln for ln in lines if ln.startswith("CONCLUSION tuning:"))
    fronts = {name: re.search(rf"^{name} +front .*best reduction ([-0-9.]+) %; paper point "
                              r"reached: (\w+)", outputs, re.M)
              for name in ("skyhook", "lqr")}
    lqr_best = float(fronts["lqr"][1])
    word = "beyond" if lqr_best > 32.5 else "short of"
    assert f"lqr front best heave reduction {lqr_best:.1f} % ({word} the paper's 32.5 %)" \
        in tuning
    reached = "reached" if fronts["lqr"][2] == "True" else "not reached"
    assert f"all three Table 4 reductions at once: {reached}" in tuning
    assert f"skyhook front best heave reduction {float(fronts['skyhook'][1]):.1f} %" in tuning
