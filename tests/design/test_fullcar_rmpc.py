"""Tests of ehas.design.fullcar.rmpc: the full-car RMPC, its modes and its controllers."""

import math
import warnings

import casadi as ca
import numpy as np
import pytest

from ehas.design.fullcar.force_loop import for_plant
from ehas.design.fullcar.rmpc import (
    DEFAULT_OUTPUTS,
    DesignWarning,
    FullCarDesign,
    RMPCController,
    closed_loop_modes,
    fullcar_system,
    rmpc_fullcar,
)
from ehas.design.lie import relative_degrees
from ehas.design.rmpc import chen_gains
from ehas.errors import DesignError, ParameterError
from ehas.models.params import load_preset
from ehas.models.plant import Plant
from ehas.models.road import bump_road, iso8608_road
from ehas.models.vehicle import FullCar
from ehas.solvers.integrate import SimulationSettings, simulate

PARAMS = load_preset("seed")
DEFLECTIONS = DEFAULT_OUTPUTS[3:]


def _corner_map(v) -> np.ndarray:
    a, b, h = v.front_distance, v.rear_distance, v.track_width / 2
    return np.array([[1, -a, h], [1, -a, -h], [1, b, h], [1, b, -h]], dtype=float)


# ------------------------------------------------------------------------------------------
# Relative degrees (hand analysis: U enters the accelerations; each lag adds one)
# ------------------------------------------------------------------------------------------


def test_relative_degrees_force_level():
    sys_ = fullcar_system(PARAMS, DEFAULT_OUTPUTS + ("heave_acc", "pitch_acc", "roll_acc"))
    # z, θ, φ, deflections: position -> velocity -> acceleration, U appears at order 2;
    # body accelerations contain U directly (feedthrough): order 0.
    assert relative_degrees(sys_) == (2,) * 7 + (0,) * 3


def test_relative_degrees_spool_level():
    sys_ = fullcar_system(PARAMS, ("z", "theta", "deflection_1", "heave_acc"), level="spool")
    # The valve command moves the spool (1), the spool the force (2), the force the
    # acceleration: displacements have 2 + 2 = 4, accelerations 0 + 2 = 2.
    assert relative_degrees(sys_) == (4, 4, 4, 2)


# ------------------------------------------------------------------------------------------
# The law against the weighted least-squares solution built in numpy
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("road", ["unknown", "measured"])
def test_law_equals_numpy_weighted_least_squares(road):
    design = FullCarDesign(road=road)
    res = rmpc_fullcar(PARAMS, design, check_modes=False)
    lin = FullCar(PARAMS.vehicle).linear()
    T = design.horizon
    qw = np.diag(design.output_weights)
    # Position outputs: rows of z, θ, φ and the deflections z_i − z_ui.
    cy = np.zeros((7, 14))
    cy[0, 0] = cy[1, 1] = cy[2, 2] = 1.0
    cy[3:, 0:3] = _corner_map(PARAMS.vehicle)
    cy[3:, 3:7] = -np.eye(4)
    assert np.allclose(cy @ lin.B, 0.0) and np.allclose(cy @ lin.E, 0.0)  # rho = 2
    g = cy @ lin.A @ lin.B
    k0, k1 = chen_gains(2, 0, T)
    pi22 = T**5 / 20.0
    # dJ/du = 0 with J = ½∫(y + τẏ + τ²/2 ÿ)ᵀQ(...) dτ + ½ T uᵀRu, divided by Π(2,2).
    hess = g.T @ qw @ g + (T / pi22) * design.input_weight * np.eye(4)
    gain_x = -np.linalg.solve(hess, g.T @ qw @ (k0 * cy + k1 * cy @ lin.A + cy @ lin.A @ lin.A))
    gain_q = -np.linalg.solve(hess, g.T @ qw @ (cy @ lin.A @ lin.E))
    law = res.law.law_unsaturated
    x, p = ca.SX.sym("x", 14), ca.SX.sym("p", 4)
    u = law(x, ca.DM.zeros(res.law.n_w), p)
    jac = ca.Function("j", [x, p], [ca.jacobian(u, x), ca.jacobian(u, p), u])
    rng = np.random.default_rng(7)
    for _ in range(5):
        xs = rng.uniform(-0.05, 0.05, 14)
        qs = rng.uniform(-0.05, 0.05, 4)
        jx, jq, val = (np.asarray(v) for v in jac(xs, qs))
        # 1e-8 relative: the symbolic LDLᵀ solve of a 4x4 Hessian with condition number
        # < 1e6 loses at most ~1e-10 relative; a formula error would be O(1).
        assert np.allclose(jx, gain_x, rtol=0, atol=1e-8 * np.abs(gain_x).max())
        assert np.allclose(jq, gain_q, rtol=0, atol=1e-8 * np.abs(gain_q).max())
        assert np.allclose(val.ravel(), gain_x @ xs + gain_q @ qs, rtol=0,
                           atol=1e-8 * np.abs(gain_x).max() * 0.05)


