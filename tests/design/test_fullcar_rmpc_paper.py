"""The paper's RMPC (force-rate design on eq. 7's outputs), bump-paper and seed-consistent."""

from __future__ import annotations

import math
import warnings

import casadi as ca
import numpy as np
import pytest

from ehas.design.fullcar.baselines import Passive
from ehas.design.fullcar.rmpc import DesignWarning
from ehas.design.fullcar.rmpc_paper import (
    FORCE_OUTPUTS,
    PAPER_OUTPUTS,
    TUNINGS,
    PaperRMPCController,
    channel_view,
    default_design,
    displacement_design,
    paper_design,
    rmpc_controller,
    rmpc_paper,
    robust_channels,
    tracking_error,
)
from ehas.design.rmpc import chen_gains
from ehas.errors import ParameterError
from ehas.models.params import (
    SEED_BULK_MODULUS,
    SEED_TOTAL_VOLUME,
    load_preset,
    sized_valve_gamma,
)
from ehas.solvers.integrate import SimulationResult
from ehas.studies import StudyConfig, run_one

PARAMS = load_preset("alleyne-hedrick")
TABLE4_PASSIVE = (2.375, 2.759, 2.090)  # the seed paper's Table 4, passive column


@pytest.fixture(scope="module")
def design():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DesignWarning)
        return rmpc_paper(PARAMS)


def test_paper_outputs_have_mixed_relative_degrees(design) -> None:
    n = len(PAPER_OUTPUTS)
    assert design.system.n_x == 18 and design.system.n_u == 4
    assert design.relative_degrees[:n] == (1, 1, 1, 3, 3, 3, 3)
    assert all(d == 1 for d in design.relative_degrees[n:])  # the force outputs


def test_acceleration_and_deflection_error_dynamics_are_hurwitz(design) -> None:
    r, T = design.design.control_order, design.design.horizon
    for rho, roots in zip(design.relative_degrees, design.error_roots, strict=True):
        k = chen_gains(rho, r, T)
        want = np.sort_complex(np.roots(np.concatenate([[1.0], k[::-1]])))
        # the companion matrix's eigenvalues against numpy's polynomial roots: the same
        # polynomial by two routes, 1e-9 relative (eigvals of a companion matrix of degree 3)
        assert np.allclose(np.sort_complex(roots), want, rtol=1e-9)
        assert np.all(roots.real < 0)
    assert design.law.hurwitz


def test_robust_terms_act_on_the_seven_channels_of_eq7() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DesignWarning)
        ctrl = PaperRMPCController(PARAMS, robust=True)
    assert robust_channels(ctrl.design) == tuple(range(7))
    law = ctrl.robust_law
    assert law.nominal.n_outputs == 7
    assert law.nominal.relative_degrees == (1, 1, 1, 3, 3, 3, 3)
    assert law.n_adaptive_states == 7 * ctrl.fuzzy.n_rules + 7
    assert ctrl.initial_law_state().size == 4 + law.n_adaptive_states


def test_robust_channels_by_name_and_fls_only_on_the_accelerations() -> None:
    d = paper_design()
    assert robust_channels(d, ("roll_acc", "heave_acc")) == (2, 0)
    for bad in (("force_1",), ("heave_acc", "heave_acc"), ("yaw_acc",), ()):
        with pytest.raises(ParameterError):
            robust_channels(d, bad)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DesignWarning)
        ctrl = PaperRMPCController(PARAMS, robust=True, check_modes=False, use_robust=False,
                                   channels=("heave_acc", "pitch_acc", "roll_acc"))
    law = ctrl.robust_law
    assert ctrl.channels == (0, 1, 2)
    assert law.nominal.relative_degrees == (1, 1, 1)
    assert not law.use_robust and law.use_fls
    assert law.n_adaptive_states == 3 * ctrl.fuzzy.n_rules  # weights only, no robust gains


