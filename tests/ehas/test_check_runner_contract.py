"""The ``ehas check`` rows that need a derived design or closed-loop runs, each decided on a
case whose right answer is known before the call (docs/testing/mutation.md, ``checks-rows``
and ``checks-other``).

The row functions of ehas/checks.py are run on their real code; what they call (the
Lyapunov engine, the LMI solver's verdict, the closed-loop runs, the mode analysis) is
either run for real on a problem with a closed-form answer or replaced, for one test, by
a stand-in that returns figures typed in the test, so that each row's decision, its choice
of the worst case and its words are checked against numbers known without the runner:

- ``lyapunov.*``: the worst of the 16 vertices chosen from figures given per vertex (a
  failing vertex before a smaller passing margin, a diverged vertex, a run without a
  figure), and the runs started from the documented initial state;
- ``lmi.robust_margin``: scalar and oscillator families whose margins are known in closed
  form (scalar: stable iff s < S; the oscillator's common margin by Shorten and Narendra's
  condition, its parameter-dependent one at the stability limit), the bisection's figure
  typed out, the interior test's figures exact (−2 and 1 for a scalar loop);
- ``internal_dynamics`` (+ ``.eh``), ``integrator.rk4``: the decision and detail from given
  modes, the design loop's figure by a second route (scipy's ZOH), the RK4 margin against
  RK4's amplification factor on the boundary;
- ``constraints.*``: the runs asked for (scenarios, durations, the zero-demand and
  passive references) and the rows of the metrics returned;
- ``run_checks``: the order of the rows, the stages, the gates (Lyapunov, RK4, runs,
  faults, codegen) and the derivation row, with every row function replaced;
- another controller's rows (``_controller_checks``), the design model the rows read
  (``build_design``: regions, road-blind, robust or nominal law; ``DesignModel``), the
  force loop of the EH rows, the valve monitor's words and ``robust_margin_check``
  (``checks-other``).

Each test takes under 0.5 s except the two derivations of ``build_design`` (~1 s each on
a loaded machine).
"""

from __future__ import annotations

import dataclasses
import io
import math
import warnings
from types import SimpleNamespace

import casadi as ca
import numpy as np
import pytest
from scipy.signal import cont2discrete

from ehas import checks
from ehas.checks import CheckResult, CheckSettings
from ehas.config import StudyConfig
from ehas.design import lyapunov as lyap
from ehas.design.fullcar.rmpc import FullCarDesign
from ehas.errors import DesignError, ParameterError, SimulationError
from ehas.models.plant import Plant
from ehas.models.vehicle import FullCar
from ehas.progress import Progress
from ehas.studies import RunOutcome

KEYS = ("mass", "hydraulic_gain", "spring", "damper")


@pytest.fixture(scope="module")
def force_design():
    """The force-level design (14 states, memoryless law; ~0.5 s to derive)."""
    cfg = dataclasses.replace(checks.load_check_config(None), design=FullCarDesign(),
                              robust=False)
    st = CheckSettings(n_samples=50)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return cfg, st, checks.build_design(cfg, st)


def _cfg():
    return checks.load_check_config(None)


def _vertex_text(v: dict[str, float]) -> str:
    return ", ".join(f"{k} x{v[k]:.2f}" for k in KEYS)


# --------------------------------------------------------------------------------------------
# lyapunov.constants, lyapunov.trajectory.nominal / .perturbed
# --------------------------------------------------------------------------------------------


class _LyapunovStubs:
    """Stand-ins of the Lyapunov engine: each trajectory row's figure is given per vertex
    (the factors the design plant was built with), every call recorded."""

    def __init__(self, monkeypatch, figures, raising=None, dm=None) -> None:
        self.figures, self.raising = figures, raising or {}
        self.dm = dm or _stub_design()
        self.calls: list[tuple] = []
        for name in ("estimate_residual", "lyapunov_bound", "simulate_closed_loop",
                     "trajectory_check", "lyapunov_check"):
            monkeypatch.setattr(lyap, name, getattr(self, name))

    @staticmethod
    def key(factors):
        return None if factors is None else tuple(round(factors[k], 6) for k in KEYS)

    def estimate_residual(self, law, plant, region, *, n_fit, n_check, seed):
        assert law is self.dm.law and region is self.dm.region
        self.calls.append(("residual", plant, n_fit, n_check, seed, region))
        exc = self.raising.get(self.key(plant[1]))
        if exc is not None:
            raise exc
        return ("residual", plant)

    def lyapunov_bound(self, law, res):
        assert law is self.dm.law
        return ("bound", res[1])

    def simulate_closed_loop(self, law, plant, x0, duration, *, dt, p):
        assert law is self.dm.law
        self.calls.append(("run", plant, np.array(x0), duration, dt, np.array(p)))
        return ("traj", plant)

    def trajectory_check(self, law, bound, traj, *, region):
        assert law is self.dm.law and region is self.dm.region
        assert bound == ("bound", traj[1])  # the bound of the same plant's residual
        fig, ok = self.figures[self.key(traj[1][1])]
        return CheckResult("lyapunov.trajectory", ok, fig, ">= 0", f"figure {fig}")

    def lyapunov_check(self, bound):
        assert bound == ("bound", ("plant", None))  # the nominal car's
        return CheckResult("lyapunov.constants", True, 0.25, "c1 > 0", f"of {bound[1][1]}")


def _design_plant(params, factors=None):
    """A design plant stand-in: the factors it was built with, from the configuration's
    parameters."""
    assert params == _cfg().params
    return ("plant", factors)


def _stub_design(n_x: int = 18):
    law = SimpleNamespace(nominal=SimpleNamespace(n_x=n_x))
    region = (-np.ones(3), np.ones(3))
    return SimpleNamespace(law=law, region=region, plant=_design_plant)


def _vertices(scale: float = 1.0):
    return lyap.polytope_vertices(dict(zip(KEYS, (0.3, 0.2, 0.2, 0.2), strict=True)), scale)


def test_lyapunov_rows_start_the_documented_runs(monkeypatch) -> None:
    verts = _vertices()
    figures = {_LyapunovStubs.key(v): (0.5, True) for v in verts}
    figures[None] = (0.75, True)
    dm = _stub_design(18)
    stubs = _LyapunovStubs(monkeypatch, figures, dm=dm)
    st = CheckSettings(n_samples=37, seed=5, trajectory_duration=0.7,
                       trajectory_x0=(0.03, -0.02, 0.01), trajectory_road=(0.01, 0.0, 0.02, 0.0))
    cfg = _cfg()
    rows = checks._lyapunov_checks(dm, cfg, st)
    assert [r.name for r in rows] == ["lyapunov.constants", "lyapunov.trajectory.nominal",
                                      "lyapunov.trajectory.perturbed"]
    assert rows[0] == CheckResult("lyapunov.constants", True, 0.25, "c1 > 0", "of None")
    assert rows[1] == CheckResult("lyapunov.trajectory.nominal", True, 0.75, ">= 0",
                                  "figure 0.75")
    runs = [c for c in stubs.calls if c[0] == "run"]
    fits = [c for c in stubs.calls if c[0] == "residual"]
    # one nominal run, then one per vertex in polytope_vertices' order
    assert [r[1][1] for r in runs] == [None, *verts]
    assert len(fits) == 17
    x0 = np.zeros(18)
    x0[:3] = (0.03, -0.02, 0.01)
    for r in runs:
        np.testing.assert_array_equal(r[2], x0)
        assert r[3] == 0.7 and r[4] == cfg.study.control_dt
        np.testing.assert_array_equal(r[5], [0.01, 0.0, 0.02, 0.0])
    for f in fits:
        assert f[2:5] == (37, 37, 5) and f[5] is dm.region


def test_lyapunov_initial_state_has_the_size_of_a_nominal_law(monkeypatch, force_design) -> None:
    _, _, dm = force_design
    figures = {_LyapunovStubs.key(v): (0.5, True) for v in _vertices()}
    figures[None] = (0.75, True)
    stub = _stub_design()
    stub.law = dm.fullcar.law  # an RMPCLaw: its own n_x (14)
    stubs = _LyapunovStubs(monkeypatch, figures, dm=stub)
    checks._lyapunov_checks(stub, _cfg(), CheckSettings())
    x0 = stubs.calls[1][2]
    np.testing.assert_array_equal(x0, np.r_[0.02, 0.01, 0.01, np.zeros(11)])


@pytest.mark.parametrize(("case", "worst_index"), [
    ("all pass", 6), ("one fails", 11), ("two fail", 3)])