# ------------------------------------------------------------------------------------------
# Internal dynamics
# ------------------------------------------------------------------------------------------


def _locked_body_frequencies() -> np.ndarray:
    """Body + wheels as one rigid body on the four tyre springs, in numpy."""
    v = PARAMS.vehicle
    t = _corner_map(v)
    mass = np.diag([v.sprung_mass, v.pitch_inertia, v.roll_inertia]) + t.T @ np.diag(
        v.unsprung_mass) @ t
    stiff = t.T @ np.diag(v.tyre_stiffness) @ t
    w2 = np.linalg.eigvals(np.linalg.solve(mass, stiff)).real
    return np.sort(np.sqrt(w2) / (2 * math.pi))


def test_deflection_outputs_leave_the_body_bouncing_on_its_tyres():
    design = FullCarDesign(outputs=DEFLECTIONS, output_weights=None, input_weight=0.0,
                           horizon=0.05)
    with pytest.warns(DesignWarning, match="Hz"):
        res = rmpc_fullcar(PARAMS, design)
    modes = res.modes
    assert not modes.all_damped
    # Continuous closed loop: the undamped modes (|ζ| ~ round-off) are the locked body.
    und = np.abs(modes.damping) < 1e-8
    freqs = np.unique(np.round(modes.frequencies_hz[und], 9))
    expected = _locked_body_frequencies()
    # 1e-6 relative: eigenvalues of a 14x14 matrix are accurate to ~1e-12 relative here.
    assert freqs.size == 3
    assert np.allclose(freqs, expected, rtol=1e-6)
    # The other 8 eigenvalues are the deflection error dynamics s² + K1 s + K0 (x4).
    k0, k1 = chen_gains(2, 0, design.horizon)
    root = np.roots([1.0, k1, k0])
    rest = modes.eigenvalues[~und]
    assert rest.size == 8
    for lam in rest:
        assert np.min(np.abs(lam - root)) < 1e-6 * np.abs(root[0])


def test_default_design_is_well_damped():
    with warnings.catch_warnings():
        warnings.simplefilter("error", DesignWarning)
        res = rmpc_fullcar(PARAMS)
    assert res.relative_degrees == (2,) * 7
    assert res.modes.stable
    assert res.modes.worst_damping >= 0.1
    assert res.modes.all_damped
    # The worst mode is not an artefact of sampling: continuous and sampled agree on ζ to
    # 0.02 (the ZOH delay of 1 ms shifts a 12 Hz mode's ζ by ~2π·12·0.5e-3 ≈ 0.04 at most).
    assert abs(np.min(res.modes.damping) - np.min(res.modes.sampled_damping)) < 0.04
    assert res.force_limit == pytest.approx(0.8 * PARAMS.hydraulics.max_force, rel=1e-12)