def test_channel_view_keeps_the_law_and_restricts_the_errors(design) -> None:
    view = channel_view(design.law, (0, 3))
    rng = np.random.default_rng(0)
    x = rng.normal(size=18) * np.r_[[0.01] * 7, [0.1] * 7, [500.0] * 4]
    full = np.asarray(design.law.error_states(x, np.zeros(design.law.n_w), np.zeros(4))).ravel()
    part = np.asarray(view.error_states(x, np.zeros(design.law.n_w), np.zeros(4))).ravel()
    assert np.array_equal(part, np.r_[full[0], full[3:6]])  # e of z̈; d, ḋ, d̈ of deflection 1
    with pytest.raises(ParameterError):
        channel_view(design.law, (0, 99))


def test_force_law_integrates_the_decided_rate(design) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DesignWarning)
        ctrl = PaperRMPCController(PARAMS, robust=False)
    fun = ctrl.force_law()
    rng = np.random.default_rng(3)
    for _ in range(5):
        xb = rng.normal(size=14) * 0.01
        held = rng.normal(size=4) * 300.0
        rate = np.asarray(ctrl.rmpc.law.law(np.r_[xb, held], np.zeros(ctrl.rmpc.law.n_w),
                                            np.zeros(4))).ravel()
        c_next, force = (np.asarray(v).ravel() for v in fun(held, xb, np.zeros(4)))
        want = np.clip(held + 1e-3 * rate, -ctrl.force_limit, ctrl.force_limit)
        assert np.allclose(force, want, rtol=1e-12, atol=1e-9)
        assert np.array_equal(c_next, force)


def test_paper_design_named_tunings() -> None:
    # the default is the force-lag tuning (T = 3.41 ms), the ideal-force one stays by name;
    # the names and the horizons as recorded in docs/design/rmpc-paper.md §2 and §3b
    assert TUNINGS == ("force-lag", "ideal-forces")
    lag, ideal = paper_design(), paper_design("ideal-forces")
    assert lag == paper_design("force-lag") == default_design()
    assert round(lag.horizon, 5) == 0.00341 and round(ideal.horizon, 5) == 0.00314
    for d in (lag, ideal):
        assert d.level == "force-rate" and d.outputs == PAPER_OUTPUTS + FORCE_OUTPUTS
        assert d.control_order == 1 and len(d.output_weights) == 11
    assert paper_design("ideal-forces", horizon=5e-3).horizon == 5e-3  # changes still apply
    for bad in ("ideal", "", None, 1):
        with pytest.raises(ParameterError, match="tuning"):
            paper_design(bad)


def test_rmpc_controller_dispatches_on_the_design_level() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DesignWarning)
        assert isinstance(rmpc_controller(PARAMS, robust=False), PaperRMPCController)
        disp = rmpc_controller(PARAMS, robust=False, design=displacement_design())
    assert disp.rmpc.relative_degrees == (2,) * 7
    with pytest.raises(ParameterError):
        PaperRMPCController(PARAMS, robust=False, design=displacement_design())
    with pytest.raises(ParameterError):  # rmpc_paper derives force-rate designs only
        rmpc_paper(PARAMS, paper_design(level="spool"))


def test_bump_paper_passive_peaks_within_10_percent_of_table4() -> None:
    m = run_one("passive", "bump-paper", StudyConfig()).metrics
    got = (m["peak_heave_acc"], m["peak_pitch_acc"], m["peak_roll_acc"])
    for g, want in zip(got, TABLE4_PASSIVE, strict=True):
        # the fit (benchmarks/fit_bump_paper.py) lands within 4.0 %; the issue allows 10 %
        assert abs(g / want - 1.0) <= 0.10