def test_perturbed_row_is_the_worst_vertex(monkeypatch, case: str, worst_index: int) -> None:
    verts = _vertices()
    # passing margins 0.40 + 0.01 i, the smallest at vertex 6 (0.05)
    figures = {_LyapunovStubs.key(v): (0.40 + 0.01 * i, True) for i, v in enumerate(verts)}
    figures[_LyapunovStubs.key(verts[6])] = (0.05, True)
    figures[None] = (0.9, True)
    if case != "all pass":  # a failing vertex is worse than any passing one
        figures[_LyapunovStubs.key(verts[11])] = (-0.1, False)
    if case == "two fail":  # of two failing ones, the smaller margin
        figures[_LyapunovStubs.key(verts[3])] = (-0.3, False)
    stubs = _LyapunovStubs(monkeypatch, figures)
    row = checks._lyapunov_checks(stubs.dm, _cfg(), CheckSettings())[2]
    fig, ok = figures[_LyapunovStubs.key(verts[worst_index])]
    assert row == CheckResult(
        "lyapunov.trajectory.perturbed", ok, fig, ">= 0",
        f"worst of 16 vertices ({_vertex_text(verts[worst_index])}): figure {fig}")


def test_a_diverged_vertex_is_the_worst_and_a_run_without_figure_is_below_any(
        monkeypatch) -> None:
    verts = _vertices()
    figures = {_LyapunovStubs.key(v): (0.5, True) for v in verts}
    figures[None] = (0.9, True)
    figures[_LyapunovStubs.key(verts[2])] = ("n/a", False)  # no sample after t = 0
    figures[_LyapunovStubs.key(verts[9])] = (-5.0, False)
    figures[_LyapunovStubs.key(verts[12])] = ("n/a", False)  # a tie: the first is kept
    stubs = _LyapunovStubs(monkeypatch, figures)
    row = checks._lyapunov_checks(stubs.dm, _cfg(), CheckSettings())[2]
    assert not row.passed and row.figure == "n/a"
    assert row.detail.startswith(f"worst of 16 vertices ({_vertex_text(verts[2])})")
    # a vertex whose run raises is a failing row of margin -inf, named by its error
    for exc in (SimulationError("ran away at t = 0.3 s"), DesignError("no residual fit")):
        figures[_LyapunovStubs.key(verts[2])] = (0.5, True)
        figures[_LyapunovStubs.key(verts[12])] = (0.5, True)
        stubs = _LyapunovStubs(monkeypatch, figures, {_LyapunovStubs.key(verts[13]): exc})
        row = checks._lyapunov_checks(stubs.dm, _cfg(), CheckSettings())[2]
        assert row == CheckResult(
            "lyapunov.trajectory.perturbed", False, -math.inf, "",
            f"worst of 16 vertices ({_vertex_text(verts[13])}): "
            f"{type(exc).__name__}: {exc}")
        assert len([c for c in stubs.calls if c[0] == "run"]) == 16  # the others still run


def test_a_failing_nominal_fit_is_the_constants_row_alone(monkeypatch) -> None:
    for exc in (DesignError("residual fit singular"), SimulationError("diverged at 0.1 s")):
        stubs = _LyapunovStubs(monkeypatch, {}, {None: exc})
        assert checks._lyapunov_checks(stubs.dm, _cfg(), CheckSettings()) == [
            CheckResult("lyapunov.constants", False, "error", "c1 > 0", str(exc))]


def test_margin_of_a_row() -> None:
    assert checks._margin(CheckResult("t", True, 0.25, "", "")) == 0.25
    assert checks._margin(CheckResult("t", False, "n/a", "", "")) == -math.inf


# --------------------------------------------------------------------------------------------
# constraints.<scenario>.<quantity>
# --------------------------------------------------------------------------------------------

LAW = {"max_stroke": 0.05, "max_tyre_unload_ratio": 0.9, "rms_tyre_load_ratio": 0.2,
       "max_actuator_force": 1000.0, "min_pressure_margin": 2e6}
PASSIVE = {"max_tyre_unload_ratio": 1.0, "max_stroke": 0.06}
ZERO = {"max_stroke": 0.07, "max_tyre_unload_ratio": 1.3, "rms_tyre_load_ratio": 0.25,
        "max_actuator_force": 10.0, "min_pressure_margin": 3e6}


class _Runs:
    def __init__(self, monkeypatch, diverge: dict[str, str] | None = None) -> None:
        self.calls: list[tuple] = []
        self.studies: list[StudyConfig] = []
        self.diverge = diverge or {}
        monkeypatch.setattr(checks, "run_one", self.run_one)

    def run_one(self, controller, scenario, study, *, duration=None, plant=None, label=None):
        assert isinstance(study, StudyConfig)
        self.studies.append(study)
        self.calls.append((controller, scenario, duration, plant, label))
        if controller == "passive":
            metrics = PASSIVE
        elif isinstance(controller, checks.Passive):
            metrics = ZERO
        else:
            if scenario in self.diverge:
                raise SimulationError(self.diverge[scenario])
            metrics = {**LAW, "max_stroke": 0.06} if scenario == "iso-C" else LAW
        return RunOutcome(None, dict(metrics))  # type: ignore[arg-type]


@pytest.mark.parametrize(("quick", "bump", "iso", "durations"), [
    (False, 3.0, 20.0, (None, None)), (True, 3.0, 20.0, (2.0, 5.0)),
    (True, 1.5, 4.0, (1.5, 4.0))])
def test_constraint_rows_of_the_runs_asked_for(monkeypatch, quick, bump, iso,
                                                durations) -> None:
    runs = _Runs(monkeypatch)
    cfg = dataclasses.replace(_cfg(), study=dataclasses.replace(
        _cfg().study, bump_duration=bump, iso_duration=iso))
    st = CheckSettings()
    ctrl = object()
    rows = checks._constraint_checks(cfg, st, quick, ctrl, "my-law")
    # per scenario: the law through the EH actuators, passive, the zero-force demand
    assert [c[:2] for c in runs.calls] == [
        (ctrl, "bump"), ("passive", "bump"), (runs.calls[2][0], "bump"),
        (ctrl, "iso-C"), ("passive", "iso-C"), (runs.calls[5][0], "iso-C")]
    assert [c[2] for c in runs.calls] == [durations[0]] * 3 + [durations[1]] * 3
    assert [c[3:] for c in runs.calls[:3]] == [("eh", "my-law"), (None, None),
                                               ("eh", "zero force demand")]
    assert isinstance(runs.calls[2][0], checks.Passive)
    assert all(study is cfg.study for study in runs.studies)
    names = [r.name for r in rows]
    assert names == [f"constraints.{s}.{k}" for s in ("bump", "iso-C")
                     for k in ("stroke", "tyre_load", "force", "pressure_margin")]
    assert rows[0].figure == 0.05 and rows[4].figure == 0.06
    # road holding on the bump against 1.1 x passive's unloading (1.0): 0.9 passes
    assert rows[1].passed and rows[1].figure == 0.9 and "1.1" in rows[1].limit
    assert "zero force demand: 1.3" in rows[1].detail
    assert rows[5].figure == 0.2  # ISO-C: the RMS ratio
    expected = (checks.constraint_results({**LAW}, cfg.params, "bump", st, PASSIVE, ZERO)
                + checks.constraint_results({**LAW, "max_stroke": 0.06}, cfg.params, "iso-C",
                                            st, PASSIVE, ZERO))
    assert rows == expected


def test_a_diverged_run_is_its_own_row_and_the_other_road_still_runs(monkeypatch) -> None:
    message = "x" * 250 + " state 3 ran away at t = 1.2 s" + "y" * 100
    runs = _Runs(monkeypatch, {"bump": message})
    rows = checks._constraint_checks(_cfg(), CheckSettings(), False, "ctl", "lbl")
    assert rows[0] == CheckResult("constraints.bump.run", False, "diverged", "a finite run",
                                  message[:300])
    assert [r.name for r in rows[1:]] == [f"constraints.iso-C.{k}" for k in
                                          ("stroke", "tyre_load", "force", "pressure_margin")]
    assert [c[1] for c in runs.calls] == ["bump", "iso-C", "iso-C", "iso-C"]


# --------------------------------------------------------------------------------------------
# internal_dynamics, internal_dynamics.eh, integrator.rk4
# --------------------------------------------------------------------------------------------


def _modes(worst: float, stable: bool = True, freq: float = 11.7, n_bad: int = 0,
           z_max: float = 0.99987):
    return SimpleNamespace(worst_mode=(freq, worst), worst_damping=worst, stable=stable,
                           poorly_damped=lambda: [0.0] * n_bad,
                           sampled_eigenvalues_z=np.array([0.5, -z_max, 0.1j]))


@pytest.mark.parametrize(("worst", "stable", "passed"), [
    (0.15, True, True), (0.1, True, True), (0.0999, True, False), (0.3, False, False)])