def test_sampled_modes_converge_to_continuous():
    res = rmpc_fullcar(PARAMS, check_modes=False)
    car = FullCar(PARAMS.vehicle)
    fine = closed_loop_modes(res.law, car, sample_time=1e-6, warn=False)
    cont = np.sort_complex(fine.eigenvalues)
    samp = np.sort_complex(fine.sampled_eigenvalues)
    # ZOH at Δt adds a delay Δt/2: relative eigenvalue shift ~ |λ| Δt ≈ 73 · 1e-6 < 1e-3.
    assert np.allclose(samp, cont, rtol=1e-3, atol=1e-6)


def test_mixed_degree_law_equals_numpy_weighted_least_squares():
    """Body accelerations (ρ = 0, feedthrough) with deflections (ρ = 2), built in numpy.

    J = ½ Σ_i Q_i ∫ ê_i² dτ + ½ T uᵀRu with ê_i = a_i(x) + D_i u (constant over the horizon)
    for an acceleration and ê_i = y + τ ẏ + τ²/2 (ÿ_free + G_i u) for a deflection; ∂J/∂u = 0
    gives H u = −b with H = Σ Q_i Π(ρ_i, ρ_i) G_iᵀG_i + T R and
    b = Σ Q_i G_iᵀ Σ_k Π(ρ_i, k) y_i^(k)_free, Π(a, b) = T^(a+b+1)/((a+b+1) a! b!).
    """
    design = FullCarDesign.body_accelerations()
    with warnings.catch_warnings():
        warnings.simplefilter("error", DesignWarning)
        res = rmpc_fullcar(PARAMS, design)
    assert res.relative_degrees == (0, 0, 0, 2, 2, 2, 2)
    assert res.modes.all_damped and res.modes.worst_damping >= 0.1
    lin = FullCar(PARAMS.vehicle).linear()
    T, qw, r = design.horizon, np.asarray(design.output_weights), design.input_weight

    def pi(a, b):
        return T ** (a + b + 1) / ((a + b + 1) * math.factorial(a) * math.factorial(b))

    cd = np.zeros((4, 14))
    cd[:, 0:3] = _corner_map(PARAMS.vehicle)
    cd[:, 3:7] = -np.eye(4)
    rows = [(lin.C[k], lin.D_u[k]) for k in range(3)]  # heave, pitch, roll acc: rho = 0
    hess = T * r * np.eye(4)
    rhs = np.zeros((4, 14))
    for (c, d), q in zip(rows, qw[:3], strict=True):
        hess += q * pi(0, 0) * np.outer(d, d)
        rhs += q * pi(0, 0) * np.outer(d, c)
    for i in range(4):
        g = cd[i] @ lin.A @ lin.B
        hess += qw[3 + i] * pi(2, 2) * np.outer(g, g)
        rhs += qw[3 + i] * np.outer(g, sum(pi(2, k) * cd[i] @ np.linalg.matrix_power(lin.A, k)
                                           for k in range(3)))
    gain = -np.linalg.solve(hess, rhs)
    x = ca.SX.sym("x", 14)
    jac = ca.Function("j", [x], [ca.jacobian(res.law.law_unsaturated(
        x, ca.DM.zeros(res.law.n_w), ca.DM.zeros(4)), x)])
    # 1e-8 relative: an LDLᵀ solve of a 4x4 Hessian (condition < 1e6) loses ~1e-10; a wrong
    # Π factor or a missing feedthrough term would be O(1).
    got = np.asarray(jac(np.zeros(14)))
    assert np.allclose(got, gain, rtol=0, atol=1e-8 * np.abs(gain).max())
    # The robust terms need error dynamics, which a ρ = 0 output lacks: a typed refusal.
    with pytest.raises(DesignError, match="rho"):
        RMPCController(PARAMS, robust=True, design=design)


def test_spool_level_warns_on_poor_error_dynamics():
    # Π-formula gains for ρ = 4, r = 0, computed here: K_k = Π(k, 4)/Π(4, 4).
    T = 0.2
    pi = [T ** (k + 5) / ((k + 5) * math.factorial(k) * math.factorial(4)) for k in range(5)]
    poly = [1.0] + [pi[k] / pi[4] for k in (3, 2, 1, 0)]
    roots = np.roots(poly)
    zeta = np.min(-roots.real / np.abs(roots))
    assert 0 < zeta < 0.1  # hand check: Hurwitz but poorly damped
    with pytest.warns(DesignWarning, match="error dynamics"):
        res = rmpc_fullcar(PARAMS, FullCarDesign.spool(horizon=T), check_modes=False)
    assert res.relative_degrees == (4,) * 7
    assert res.error_damping == pytest.approx(zeta, rel=1e-6)