def test_seed_consistent_actuator_follows_the_seed_and_the_sizing_rule() -> None:
    h = load_preset("seed-consistent").hydraulics
    seed = load_preset("seed").hydraulics
    assert (h.piston_area, h.supply_pressure) == (seed.piston_area, seed.supply_pressure)
    assert h.alpha == pytest.approx(4 * 750e6 / 3.504e-4, rel=1e-12)
    assert h.alpha == pytest.approx(8.56e12, rel=1e-3)
    assert seed.alpha == 4.515e13  # the literal Table 3 set is kept
    # flow of the valve at full opening against 0.8 P_s of load pressure, from the load-
    # pressure model's orifice term (U̇ = α(Q − A_p ṡ)): equals A_p × 1.51 m/s
    flow = h.gamma / h.alpha * h.spool_limit * math.sqrt(0.2 * h.supply_pressure)
    assert flow == pytest.approx(h.piston_area * 1.51, rel=1e-12)
    assert 1.0 / (2 * math.pi * h.spool_time_constant) >= 5 * 11.7 * (1 - 1e-12)
    assert SEED_BULK_MODULUS / SEED_TOTAL_VOLUME == pytest.approx(8.56e12 / 4, rel=1e-3)
    with pytest.raises(ParameterError):
        sized_valve_gamma(alpha=1e12, piston_area=1e-3, supply_pressure=1e7, spool_limit=0.01,
                          force_fraction=1.0)


@pytest.mark.parametrize("scenario, duration", [("bump", 2.0), ("iso-C", 5.0)])
def test_seed_consistent_zero_demand_rows_pass(scenario: str, duration: float) -> None:
    # The actuators commanded zero force through the default force loop must not break road
    # holding by themselves (the zero-demand figures of ehas check's constraint rows).
    config = StudyConfig(params=load_preset("seed-consistent"))
    passive = run_one("passive", scenario, config, duration=duration).metrics
    zero = run_one("rmpc", scenario, config, duration=duration, outer=Passive()).metrics
    assert zero["max_stroke"] <= 0.08
    if scenario == "bump":
        assert zero["max_tyre_unload_ratio"] <= 1.1 * passive["max_tyre_unload_ratio"]
    else:
        assert zero["rms_tyre_load_ratio"] <= 1.0 / 3.0
    assert zero["min_pressure_margin"] > 0.0


def test_forces_as_outputs_are_the_held_input() -> None:
    from ehas.design.fullcar.rmpc import fullcar_system

    sys_e = fullcar_system(PARAMS, ("force_1", "heave_acc"), "force-rate")
    f = ca.Function("h", [sys_e.x], [sys_e.h0])
    x = np.r_[np.zeros(14), [100.0, 0.0, 0.0, 0.0]]
    h = np.asarray(f(x)).ravel()
    assert h[0] == 100.0
    # z̈ of a 100 N push at corner 1 on the resting body: 100 / m_s
    assert h[1] == pytest.approx(100.0 / PARAMS.vehicle.sprung_mass, rel=1e-12)


def test_tracking_error_is_the_q_weighted_square_of_the_seven_outputs() -> None:
    # A run held at one state: the error is n dt Σ_i Q_i y_i(x)², y from the extended
    # system's output expressions (a second route to the error states the metric reads).
    from ehas.design.fullcar.rmpc import fullcar_system

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DesignWarning)
        ctrl = PaperRMPCController(PARAMS, robust=False, check_modes=False)
    rng = np.random.default_rng(7)
    xb = rng.normal(size=14) * np.r_[[0.01] * 7, [0.1] * 7]
    forces = rng.normal(size=4) * 300.0
    n, dt = 5, 1e-3
    res = SimulationResult(time=np.arange(n) * dt, states=np.tile(np.r_[xb, np.zeros(8)], (n, 1)),
                           commands=np.zeros((n, 4)), road=np.zeros((n, 4)),
                           signals={"forces": np.tile(forces, (n, 1))}, controller="c",
                           plant="p", meta={"control_dt": dt})
    system = fullcar_system(PARAMS, ctrl.design.outputs, "force-rate")
    y = np.asarray(ca.Function("h", [system.x], [system.h0])(np.r_[xb, forces])).ravel()
    q = np.asarray(ctrl.design.output_weights)
    want = n * dt * float(np.sum(q[:7] * y[:7] ** 2))  # the force outputs do not count
    assert tracking_error(res, ctrl) == pytest.approx(want, rel=1e-12)