def test_modes_row_decides_on_the_worst_damping_and_stability(monkeypatch, worst, stable,
                                                             passed) -> None:
    seen = []

    def modes(law, car, *, sample_time, threshold, warn):
        seen.append((law, type(car).__name__, sample_time, threshold, warn))
        return _modes(worst, stable, n_bad=3)

    monkeypatch.setattr(checks, "closed_loop_modes", modes)
    cfg = dataclasses.replace(_cfg(), study=dataclasses.replace(_cfg().study,
                                                                control_dt=0.002))
    law = object()
    dm = SimpleNamespace(extended=False, fullcar=SimpleNamespace(law=law))
    row = checks._modes_check(dm, cfg, CheckSettings(min_damping=0.1))
    assert row == CheckResult(
        "internal_dynamics", passed, worst, ">= 0.1",
        f"worst mode 11.7 Hz, zeta = {worst:.3g} (continuous and sampled at 0.002 s); "
        "3 distinct modes below 0.1")
    assert seen == [(law, "FullCar", 0.002, 0.1, False)]
    # a force-rate design is analysed with its force integrator: the nominal block
    block = object()
    ext = SimpleNamespace(extended=True, fullcar=SimpleNamespace(law=law),
                          controller=SimpleNamespace(nominal_block=lambda: block))
    checks._modes_check(ext, cfg, CheckSettings(min_damping=0.1))
    assert seen[-1][0] is block


@pytest.mark.parametrize(("worst", "stable", "passed"), [
    (0.3, True, True), (0.25, True, True), (0.2499, True, False), (0.4, False, False)])
def test_eh_modes_row_decides_and_words_its_figure(monkeypatch, worst, stable,
                                                   passed) -> None:
    seen = []

    def modes(loop, plant, *, sample_time, threshold, warn):
        seen.append((loop, plant.kind, sample_time, threshold, warn))
        return _modes(worst, stable, freq=11.54, n_bad=2, z_max=0.99987)

    def for_plant(outer, plant, feedback):
        seen.append(("for_plant", outer, plant.kind, type(feedback).__name__))
        return "loop"

    monkeypatch.setattr(checks, "closed_loop_modes", modes)
    monkeypatch.setattr(checks, "for_plant", for_plant)
    cfg = _cfg()
    st = CheckSettings(min_damping=0.25)
    outer = object()
    row = checks._eh_modes_check(cfg, outer, st, what="my law")
    assert row == CheckResult(
        "internal_dynamics.eh", passed, worst, ">= 0.25",
        f"EH plant + force loop + my law, sampled at 0.001 s: worst mode 11.54 Hz, zeta = "
        f"{worst:.3g}; 2 distinct modes below 0.25; max |z| = 0.9999")
    assert seen[0][:3] == ("for_plant", outer, "eh")
    assert seen[1] == ("loop", "eh", 0.001, 0.25, False)
    # the default words, and the PI force loop of [study] force_loop = "pi"
    pi = dataclasses.replace(cfg, study=dataclasses.replace(cfg.study, force_loop="pi"))
    assert "+ nominal law, sampled" in checks._eh_modes_check(pi, outer, st).detail
    assert seen[-2][3] == "PIForceLoop"


def test_eh_modes_row_takes_a_composed_loop_as_it_is_and_reports_errors(monkeypatch,
                                                                       force_design) -> None:
    _, _, dm = force_design
    block = dm.fullcar.law.block(0.001, saturated=False)
    seen = []

    def modes(loop, plant, *, sample_time, threshold, warn):
        seen.append(loop)
        return _modes(0.5)

    monkeypatch.setattr(checks, "closed_loop_modes", modes)
    assert checks._eh_modes_check(_cfg(), block, CheckSettings()).passed
    assert seen == [block]
    for exc in (DesignError("the law is not finite at the origin"),
                ParameterError("a force law given for an EH plant")):
        def raising(*args, exc=exc, **kwargs):
            raise exc
        monkeypatch.setattr(checks, "closed_loop_modes", raising)
        assert checks._eh_modes_check(_cfg(), block, CheckSettings(min_damping=0.2)) == \
            CheckResult("internal_dynamics.eh", False, "error", ">= 0.2", str(exc))


def _zeta(lam: np.ndarray) -> np.ndarray:
    mag = np.abs(lam)
    return np.where(mag > 1e-9, -lam.real / np.where(mag > 1e-9, mag, 1.0), 0.0)


def test_design_loop_modes_figure_by_scipy_zoh(force_design) -> None:
    """The force-level design's worst ζ by a second route: the car and the law linearised by
    CasADi here, the continuous loop's eigenvalues by numpy and the sampled loop's by
    scipy's ZOH (``cont2discrete``), mapped back by log(z)/Δt; the row linearises and
    discretises in ehas.solvers.modes instead."""
    cfg, st, dm = force_design
    car = FullCar(cfg.params.vehicle)
    law = dm.fullcar.law
    x, u, q = ca.SX.sym("x", 14), ca.SX.sym("u", 4), ca.SX.sym("q", 4)
    rhs = car.rhs(x, u, q)
    A = np.asarray(ca.Function("a", [x, u, q], [ca.jacobian(rhs, x)])(0, 0, 0))
    B = np.asarray(ca.Function("b", [x, u, q], [ca.jacobian(rhs, u)])(0, 0, 0))
    force = law.law_unsaturated(x, ca.DM.zeros(law.n_w), ca.DM.zeros(4))
    K = np.asarray(ca.Function("k", [x], [ca.jacobian(force, x)])(0))
    dt = cfg.study.control_dt
    cont = np.linalg.eigvals(A + B @ K)
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(14), np.zeros((14, 4))), dt, method="zoh")
    z = np.linalg.eigvals(Ad + Bd @ K).astype(complex)
    sampled = (np.log(np.abs(z)) + 1j * np.angle(z)) / dt
    worst = float(min(_zeta(cont).min(), _zeta(sampled).min()))
    row = checks._modes_check(dm, cfg, st)
    # two routes to the same eigenvalues (eig of A + BK; a matrix exponential by scipy and
    # by ehas): 1e-8 absolute in ζ leaves room for round-off of the 14x14 eigenproblems
    assert row.passed and row.figure == pytest.approx(worst, abs=1e-8)
    assert 0.1 <= worst < 0.5
    bad = checks._modes_check(dm, cfg, dataclasses.replace(st, min_damping=worst + 1e-6))
    assert not bad.passed and bad.figure == row.figure


def _rk4_amplification(z: complex) -> float:
    return abs(1 + z + z ** 2 / 2 + z ** 3 / 6 + z ** 4 / 24)


def test_rk4_row_margin_is_on_the_boundary_of_rk4s_region() -> None:
    cfg = _cfg()
    row = checks._rk4_check(cfg)
    assert row.name == "integrator.rk4" and row.passed and row.limit == ">= 1"
    assert row.figure > 1.0
    assert row.detail.startswith("max stable plant_dt / plant_dt; fastest-limiting mode")
    h_max = float(row.figure) * cfg.study.plant_dt
    # the EH plant at rest, linearised here: at h_max one decaying mode sits on |R(λh)| = 1
    # (R the RK4 polynomial) and no mode is outside; 1e-6 covers the boundary's bisection
    plant = Plant(cfg.params, "eh")
    xs = ca.MX.sym("x", plant.n_states)
    f = plant.dynamics()
    jac = ca.Function("j", [xs], [ca.jacobian(f(xs, np.zeros(plant.n_inputs),
                                                np.zeros(plant.n_road)), xs)])
    lam = np.linalg.eigvals(np.asarray(jac(np.asarray(plant.equilibrium(), float))))
    decaying = lam[lam.real < -1e-9]
    amp = np.array([_rk4_amplification(v * h_max) for v in decaying])
    assert np.max(amp) == pytest.approx(1.0, abs=1e-6)
    assert all(_rk4_amplification(v * 0.999 * h_max) <= 1.0 for v in decaying)
    # a step 1 % beyond it fails with the figure 1/1.01 (StudyConfig refuses such a step,
    # so the row is given the two fields it reads)
    beyond = SimpleNamespace(study=SimpleNamespace(params=cfg.params, plant_dt=1.01 * h_max))
    bad = checks._rk4_check(beyond)
    assert not bad.passed and bad.figure == pytest.approx(1 / 1.01, rel=1e-9)


# --------------------------------------------------------------------------------------------
# lmi.robust_margin: the vertices, the bisection's figure, the interior test
# --------------------------------------------------------------------------------------------

S_SCALAR = 1.35
"""The scalar family a = −1 + (f_spring − 1)/(0.2 S) (:class:`_Family`): every vertex stable
iff s < S, and a scalar loop has a Lyapunov function (common or parameter-dependent) iff it
is stable."""
S_COMMON_OSC = 0.484123 / 0.4
"""The oscillator ẍ = −k x − 0.5 ẋ, k = 1 ± 0.4 s: a common quadratic Lyapunov function of the
two vertices iff 0.4 s < √(1 − (1 − c²/2)²) = 0.484123 (Shorten and Narendra; the same
family in tests/design/test_check_anchors.py); a parameter-dependent one up to the
stability limit k > 0, s < 2.5."""


def _stable(a: np.ndarray) -> bool:
    return bool(np.max(np.linalg.eigvals(a).real) < 0.0)