def test_bad_design_inputs_raise():
    with pytest.raises(ParameterError, match="horizon"):
        FullCarDesign(horizon=-1.0)
    with pytest.raises(ParameterError, match="outputs"):
        FullCarDesign(outputs=("nope",))
    with pytest.raises(ParameterError, match="output_weights"):
        FullCarDesign(output_weights=(1.0, 2.0))
    with pytest.raises(ParameterError, match="force_fraction"):
        FullCarDesign(force_fraction=1.5)
    with pytest.raises(ParameterError, match="input_weight"):
        FullCarDesign(input_weight=float("nan"))
    with pytest.raises(ParameterError, match="force-level"):
        RMPCController(PARAMS, robust=False, design=FullCarDesign.spool())


# ------------------------------------------------------------------------------------------
# Controllers in the simulator
# ------------------------------------------------------------------------------------------

ROAD = bump_road(20 / 3.6, 1.21, 1e-4, PARAMS.vehicle.wheelbase)


def test_nominal_controller_commands_equal_the_law_on_the_ideal_plant():
    ctrl = RMPCController(PARAMS, robust=False)
    assert ctrl.name == "rmpc-nominal" and ctrl.initial_law_state().size == 0
    plant = Plant(PARAMS, "ideal")
    res = simulate(plant, for_plant(ctrl, plant), ROAD, SimulationSettings(), duration=1.2)
    law = ctrl.rmpc.law
    again = np.array([law.evaluate(x[:14]) for x in res.states])
    # Same expressions evaluated twice (compiled loop vs CasADi VM): round-off only.
    assert np.allclose(res.commands, again, rtol=1e-9, atol=1e-6)
    assert np.max(np.abs(res.commands)) > 10.0  # the bump makes the law act


def test_robust_controller_runs_on_both_plants():
    ctrl = RMPCController(PARAMS, robust=True)
    assert ctrl.name == "rmpc"
    n_rules = ctrl.fuzzy.n_rules
    assert ctrl.initial_law_state().size == 7 * n_rules + 7
    for kind in ("ideal", "eh"):
        plant = Plant(PARAMS, kind)
        res = simulate(plant, for_plant(ctrl, plant), ROAD, duration=1.2)
        assert np.all(np.isfinite(res.states))
        if kind == "eh":
            assert np.max(np.abs(res.commands)) <= PARAMS.hydraulics.command_limit + 1e-12
        else:
            assert np.max(np.abs(res.commands)) <= ctrl.force_limit + 1e-9


def test_study_run_of_rmpc_ideal_beats_passive_on_roll():
    from ehas.studies import StudyConfig, run_one

    cfg = StudyConfig(bump_duration=2.0)
    rm = run_one("rmpc@ideal", "bump", cfg).metrics
    pas = run_one("passive", "bump", cfg).metrics
    assert rm["peak_roll_acc"] < pas["peak_roll_acc"]
    assert rm["max_stroke"] <= 0.08


@pytest.fixture(scope="module")
def default_runs():
    """Bump and ISO-C runs of this module's default design (FullCarDesign(), the
    displacement design; the workbench's rmpc is the force-rate design of rmpc_paper), ideal
    actuators, and passive (study defaults: bump 20 km/h 3 s, ISO-C 72 km/h 20 s, seed 0)."""
    from ehas.studies import StudyConfig, run_one

    cfg = StudyConfig()
    outer = {"passive@ideal": None,
             "rmpc-nominal@ideal": RMPCController(cfg.params, robust=False),
             "rmpc@ideal": RMPCController(cfg.params, robust=True)}
    return {(n, s): run_one(n, s, cfg, outer=outer[n]).metrics
            for n in ("passive@ideal", "rmpc-nominal@ideal", "rmpc@ideal")
            for s in ("bump", "iso-C")}