class _Family:
    """closed_loop_matrix replaced by a family given in the spring factor, every call
    recorded with its factors; and the SDP solvers' verdicts replaced by the closed-form
    answers of these families (a solve of the 16-vertex parameter-dependent LMI takes
    seconds, the whole bisection a minute on a loaded machine): a scalar loop has a
    Lyapunov function iff every vertex is stable (P = 1); the oscillator has a common one
    iff both vertices are stable and A₁A₂ has no negative real eigenvalue (Shorten and
    Narendra), and a parameter-dependent one iff every vertex is stable, P(σ) = [[k(σ) + εc,
    ε], [ε, 1]] with ε = c/2 (the certificate of test_check_anchors.py), affine in σ_spring.
    The bisection itself (robust_lmi_margin) is the real one."""

    def __init__(self, monkeypatch, kind: str, interior_unstable: bool = False,
                 margin: float = S_SCALAR) -> None:
        self.kind, self.interior_unstable, self.margin = kind, interior_unstable, margin
        self.factors: list[dict[str, float]] = []
        self.solves: list[tuple[str, int, str]] = []
        monkeypatch.setattr(lyap, "closed_loop_matrix", self.matrix)
        monkeypatch.setattr(lyap, "common_lyapunov", self.common)
        monkeypatch.setattr(lyap, "parameter_dependent_lyapunov", self.dependent)

    def matrix(self, law, plant):
        assert law is LMI_LAW or law.nominal.n_x == 2  # the design's law is linearised
        f = plant[1]
        self.factors.append(f)
        x = (f["spring"] - 1.0) / 0.2  # σ s in [−s, s]
        if self.kind == "scalar":
            on_vertex = all(math.isclose(abs(f[k] - 1.0), abs(f["spring"] - 1.0) / 0.2 * r)
                            for k, r in zip(KEYS, (0.3, 0.2, 0.2, 0.2), strict=True))
            a = -1.0 + x / self.margin
            if self.interior_unstable and not on_vertex:
                a = 1.0
            return np.array([[a]])
        return np.array([[0.0, 1.0], [-(1.0 + 0.4 * x), -0.5]])

    def common(self, mats, *, margin=0.0, solver="CLARABEL"):
        self.solves.append(("common", len(mats), solver))
        ok = all(_stable(a) for a in mats)
        if ok and self.kind != "scalar":
            ev = np.linalg.eigvals(mats[0] @ mats[-1])
            ok = not any(abs(v.imag) < 1e-12 and v.real < 0 for v in ev)
        return ok, (np.eye(mats[0].shape[0]) if ok else None), {}

    def dependent(self, mats, *, solver="CLARABEL"):
        self.solves.append(("dependent", len(mats), solver))
        ok = all(_stable(a) for a in mats)
        t_opt = max(float(np.max(np.linalg.eigvals(a).real)) for a in mats)
        info = {"status": "optimal" if ok else "infeasible", "t_opt": t_opt}
        if not ok:
            return False, None, info
        if self.kind == "scalar":
            return True, [np.eye(1)] + [np.zeros((1, 1))] * 4, info
        s = abs(float(mats[-1][1, 0]) + 1.0) / 0.4  # k = 1 + 0.4 s at the last vertex
        eps, c = 0.25, 0.5
        p0 = np.array([[1.0 + eps * c, eps], [eps, 1.0]])
        parts = [p0, np.zeros((2, 2)), np.zeros((2, 2)), np.diag([0.4 * s, 0.0]),
                 np.zeros((2, 2))]
        return True, parts, info


LMI_LAW = SimpleNamespace(nominal=SimpleNamespace(n_x=1))


def _lmi_design(n_x: int = 1, extended: bool = False):
    law = LMI_LAW if n_x == 1 else SimpleNamespace(nominal=SimpleNamespace(n_x=n_x))
    return SimpleNamespace(law=law, extended=extended, plant=_design_plant)


def _in_box(f: dict[str, float], s: float) -> bool:
    return all(abs(f[k] - 1.0) <= s * r + 1e-12
               for k, r in zip(KEYS, (0.3, 0.2, 0.2, 0.2), strict=True))


LMI_SETTINGS = CheckSettings(lmi_s_max=2.0, lmi_tol=0.1, lmi_interior_samples=5)


def _interior(worst_l: str, worst_p: str) -> str:
    """The interior test's words at the five points of LMI_SETTINGS."""
    return (f"at 5 random points inside it, with A from the model: max eig(A'P + PA) = "
            f"{worst_l} ||P|| ||A||, min eig(P) = {worst_p} ||P||")


def test_lmi_row_of_a_scalar_family_is_the_bisection_below_its_margin(monkeypatch) -> None:
    fam = _Family(monkeypatch, "scalar")
    row = checks._lmi_check(_lmi_design(), _cfg(), LMI_SETTINGS, False)
    # the bisection tests 1 (feasible), 2, 1.5 (not), 1.25 (feasible), 1.375 (not), 1.3125
    # (feasible) and stops at a bracket of 0.0625 < 0.1: the figure 1.3125 < S = 1.35
    assert row == CheckResult(
        "lmi.robust_margin", True, 1.3125, ">= 1",
        "parameter-dependent Lyapunov function up to s = 1.31 (bisection over [0, 2], "
        "resolution 0.1, 6 LMI solves); s = 1 is the design box; a common quadratic one "
        "(which would also cover parameters varying in time) only up to s = 1.31; "
        + _interior("-2", "1"))
    # the vertices of each solve are those of the box at its scale, 16 per solve; the five
    # interior points lie inside the certified box and are not its vertices
    scales = (1.0, 2.0, 1.5, 1.25, 1.375, 1.3125)
    vertex_calls = fam.factors[:-5]
    assert len(vertex_calls) == 16 * 2 * len(scales)
    assert vertex_calls[:16] == _vertices(1.0) and vertex_calls[16:32] == _vertices(2.0)
    assert vertex_calls[80:96] == _vertices(1.3125)
    interior = fam.factors[-5:]
    assert all(_in_box(f, 1.3125) for f in interior)
    assert len({tuple(f.values()) for f in interior}) == 5
    assert all(not _in_box(f, 1.3125 * 0.999) for f in vertex_calls[80:96])
    # the parameter-dependent bisection, then the common one, both by CLARABEL
    assert fam.solves == [("dependent", 16, "CLARABEL")] * 6 + [("common", 16, "CLARABEL")] * 6


def test_lmi_row_fails_when_the_certificate_breaks_inside_the_box(monkeypatch) -> None:
    _Family(monkeypatch, "scalar", interior_unstable=True)
    row = checks._lmi_check(_lmi_design(), _cfg(), LMI_SETTINGS, True)
    assert not row.passed and row.figure == 1.0
    assert row.detail.endswith(_interior("2", "1"))
    # a P(σ) that is not positive definite inside the box fails as well
    _Family(monkeypatch, "scalar")
    at = lyap.lyapunov_matrix_at
    monkeypatch.setattr(lyap, "lyapunov_matrix_at", lambda parts, sigma: -at(parts, sigma))
    row = checks._lmi_check(_lmi_design(), _cfg(), LMI_SETTINGS, True)
    assert not row.passed and row.detail.endswith("min eig(P) = -1 ||P||")


@pytest.mark.parametrize(("interior", "worst_l", "passed"), [
    (np.array([[0.0, 1.0], [-1.0, 0.0]]), 0.0, False),  # lossless: V̇ = 0, no strict decrease
    (np.diag([0.1, -1.0]), 0.2, False),                  # λ(2A)/‖A‖ = 0.2 with P = I
    (np.diag([-0.1, -1.0]), -0.2, True)])
def test_interior_test_is_strict_at_zero(monkeypatch, interior, worst_l, passed) -> None:
    """P = I (the solver's answer replaced) and A(θ) stable at the 16 vertices but given at
    the interior points: the row needs max eig(AᵀP + PA) < 0 there, strictly."""
    vertices = [tuple(v.values()) for v in _vertices(1.0)]
    monkeypatch.setattr(lyap, "closed_loop_matrix", lambda law, plant: (
        -np.eye(2) if tuple(plant[1].values()) in vertices else interior))
    monkeypatch.setattr(lyap, "parameter_dependent_lyapunov", lambda mats, *, solver: (
        True, [np.eye(2)] + [np.zeros((2, 2))] * 4, {"status": "optimal", "t_opt": -1.0}))
    row = checks._lmi_check(_lmi_design(2), _cfg(), LMI_SETTINGS, True)
    assert row.passed is passed
    assert row.detail.endswith(_interior(f"{worst_l:.3g}", "1"))


def test_lmi_row_quick_solves_the_design_box_only(monkeypatch) -> None:
    fam = _Family(monkeypatch, "scalar")
    row = checks._lmi_check(_lmi_design(), _cfg(), LMI_SETTINGS, True)
    # the stand-in's t* is the largest vertex eigenvalue: −1 + 1/1.35 = −0.259
    assert row == CheckResult(
        "lmi.robust_margin", True, 1.0, ">= 1",
        "quick: design box only (s = 1): parameter-dependent Lyapunov function optimal, "
        "t* = -0.259 (feasible iff < -1e-7); " + _interior("-2", "1"))
    assert fam.solves == [("dependent", 16, "CLARABEL")]
    assert fam.factors[:16] == _vertices(1.0) and len(fam.factors) == 21
    assert all(_in_box(f, 1.0) for f in fam.factors[16:])