def _reduction(runs, name, scenario, key):
    return 1.0 - runs[(name, scenario)][key] / runs[("passive@ideal", scenario)][key]


@pytest.mark.parametrize("name", ["rmpc-nominal@ideal", "rmpc@ideal"])
def test_default_design_within_the_road_holding_limits(default_runs, name):
    # The limits of ``ehas check``, which the tuning respects: bump tyre unloading at most
    # 1.1 x passive's, ISO-C RMS dynamic tyre load at most 1/3 of static, stroke <= 0.08 m.
    # Measured: 1.060 / 1.064 x passive, 0.302 / 0.307.
    bump_ratio = (default_runs[(name, "bump")]["max_tyre_unload_ratio"]
                  / default_runs[("passive@ideal", "bump")]["max_tyre_unload_ratio"])
    assert bump_ratio <= 1.1
    assert default_runs[(name, "iso-C")]["rms_tyre_load_ratio"] <= 1.0 / 3.0
    for scen in ("bump", "iso-C"):
        assert default_runs[(name, scen)]["max_stroke"] <= 0.08
    # Within them: the ISO-C target of the tuning (>= 25 % RMS heave) is met (measured
    # 28.5 / 35.4 %).  Of the seed paper's bump figures (32.5 / 31.8 / 45.4 %) heave is met
    # to rounding (measured 32.48 / 32.26 %: the shipped weights are the optimum rounded to
    # two digits), pitch and roll are not (19.0 %, 1.3 %): along this family of laws they
    # trade against the tyre unloading (ehas.design.fullcar.rmpc).  The floors below are
    # those figures less 2.5 points, to catch a regression, not the paper's.
    assert _reduction(default_runs, name, "iso-C", "rms_heave_acc") >= 0.25
    assert _reduction(default_runs, name, "bump", "peak_heave_acc") >= 0.30
    assert _reduction(default_runs, name, "bump", "peak_pitch_acc") >= 0.165
    assert _reduction(default_runs, name, "bump", "peak_roll_acc") > 0.0


def test_robust_law_is_not_worse_than_nominal_on_the_ideal_plant(default_runs):
    # On ISO-C the FLS and robust terms lower the RMS heave acceleration (measured 28.5 % ->
    # 35.4 % reduction); on the bump, a single transient, they stay within 1 % of the nominal
    # peaks (measured 0.33 % on heave): the unmeasured road is a residual they partly chase.
    rob, nom = "rmpc@ideal", "rmpc-nominal@ideal"
    assert default_runs[(rob, "iso-C")]["rms_heave_acc"] < default_runs[(nom, "iso-C")][
        "rms_heave_acc"]
    for key in ("peak_heave_acc", "peak_pitch_acc", "peak_roll_acc"):
        assert default_runs[(rob, "bump")][key] <= 1.01 * default_runs[(nom, "bump")][key]


# ------------------------------------------------------------------------------------------
# Robustness: +30 % sprung mass and γ × 0.8 in the plant, not in the model
# ------------------------------------------------------------------------------------------


PERTURBED = PARAMS.replace(vehicle={"sprung_mass": 1.3 * PARAMS.vehicle.sprung_mass},
                           hydraulics={"gamma": 0.8 * PARAMS.hydraulics.gamma})


def _tracking_error(res, ctrl) -> float:
    """∫ Σ_i Q_i ‖ê_i‖² dt, ê_i = [e_i, ė_i] from the nominal model, Q the design weights
    (the cost the law minimises; the deflections weigh 1e-7..1e-5 and hardly count)."""
    law = ctrl.rmpc.law
    n = res.states.shape[0]
    e = np.asarray(law.error_states.map(n)(res.states[:, :14].T, np.zeros((law.n_w, n)),
                                           np.zeros((4, n)))).T
    q = np.repeat(np.asarray(ctrl.design.output_weights), 2)
    return float(np.sum(e**2 @ q) * res.meta["control_dt"])