def test_lmi_row_without_a_certificate_fails_and_skips_the_interior(monkeypatch) -> None:
    fam = _Family(monkeypatch, "scalar", margin=0.9)
    row = checks._lmi_check(_lmi_design(), _cfg(), LMI_SETTINGS, True)
    assert not row.passed and row.figure == 0.0 and row.limit == ">= 1"
    assert row.detail.startswith("quick: design box only (s = 1): parameter-dependent "
                                 "Lyapunov function") and "random points" not in row.detail
    assert len(fam.factors) == 16  # no interior test
    # the bisection: 1, 2 and 0 (feasible), 0.5, 0.75, 0.875 (feasible), 0.9375: 0.875
    row = checks._lmi_check(_lmi_design(), _cfg(), LMI_SETTINGS, False)
    assert not row.passed and row.figure == 0.875
    assert "up to s = 0.875 (bisection over [0, 2], resolution 0.1, 7 LMI solves)" in row.detail
    # a certificate of the nominal loop only (S = 0.05: 1, 2 not, 0 feasible, 0.5 ... 0.0625
    # not): the figure 0 and no interior test, though the bisection returns a P
    fam = _Family(monkeypatch, "scalar", margin=0.05)
    row = checks._lmi_check(_lmi_design(), _cfg(), LMI_SETTINGS, False)
    assert not row.passed and row.figure == 0.0 and "random points" not in row.detail
    assert len(fam.factors) == 16 * (7 + 7)


def test_lmi_row_of_the_oscillator_tells_the_two_certificates_apart(monkeypatch) -> None:
    fam = _Family(monkeypatch, "oscillator")
    row = checks._lmi_check(_lmi_design(2), _cfg(), LMI_SETTINGS, False)
    # parameter-dependent: feasible at s_max = 2 (k >= 0.2 > 0), two solves; common: the
    # bisection 1, 2, 1.5, 1.25 (not), 1.125, 1.1875 (feasible) below S = 1.2103
    assert row.passed and row.figure == 2.0
    assert row.detail.startswith(
        "parameter-dependent Lyapunov function up to s = 2 (bisection over [0, 2], resolution "
        "0.1, 2 LMI solves); s = 1 is the design box; a common quadratic one (which would "
        "also cover parameters varying in time) only up to s = 1.19; at 5 random points")
    assert 1.1875 < S_COMMON_OSC < 1.25
    # the interior test at the certificate P(σ) = [[k + εc, ε], [ε, 1]], k = 1 + 2 (f − 1),
    # with A from the family at each point (the runner's P(σ) is built from the box
    # coordinates, here from k directly): its two figures to the three digits printed
    interior = fam.factors[-5:]
    worst_l, worst_p = -math.inf, math.inf
    for f in interior:
        k = 1.0 + 2.0 * (f["spring"] - 1.0)
        a = np.array([[0.0, 1.0], [-k, -0.5]])
        p = np.array([[k + 0.125, 0.25], [0.25, 1.0]])
        norm_p = np.linalg.norm(p, 2)
        worst_l = max(worst_l, np.max(np.linalg.eigvalsh(a.T @ p + p @ a))
                      / (norm_p * np.linalg.norm(a, 2)))
        worst_p = min(worst_p, np.min(np.linalg.eigvalsh(p)) / norm_p)
    assert worst_l < 0 < worst_p
    assert row.detail.endswith(_interior(f"{worst_l:.3g}", f"{worst_p:.3g}"))


def test_interior_points_are_the_draws_of_their_own_seed(monkeypatch) -> None:
    """The interior points are 1 + s r (2u − 1) per parameter with u from
    ``default_rng(seed + 2)``: a stream of their own, not the residual fit's (seed) nor its
    check's (seed + 1)."""
    fam = _Family(monkeypatch, "scalar")
    st = dataclasses.replace(LMI_SETTINGS, seed=7)
    checks._lmi_check(_lmi_design(), _cfg(), st, True)
    rng = np.random.default_rng(9)
    want = [{k: 1.0 + 1.0 * r * (2.0 * rng.random() - 1.0)
             for k, r in zip(KEYS, (0.3, 0.2, 0.2, 0.2), strict=True)} for _ in range(5)]
    assert fam.factors[16:] == want


def test_lmi_row_of_a_force_rate_design_scales_the_forces_and_uses_scs(monkeypatch) -> None:
    """A force-rate design's held forces (states 14 on) are expressed in kN: the solver sees
    S A S⁻¹ with S = diag(1 ×14, 1e-3), and SCS solves it."""
    n = 15
    a = -np.eye(n)
    a[14, 0] = 1000.0  # a force [N] driven by z [m]
    a[0, 14] = 5e-4
    scaled = a.copy()
    scaled[14, 0], scaled[0, 14] = 1.0, 0.5
    monkeypatch.setattr(lyap, "closed_loop_matrix", lambda law, plant: a)
    seen = []

    def pd(mats, *, solver):
        seen.append(("pd", solver, [m.copy() for m in mats]))
        return True, [np.eye(n)] + [np.zeros((n, n))] * 4, {"status": "optimal",
                                                             "t_opt": -0.5}

    monkeypatch.setattr(lyap, "parameter_dependent_lyapunov", pd)
    row = checks._lmi_check(_lmi_design(n, extended=True), _cfg(), LMI_SETTINGS, True)
    assert seen[0][1] == "SCS" and len(seen[0][2]) == 16
    for m in seen[0][2]:
        np.testing.assert_allclose(m, scaled, rtol=1e-15)
    worst = float(np.max(np.linalg.eigvalsh(scaled + scaled.T))) / float(
        np.linalg.norm(scaled, 2))
    assert row.passed and row.detail == (
        "quick: design box only (s = 1): parameter-dependent Lyapunov function optimal, "
        "t* = -0.5 (feasible iff < -1e-7); " + _interior(f"{worst:.3g}", "1"))
    # the full row: the parameter-dependent bisection with SCS, then the common one, also
    # with SCS (the scalar family above: both with CLARABEL)
    calls = []

    def margin(verts, *, s_max, tol, method="common", solver="CLARABEL"):
        calls.append((method, solver, s_max, tol))
        return lyap.RobustMargin(2.0 if method != "common" else 0.5, True, s_max, tol,
                                 [np.eye(n)] + [np.zeros((n, n))] * 4, 2, method)

    monkeypatch.setattr(lyap, "robust_lmi_margin", margin)
    row = checks._lmi_check(_lmi_design(n, extended=True), _cfg(), dataclasses.replace(
        LMI_SETTINGS, lmi_s_max=2.5, lmi_tol=0.05), False)
    assert calls[0] == ("parameter-dependent", "SCS", 2.5, 0.05)
    assert calls[1] == ("common", "SCS", 2.5, 0.05)
    assert row.passed and row.figure == 2.0 and "only up to s = 0.5;" in row.detail


# --------------------------------------------------------------------------------------------
# run_checks: rows in order, stages, gates, the derivation row
# --------------------------------------------------------------------------------------------


class _StubLaw:
    """What the runner reads of a derived law."""

    def __init__(self, degrees=(1, 2, 3), hurwitz=True) -> None:
        self.relative_degrees, self.hurwitz = degrees, hurwitz
        self.n_operations, self.n_outputs = 1234, 3


class _Runner:
    """Every row function of run_checks replaced by one that returns a row named after
    it and records its arguments."""

    def __init__(self, monkeypatch, *, degrees=(1, 2, 3), hurwitz=True, rk4=True,
                 derivation_error=None) -> None:
        self.calls: list[tuple] = []
        law = _StubLaw(degrees, hurwitz)
        self.dm = SimpleNamespace(
            fullcar=SimpleNamespace(law=law, derivation_time=0.256),
            law=SimpleNamespace(), nominal="nominal-controller",
            controller=SimpleNamespace(force_law=lambda: "force-law"),
            plant=lambda params: ("design plant", params))

        def build(cfg, st):
            self.calls.append(("build", cfg, st))
            if derivation_error is not None:
                raise derivation_error
            return self.dm

        def row(name, passed=True):
            return CheckResult(name, passed, 1.0, "", "")

        def rec(name, result):
            def f(*args):
                self.calls.append((name, *args))
                return result
            return f

        monkeypatch.setattr(checks, "build_design", build)
        monkeypatch.setattr(checks, "_degrees_check", rec("degrees", row("relative_degrees")))
        monkeypatch.setattr(checks, "_decoupling_checks", rec(
            "decoupling", [row("decoupling.rank"), row("decoupling.condition")]))
        monkeypatch.setattr(checks, "_hurwitz_check", rec("hurwitz", row("hurwitz")))
        monkeypatch.setattr(checks, "_modes_check", rec("modes", row("internal_dynamics")))
        monkeypatch.setattr(checks, "_eh_modes_check", rec("eh", row("internal_dynamics.eh")))
        monkeypatch.setattr(checks, "_rk4_check", rec("rk4", row("integrator.rk4", rk4)))
        monkeypatch.setattr(checks, "_lyapunov_checks", rec(
            "lyapunov", [row("lyapunov.constants"), row("lyapunov.trajectory.nominal")]))
        monkeypatch.setattr(lyap, "sampled_data_check", rec("sampled", row("sampled_data")))
        monkeypatch.setattr(checks, "_lmi_check", rec("lmi", row("lmi.robust_margin")))
        monkeypatch.setattr(checks, "_constraint_checks", rec(
            "constraints", [row("constraints.bump.stroke")]))
        monkeypatch.setattr(checks, "fault_checks", rec("faults", [row("fault.x")]))
        monkeypatch.setattr(checks, "_controller_checks", rec("controller", [row("other")]))

    def codegen(self, law, st):
        self.calls.append(("codegen", law, st))
        return CheckResult("codegen", True, 0.0, "", "")

    def called(self, name):
        return [c for c in self.calls if c[0] == name]


ALL_ROWS = ["derivation", "relative_degrees", "decoupling.rank", "decoupling.condition",
            "hurwitz", "internal_dynamics", "internal_dynamics.eh", "integrator.rk4",
            "lyapunov.constants", "lyapunov.trajectory.nominal", "sampled_data",
            "lmi.robust_margin", "constraints.bump.stroke", "fault.x", "codegen"]


def _progress():
    stream = io.StringIO()
    return Progress(True, stream, bar=False), stream


def test_run_checks_rows_and_stages_in_order(monkeypatch) -> None:
    runner = _Runner(monkeypatch)
    cfg = _cfg()
    assert cfg.robust and cfg.check_faults  # the default: robust law, faults checked
    st = CheckSettings(n_samples=11)
    bar, stream = _progress()
    rows = checks.run_checks(cfg, settings=st, codegen_check=runner.codegen, progress=bar)
    assert [r.name for r in rows] == ALL_ROWS
    assert rows[0] == CheckResult("derivation", True, 1234.0, "a law",
                                  "SimpleNamespace, 3 outputs, 1234 operations, derived in "
                                  "0.26 s")
    lines = stream.getvalue().splitlines()
    assert lines[0] == "check: 9 stages"
    assert [ln.split(" …")[0] for ln in lines[1:]] == [
        "stage derivation", "stage degrees, decoupling, modes", "stage modes of the EH loop",
        "stage Lyapunov bounds", "stage sampled-data stability", "stage robust LMI margin",
        "stage constraint runs (bump, ISO-C)",
        f"stage fault runs ({len(cfg.check_faults)} single faults)", "stage generated C"]
    dm = runner.dm
    assert runner.called("build") == [("build", cfg, st)]
    assert runner.called("degrees") == [("degrees", cfg, dm)]
    assert runner.called("decoupling") == [("decoupling", dm, st)]
    assert runner.called("hurwitz") == [("hurwitz", cfg, dm)]
    assert runner.called("modes") == [("modes", dm, cfg, st)]
    assert runner.called("eh") == [("eh", cfg, "nominal-controller", st)]
    assert runner.called("rk4") == [("rk4", cfg)]
    assert runner.called("lyapunov") == [("lyapunov", dm, cfg, st)]
    assert runner.called("sampled") == [("sampled", dm.law, ("design plant", cfg.params),
                                         cfg.study.control_dt)]
    assert runner.called("lmi") == [("lmi", dm, cfg, st, False)]
    assert runner.called("constraints") == [("constraints", cfg, st, False, dm.controller,
                                             "rmpc")]
    assert runner.called("faults") == [("faults", cfg, st, dm.controller, "rmpc")]
    assert runner.called("codegen") == [("codegen", "force-law", st)]
    assert runner.called("controller") == []


def test_run_checks_without_runs_faults_or_codegen(monkeypatch) -> None:
    runner = _Runner(monkeypatch)
    cfg = dataclasses.replace(_cfg(), check_faults=())
    bar, stream = _progress()
    rows = checks.run_checks(cfg, codegen_check=None, progress=bar, robust=False)
    assert [r.name for r in rows] == [n for n in ALL_ROWS if n not in ("fault.x", "codegen")]
    assert stream.getvalue().splitlines()[0] == "check: 7 stages"
    assert runner.called("faults") == [] and runner.called("codegen") == []
    # the nominal law's name, and the settings of the configuration (full, not quick)
    st = cfg.check_settings(quick=False)
    assert runner.called("constraints") == [("constraints", dataclasses.replace(
        cfg, robust=False), st, False, runner.dm.controller, "rmpc-nominal")]
    runner = _Runner(monkeypatch)
    bar, stream = _progress()
    rows = checks.run_checks(cfg, codegen_check=None, include_runs=False, progress=bar,
                             quick=True)
    assert [r.name for r in rows] == ALL_ROWS[:12]
    assert stream.getvalue().splitlines()[0] == "check: 6 stages"
    assert runner.called("constraints") == [] and runner.called("faults") == []
    st = cfg.check_settings(quick=True)
    assert runner.called("lmi") == [("lmi", runner.dm, cfg, st, True)]
    # include_runs without faults, with codegen: 6 + 1 + 1 stages
    runner = _Runner(monkeypatch)
    bar, stream = _progress()
    checks.run_checks(cfg, codegen_check=runner.codegen, progress=bar, quick=True)
    assert stream.getvalue().splitlines()[0] == "check: 8 stages"
    assert runner.called("constraints")[0][3] is True  # quick passed on


def test_run_checks_is_silent_by_default_and_closes_its_bar(monkeypatch, capsys) -> None:
    runner = _Runner(monkeypatch)
    checks.run_checks(_cfg(), codegen_check=None)
    assert capsys.readouterr() == ("", "")
    for error in (None, DesignError("singular")):
        runner = _Runner(monkeypatch, derivation_error=error)
        stream = io.StringIO()
        bar = Progress(True, stream, bar=True)
        checks.run_checks(_cfg(), codegen_check=runner.codegen, progress=bar)
        assert bar._tqdm is None  # closed (a live bar would be left open on the terminal)
        assert "check" in stream.getvalue()


def test_run_checks_skips_the_runs_when_rk4_is_unstable(monkeypatch) -> None:
    runner = _Runner(monkeypatch, rk4=False)
    rows = checks.run_checks(_cfg(), codegen_check=runner.codegen)
    names = [r.name for r in rows]
    assert names == [*ALL_ROWS[:12], "constraints", "codegen"]
    assert rows[12] == checks._runs_skipped()
    assert runner.called("constraints") == [] and runner.called("faults") == []


@pytest.mark.parametrize(("degrees", "hurwitz", "gated"), [
    ((1, 2, 3), True, False), ((1, 1, 1), True, False), ((2, 0, 2), True, True),
    ((1, 2, 3), False, True)])
def test_run_checks_lyapunov_rows_need_hurwitz_errors_and_degrees_of_one(
        monkeypatch, degrees, hurwitz, gated) -> None:
    runner = _Runner(monkeypatch, degrees=degrees, hurwitz=hurwitz)
    rows = checks.run_checks(_cfg(), codegen_check=None, include_runs=False)
    if not gated:
        assert len(runner.called("lyapunov")) == 1
        return
    assert runner.called("lyapunov") == []
    assert rows[8] == CheckResult("lyapunov.constants", False, "n/a", "c1 > 0",
                                  "needs Hurwitz error dynamics and rho_i >= 1 for every output")
    assert [r.name for r in rows[9:]] == ["sampled_data", "lmi.robust_margin"]


def test_run_checks_reports_a_failed_derivation_alone(monkeypatch) -> None:
    for exc in (DesignError("G(x) is singular: condition number 1e18"),
                ParameterError("design.outputs: got 'x'")):
        runner = _Runner(monkeypatch, derivation_error=exc)
        bar, stream = _progress()
        rows = checks.run_checks(_cfg(), codegen_check=runner.codegen, progress=bar)
        assert rows == [CheckResult("derivation", False, "error", "a law", str(exc))]
        assert [c[0] for c in runner.calls] == ["build"]
        assert stream.getvalue().splitlines()[1] == "stage derivation … failed"


def test_run_checks_of_another_controller(monkeypatch) -> None:
    runner = _Runner(monkeypatch)
    cfg = _cfg()
    st = CheckSettings(n_samples=12)
    rows = checks.run_checks(cfg, controller="lqr", settings=st, quick=True,
                             codegen_check=runner.codegen, include_runs=False)
    assert [r.name for r in rows] == ["other"]
    assert runner.called("controller") == [("controller", cfg, "lqr", st, True,
                                            runner.codegen, False)]
    assert runner.called("build") == []
    # the configuration's [check] controller when none is given
    runner = _Runner(monkeypatch)
    named = dataclasses.replace(cfg, controller="skyhook")
    checks.run_checks(named, codegen_check=None)
    assert runner.called("controller")[0][2] == "skyhook"
    assert runner.called("controller")[0][3] == named.check_settings(quick=False)


# --------------------------------------------------------------------------------------------
# Another controller's rows (_controller_checks), the design model, the monitor's words
# --------------------------------------------------------------------------------------------