def _mismatch_errors(kind: str, duration: float) -> dict[str, float]:
    road = iso8608_road("C", 20.0, duration + 0.01, 1e-4, PARAMS.vehicle.wheelbase, seed=0)
    errors = {}
    for robust in (False, True):
        ctrl = RMPCController(PARAMS, robust=robust)
        # Controller and force loop (valve servo) are built on the NOMINAL plant model; only
        # the simulated plant carries the perturbation.
        cascade = for_plant(ctrl, Plant(PARAMS, kind))
        res = simulate(Plant(PERTURBED, kind), cascade, road, duration=duration)
        errors[ctrl.name] = _tracking_error(res, ctrl)
    return errors


def test_fls_and_robust_terms_reduce_tracking_error_with_heavier_body():
    # Ideal force actuators (γ has no effect there): only the +30 % sprung mass acts.  ISO-C
    # at 72 km/h for 8 s: a persistent excitation gives the adaptation time to act.
    errors = _mismatch_errors("ideal", 8.0)
    reduction = 1.0 - errors["rmpc"] / errors["rmpc-nominal"]
    print(f"ideal plant, +30 % mass, ISO-C: tracking-error reduction {100 * reduction:.1f} % "
          f"({errors['rmpc-nominal']:.4g} -> {errors['rmpc']:.4g})")
    # Identical runs agree to round-off (~1e-12), so a robust law that did nothing, or made
    # the tracking worse, fails; the measured figure is 65.6 %, the floor half of it.
    assert reduction > 0.30


def test_fls_and_robust_terms_reduce_tracking_error_on_eh_plant():
    # Through the EH actuators and the default force loop (tuned FOPID + valve servo, both
    # built on the nominal model): +30 % sprung mass and γ × 0.8 act in the plant only.
    errors = _mismatch_errors("eh", 8.0)
    reduction = 1.0 - errors["rmpc"] / errors["rmpc-nominal"]
    print(f"EH plant, +30 % mass, γ × 0.8, ISO-C: tracking-error reduction "
          f"{100 * reduction:.1f} % ({errors['rmpc-nominal']:.4g} -> {errors['rmpc']:.4g})")
    # Measured 20.1 % (seed actuators; 42 % with the alleyne-hedrick set); the floor, half
    # of it, fails a robust law that does nothing (identical runs agree to round-off) or that
    # makes the tracking worse, as it did through the plain PI loop (+0.5 % with the first
    # default design: its ~9 Hz loop modes fall to ζ ≈ 0.008 with γ × 0.8).
    assert reduction > 0.10


def test_modes_of_a_force_controller_match_its_own_closed_loop():
    from ehas.design.fullcar.baselines import LQR

    lqr = LQR(PARAMS)
    modes = closed_loop_modes(lqr.block(), FullCar(PARAMS.vehicle), warn=False)
    expected = np.sort_complex(np.linalg.eigvals(lqr.closed_loop()))
    got = np.sort_complex(modes.eigenvalues)
    # Same matrix A − BK built two ways (CasADi Jacobian of the law vs the stored gain):
    # eigenvalues agree to round-off; 1e-8 relative leaves margin for eigen conditioning.
    assert np.allclose(got, expected, rtol=1e-8, atol=1e-8 * np.abs(expected).max())
    # The same on an ideal Plant through the cascade (its law takes the plant state).
    plant = Plant(PARAMS, "ideal")
    cascade = closed_loop_modes(for_plant(lqr, plant), plant, warn=False)
    assert np.allclose(np.sort_complex(cascade.sampled_eigenvalues_z),
                       np.sort_complex(modes.sampled_eigenvalues_z), rtol=1e-10, atol=1e-12)


def test_force_law_on_eh_plant_is_rejected_with_a_hint():
    with pytest.raises(ParameterError, match="for_plant"):
        closed_loop_modes(RMPCController(PARAMS, robust=False).block(), Plant(PARAMS, "eh"))