class _OtherController:
    """resolve_controller, build_controller and every row of _controller_checks replaced by
    recorders."""

    def __init__(self, monkeypatch, obj, *, exportable=True, rk4=True) -> None:
        self.calls: list[tuple] = []
        self.obj = obj

        def resolve(controller, study, *, plant, field):
            self.calls.append(("resolve", controller, study, plant, field))
            return obj, "eh-plant", "my-ctl"

        def build(o, study, *, plant, label, field):
            self.calls.append(("build", o, study, plant, label, field))
            return SimpleNamespace(exportable=exportable), None

        def rec(name, result):
            def f(*args, **kwargs):
                self.calls.append((name, *args, *sorted(kwargs.items())))
                return result
            return f

        monkeypatch.setattr(checks, "resolve_controller", resolve)
        monkeypatch.setattr(checks, "build_controller", build)
        monkeypatch.setattr(checks, "_eh_modes_check", rec(
            "eh", CheckResult("internal_dynamics.eh", True, 0.3, "", "")))
        monkeypatch.setattr(checks, "_rk4_check", rec(
            "rk4", CheckResult("integrator.rk4", rk4, 2.0, "", "")))
        monkeypatch.setattr(checks, "_constraint_checks", rec(
            "constraints", [CheckResult("constraints.bump.stroke", True, 0.01, "", "")]))
        monkeypatch.setattr(checks, "fault_checks", rec(
            "faults", [CheckResult("fault.x", True, 0.01, "", "")]))
        monkeypatch.setattr(checks, "mpc_codegen_check", rec(
            "mpc_codegen", CheckResult("codegen", True, 0.0, "", "mpc")))

    def codegen(self, law, st):
        self.calls.append(("codegen", law, st))
        return CheckResult("codegen", True, 0.0, "", "law")

    def called(self, name):
        return [c for c in self.calls if c[0] == name]


def _force_controller():
    return SimpleNamespace(name="f", sample_time=0.001, force_law=lambda: "force-law-fn",
                           initial_law_state=lambda: np.zeros(0))


def test_another_controller_with_a_force_law(monkeypatch) -> None:
    obj = _force_controller()
    rec = _OtherController(monkeypatch, obj)
    cfg, st = _cfg(), CheckSettings(n_samples=9)
    rows = checks._controller_checks(cfg, "lqr", st, True, rec.codegen, True)
    assert [r.name for r in rows] == ["controller", "internal_dynamics.eh", "integrator.rk4",
                                      "constraints.bump.stroke", "fault.x", "codegen"]
    assert rows[0] == CheckResult("controller", True, "my-ctl", "a controller",
                                  "SimpleNamespace on the EH plant: a CasADi law")
    assert rec.called("resolve") == [("resolve", "lqr", cfg.study, "eh", "check.controller")]
    assert rec.called("build") == [("build", obj, cfg.study, "eh", "my-ctl",
                                    "check.controller")]
    built = rec.called("eh")[0][2]
    assert rec.called("eh") == [("eh", cfg, built, st, ("what", "my-ctl"))]
    assert built.exportable
    assert rec.called("rk4") == [("rk4", cfg)]
    assert rec.called("constraints") == [("constraints", cfg, st, True, obj, "my-ctl")]
    assert rec.called("faults") == [("faults", cfg, st, obj, "my-ctl")]
    assert rec.called("codegen") == [("codegen", "force-law-fn", st)]
    # without runs, or with RK4 unstable: no runs (the skipped row), no codegen without hook
    rows = checks._controller_checks(cfg, "lqr", st, False, None, False)
    assert [r.name for r in rows] == ["controller", "internal_dynamics.eh", "integrator.rk4"]
    rec = _OtherController(monkeypatch, obj, rk4=False)
    rows = checks._controller_checks(cfg, "lqr", st, False, rec.codegen, True)
    assert rows[3] == checks._runs_skipped() and [r.name for r in rows][4:] == ["codegen"]
    assert rec.called("constraints") == [] and rec.called("faults") == []


def test_another_controller_without_a_casadi_law(monkeypatch) -> None:
    class PythonStep:
        pass

    rec = _OtherController(monkeypatch, PythonStep(), exportable=False)
    st = CheckSettings(min_damping=0.15)
    rows = checks._controller_checks(_cfg(), "x", st, False, rec.codegen, False)
    assert rows == [
        CheckResult("controller", True, "my-ctl", "a controller", "PythonStep on the EH plant: "
                    "a Python step (no CasADi law: not linearised, not exportable)"),
        CheckResult("internal_dynamics.eh", False, "n/a", ">= 0.15",
                    "my-ctl has no CasADi law to linearise (a Python-step controller)"),
        CheckResult("integrator.rk4", True, 2.0, "", "")]
    assert rec.called("eh") == [] and rec.called("codegen") == []


def test_another_controller_qp_mpc_exports_its_daqp_route(monkeypatch) -> None:
    obj = object.__new__(checks.QPMPCController)
    rec = _OtherController(monkeypatch, obj, exportable=False)
    cfg = _cfg()
    rows = checks._controller_checks(cfg, "qp-mpc", CheckSettings(), True, rec.codegen, False)
    assert rows[0].detail == ("QPMPCController on the EH plant: a QP-MPC (no CasADi law: not "
                              "linearised; its DAQP route is exported)")
    assert rows[-1].detail == "mpc"
    assert rec.called("mpc_codegen") == [("mpc_codegen", obj, "eh-plant", cfg.study, True)]
    assert rec.called("codegen") == []


def test_another_controller_as_a_force_block_exports_its_step(monkeypatch, force_design) -> None:
    _, _, dm = force_design
    law_block = dm.fullcar.law.block(0.001, saturated=False)  # its output: "command"
    assert law_block.output_names == ("command",)
    block = checks.CasadiBlock(law_block.step_function(), law_block.inputs, [
        dataclasses.replace(law_block.outputs[0], name="force")], 0.001)
    rec = _OtherController(monkeypatch, block)
    st = CheckSettings()
    checks._controller_checks(_cfg(), "b", st, False, rec.codegen, False)
    (_, law, got_st), = rec.called("codegen")
    assert isinstance(law, ca.Function) and got_st is st
    assert law.name() == block.step_function().name()
    assert law.size1_in(1) == 14 and law.size1_out(1) == 4
    # a block whose output is not a force has no generated-C row
    rec = _OtherController(monkeypatch, law_block)
    rows = checks._controller_checks(_cfg(), "b", st, False, rec.codegen, False)
    assert rec.called("codegen") == [] and rows[-1].name == "integrator.rk4"


def test_force_feedback_of_the_study() -> None:
    cfg = _cfg()
    pi = checks._force_feedback(dataclasses.replace(cfg.study, force_loop="pi"))
    assert type(pi).__name__ == "PIForceLoop" and pi.hydraulics == cfg.params.hydraulics
    study = dataclasses.replace(cfg.study, control_dt=0.002)
    fopid = checks._force_feedback(study)
    assert type(fopid).__name__ == "FOPID"
    assert fopid.settings == checks.default_force_fopid(cfg.params, dt=0.002).settings
    assert fopid.settings != checks.default_force_fopid(cfg.params, dt=0.001).settings


def test_monitor_words() -> None:
    assert checks.monitor_text([None] * 4, 0.4) == "valve fault monitor: no trip"
    assert checks.monitor_text([None, 0.4125, None, 0.5], 0.4) == (
        "valve fault monitor: FR to its safe state (valve cut off, bypass open) at 0.412 s, "
        "12 ms after the fault, RR to its safe state (valve cut off, bypass open) at 0.500 s, "
        "100 ms after the fault")
    assert checks.monitor_text([0.45, None, None, None], 0.4).startswith(
        "valve fault monitor: FL to its safe state")
    assert checks.monitor_text([None, None, 0.5, 0.6], 0.4).startswith(
        "valve fault monitor: RL to its safe state")


def test_build_design_regions_and_laws(force_design) -> None:
    cfg, st, dm = force_design
    half = np.array(st.region_half_widths)
    np.testing.assert_array_equal(dm.region[0], -half)
    np.testing.assert_array_equal(dm.region[1], half)
    assert dm.region[1].size == 18 and not dm.extended
    # the nominal law, road-blind (road unknown): the same law at p = 0
    assert type(dm.law).__name__ == "RMPCLaw" and dm.law is not dm.fullcar.law
    x = np.linspace(-0.01, 0.01, 14)
    w = np.zeros(dm.law.n_w)
    q = np.array([0.02, -0.01, 0.0, 0.01])
    np.testing.assert_array_equal(np.asarray(dm.law.law(x, w, q)),
                                  np.asarray(dm.fullcar.law.law(x, w, np.zeros(4))))
    assert dm.controller.sample_time == cfg.study.control_dt
    # a measured road is read: the law itself; the robust law of a robust design
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        measured = checks.build_design(dataclasses.replace(
            cfg, design=FullCarDesign(road="measured")), st)
        robust = checks.build_design(dataclasses.replace(cfg, robust=True), st)
    assert measured.law is measured.fullcar.law
    assert type(robust.law).__name__ == "RobustRMPCLaw"
    assert robust.controller.robust


def test_build_design_of_a_force_rate_design_spans_the_held_forces() -> None:
    cfg = _cfg()  # the default: force-rate
    st = CheckSettings(force_half_width=1234.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dm = checks.build_design(cfg, st)
    half = np.array(st.region_half_widths)
    want = np.concatenate([half[:14], np.full(4, 1234.0), half[14:]])
    np.testing.assert_array_equal(dm.region[1], want)
    np.testing.assert_array_equal(dm.region[0], -want)
    assert dm.extended


def test_design_model_nominal_and_plant(force_design) -> None:
    cfg, _, dm = force_design
    assert dm.nominal is dm.controller  # a nominal design is its own nominal controller
    robust = dataclasses.replace(dm, controller=SimpleNamespace(
        robust=True, sample_time=0.002, nominal=lambda: "extended-nominal"))
    nominal = robust.nominal
    assert isinstance(nominal, checks.NominalForceLaw)
    assert nominal.rmpc is dm.fullcar and nominal.sample_time == 0.002
    assert dataclasses.replace(robust, extended=True).nominal == "extended-nominal"
    # the design plant: the ideal-force car with its factors, extended by the held forces
    x, u, q = np.linspace(0.0, 0.1, 14), np.full(4, 100.0), np.zeros(4)
    f = {"mass": 1.2}
    np.testing.assert_array_equal(np.asarray(dm.plant(cfg.params, f)(x, u, q)),
                                  np.asarray(checks.car_plant(cfg.params, f)(x, u, q)))
    ext = dataclasses.replace(dm, extended=True).plant(cfg.params)
    assert ext.size1_in(0) == 18 and ext.size1_in(1) == 4


def test_robust_margin_check_derives_and_checks(monkeypatch) -> None:
    seen = []
    monkeypatch.setattr(checks, "build_design", lambda cfg, st: seen.append(
        ("build", cfg, st)) or "dm")
    monkeypatch.setattr(checks, "_lmi_check", lambda dm, cfg, st, quick: seen.append(
        ("lmi", dm, cfg, st, quick)) or CheckResult("lmi.robust_margin", True, 1.0, "", ""))
    cfg = _cfg()
    assert checks.robust_margin_check(cfg).passed
    assert seen == [("build", cfg, CheckSettings()), ("lmi", "dm", cfg, CheckSettings(), False)]
    st = CheckSettings(n_samples=3)
    seen.clear()
    checks.robust_margin_check(cfg, st, quick=True)
    assert seen == [("build", cfg, st), ("lmi", "dm", cfg, st, True)]


# --------------------------------------------------------------------------------------------
# The road-blind law and the nominal force law (checks-blind)
# --------------------------------------------------------------------------------------------


def _values(fun: ca.Function, args: list) -> list[np.ndarray]:
    return [np.asarray(v, float) for v in fun.call([ca.DM(a) for a in args])]


def _same_signature(a: ca.Function, b: ca.Function) -> None:
    assert a.name() == b.name()
    assert a.name_in() == b.name_in() and a.name_out() == b.name_out()
    assert [a.sparsity_in(i).shape for i in range(a.n_in())] == [
        b.sparsity_in(i).shape for i in range(b.n_in())]


def _assert_blind(blind: ca.Function, fun: ca.Function, p_index: int, args: list,
                  road_matters: bool = True) -> None:
    """``blind`` at ``args`` is ``fun`` with the road (input ``p_index``) at zero, whatever
    the road, and (``road_matters``) the road changes ``fun``, so the comparison can
    fail."""
    _same_signature(blind, fun)
    at_zero = list(args)
    at_zero[p_index] = np.zeros_like(args[p_index])
    got, want, seen = _values(blind, args), _values(fun, at_zero), _values(fun, args)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, w)
    if road_matters:
        assert any(not np.allclose(s, w) for s, w in zip(seen, want, strict=True))


TYRE_OUTPUTS = ("z", "theta", "phi", "tyre_deflection_1", "tyre_deflection_2",
                "tyre_deflection_3", "tyre_deflection_4")
"""Outputs whose error states read the road (a tyre deflection is z_ui − q_i)."""


@pytest.fixture(scope="module")
def robust_force_law():
    """The robust law of a force-level design on tyre deflections: its error states, φ and
    step read the road."""
    cfg = dataclasses.replace(checks.load_check_config(None), design=FullCarDesign(
        outputs=TYRE_OUTPUTS, output_weights=None), robust=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return checks.build_design(cfg, CheckSettings(n_samples=50)).controller.robust_law


X0 = np.linspace(-0.02, 0.03, 14)
Q0 = np.array([0.02, -0.01, 0.015, 0.01])


def test_road_blind_nominal_law_reads_no_road(force_design) -> None:
    _, _, dm = force_design
    law = dm.fullcar.law
    blind = checks.road_blind(law)
    w = np.zeros(law.n_w)
    for name in ("law", "law_unsaturated", "error_states"):
        _assert_blind(getattr(blind, name), getattr(law, name), 2, [X0, w, Q0],
                      road_matters=name == "law")
    for name in ("decoupling", "pseudo_inverse"):
        fun = getattr(law, name)
        assert fun.n_in() == 2  # (x, q)
        _same_signature(getattr(blind, name), fun)
        got = _values(getattr(blind, name), [X0, Q0])
        for g, ref in zip(got, _values(fun, [X0, np.zeros(4)]), strict=True):
            np.testing.assert_array_equal(g, ref)
    assert blind.n_x == law.n_x and blind.relative_degrees == law.relative_degrees
    # "every function evaluated at p = 0": also G(x) and its pseudo-inverse, which read no
    # road in this car; given ones that do, the blind law ignores it
    x, q = ca.SX.sym("x", 14), ca.SX.sym("q", 4)
    reads = dataclasses.replace(
        law, decoupling=ca.Function("G", [x, q], [ca.mtimes(x[:4], q.T)], ["x", "p"], ["G"]),
        pseudo_inverse=ca.Function("Gp", [x, q], [q * x[0]], ["x", "p"], ["Gp"]))
    blind = checks.road_blind(reads)
    for name in ("decoupling", "pseudo_inverse"):
        _assert_blind(getattr(blind, name), getattr(reads, name), 1, [X0, Q0])


def test_road_blind_robust_law_reads_no_road(robust_force_law) -> None:
    law = robust_force_law
    blind = checks.road_blind(law)
    s0 = np.full(law.step.size1_in(0), 0.01)
    w = np.zeros(law.nominal.n_w)
    _assert_blind(blind.step, law.step, 3, [s0, X0, w, Q0])
    _assert_blind(blind.nominal.law, law.nominal.law, 2, [X0, w, Q0])
    _assert_blind(blind.phi, law.phi, 2, [X0, w, Q0])
    _assert_blind(blind.nominal.error_states, law.nominal.error_states, 2, [X0, w, Q0])
    assert law.basis is not None  # the FLS reads the body velocities, not the road
    _same_signature(blind.basis, law.basis)
    for g, ref in zip(_values(blind.basis, [X0, Q0]), _values(law.basis, [X0, 0 * Q0]),
                      strict=True):
        np.testing.assert_array_equal(g, ref)
    # a basis that read the road would be blinded too
    x, q = ca.SX.sym("x", 14), ca.SX.sym("q", 4)
    reads = dataclasses.replace(law, basis=ca.Function("fls_basis", [x, q], [x[:2] + q[:2]],
                                                       ["x", "p"], ["lambda"]))
    _assert_blind(checks.road_blind(reads).basis, reads.basis, 1, [X0, Q0])
    # a robust law without the FLS term keeps its missing basis
    assert checks.road_blind(dataclasses.replace(law, basis=None)).basis is None


def test_nominal_force_law_is_the_design_law_at_zero_reference(force_design) -> None:
    cfg, _, dm = force_design
    nominal = checks.NominalForceLaw(dm.fullcar, 0.002)
    assert nominal.name == "rmpc-nominal" and nominal.sample_time == 0.002
    assert nominal.initial_law_state().shape == (0,)
    f = nominal.force_law()
    assert f.name() == "force_rmpc_nominal"
    assert f.name_in() == ["law_state", "body_state", "road"]
    c_next, force = _values(f, [np.zeros(0), X0, Q0])
    assert c_next.size == 0
    w = np.zeros(dm.fullcar.law.n_w)
    # the road is not measured: the law at zero road, whatever the road
    np.testing.assert_array_equal(force, _values(dm.fullcar.law.law, [X0, w, 0 * Q0])[0])
    block = nominal.block()
    assert block.output_names == ("force",) and block.sample_time == 0.002
    # with a measured road, the law reads it
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        measured = checks.build_design(dataclasses.replace(
            cfg, design=FullCarDesign(road="measured")), CheckSettings(n_samples=50))
    f = checks.NominalForceLaw(measured.fullcar, 0.001).force_law()
    law = measured.fullcar.law
    got = _values(f, [np.zeros(0), X0, Q0])[1]
    np.testing.assert_array_equal(got, _values(law.law, [X0, w, Q0])[0])
    assert not np.allclose(got, _values(law.law, [X0, w, 0 * Q0])[0])
