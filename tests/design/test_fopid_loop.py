"""Tests of the FOPID force loop on the EH actuators: rig, defaults and tuning.

Modules: ehas.design.fopid (default_force_fopid, default_force_pid, force_gains) and
ehas.design.fullcar.fopid_tuning (demands, rig, figures, parametric twin, tuning).
"""

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest

from ehas.design.fopid import FOPID, FOPIDGains
from ehas.design.fullcar.baselines import Skyhook
from ehas.design.fullcar.fopid_tuning import (
    ForceTrackingRig,
    ParametricFOPID,
    RandomDemand,
    StepDemand,
    TuningCriterion,
    evaluate_criterion,
    random_tracking_error,
    step_figures,
    tune_fopid,
    tune_pid,
)
from ehas.design.fullcar.force_fopid import (
    FORCE_FOPID_GAINS,
    default_force_fopid,
    default_force_pid,
    force_fopid,
    force_gains,
    force_loop_settings,
    hydraulic_frequency,
)
from ehas.design.fullcar.force_loop import ValveServo, for_plant
from ehas.errors import ParameterError
from ehas.models.hydraulics import flow_gain
from ehas.models.params import load_preset
from ehas.models.plant import Plant
from ehas.models.road import bump_road
from ehas.solvers.compile import compile_function

SEED = load_preset("seed")
STEPS = StepDemand()


@pytest.fixture(scope="module")
def step_runs():
    """The ±2 kN staggered steps on the seed car with the tuned FOPID and PID."""
    rig = ForceTrackingRig(SEED, STEPS)
    fopid = default_force_fopid(SEED)
    pid = default_force_pid(SEED)
    return {"fopid": (fopid, rig.run(fopid)), "pid": (pid, rig.run(pid))}


# ------------------------------------------------------------------- FOPID vs PID
def test_tuned_fopid_against_tuned_pid_on_force_steps(step_runs):
    """What the fractional orders buy on the nonlinear cylinder, measured.

    The issue asked for FOPID <= PID on rise time, overshoot and ITAE alike.  With both
    tuned under the loop-damping constraint (every mode of the sampled loop ζ >= 0.1) the
    FOPID rises faster (3.62 against 3.71 ms), has a 14 % smaller ITAE (0.827 against 0.961)
    and wins the tuning criterion (3.646 against 3.753), but overshoots more (23.5 % against
    12.9 %, max over the 8 steps).  The test asserts what is true, so that a retune that
    loses the rise-time, ITAE or criterion advantage fails here.
    """
    figs = {k: step_figures(run, STEPS) for k, (_, run) in step_runs.items()}
    for k, f in figs.items():
        print(f"\n{k:5s}: rise time 10-90 % = {1e3 * f.rise_time:.2f} ms (mean of 8 steps), "
              f"overshoot = {f.overshoot:.2f} % (max), ITAE = {f.itae:.3f} (mean, "
              f"normalised by a 10 ms lag), saturated = "
              f"{100 * step_runs[k][1].saturation_fraction:.3f} %")
    fo, pi = figs["fopid"], figs["pid"]
    # Every step reaches 90 % (finite rise times), so the comparison is meaningful.
    assert all(math.isfinite(s.rise_time) for f in figs.values() for s in f.steps)
    assert fo.rise_time < pi.rise_time
    assert fo.itae < pi.itae
    crit = TuningCriterion()
    j_fo = evaluate_criterion(SEED, step_runs["fopid"][0], crit).value
    j_pi = evaluate_criterion(SEED, step_runs["pid"][0], crit).value
    print(f"criterion J: fopid {j_fo:.4f}, pid {j_pi:.4f}")
    assert j_fo < j_pi


def test_step_figures_of_a_first_order_lag_are_analytic():
    # Independent check of the metric code: feed it an exact first-order response
    # y = 1 - exp(-t/T).  Rise time 10-90 % = T ln 9, no overshoot, and the rectangle-rule
    # ITAE of A e^{-t/T} over a 0.3 s window is A T^2 up to O(dt/T) = 2 % at T = 50 ms.
    from ehas.design.fullcar.fopid_tuning import TrackingRun

    demand = StepDemand(size=1000.0)
    n = int(round(demand.duration / demand.sample_time))
    t = np.arange(n) * demand.sample_time
    desired = demand.demand(n)
    tau = 0.05
    force = np.zeros_like(desired)
    for ev in demand.events():
        k0 = int(round(ev.time / demand.sample_time))
        k1 = int(round(ev.end / demand.sample_time))
        tt = t[k0:k1] - t[k0]
        force[k0:k1, ev.corner] = ev.after + (ev.before - ev.after) * np.exp(-tt / tau)
    run = TrackingRun(time=t, desired=desired, force=force, command=np.zeros_like(force),
                      saturation_fraction=0.0, result=None)
    figs = step_figures(run, demand, reference_time=0.01)
    # Linear interpolation of the 10/90 % crossings on a 1 ms grid: error below
    # dt^2/(8 T) ~ 3e-6 s per crossing; 1e-5 s leaves room.
    assert abs(figs.rise_time - tau * math.log(9.0)) < 1e-5
    assert figs.overshoot == 0.0
    # ITAE/(A T_r^2) = (T/T_r)^2 = 25; the rectangle rule is within 2 % (see above), and
    # the window truncation exp(-6) is negligible.
    assert figs.itae == pytest.approx(25.0, rel=0.02)


# ------------------------------------------------------------ compiled vs Python
def _servo_function(plant: Plant) -> ca.Function:
    x = ca.SX.sym("x", plant.n_states)
    q = ca.SX.sym("q", 4)
    fb = ca.SX.sym("fb", 4)
    return ca.Function("servo", [x, q, fb], [ValveServo().command(plant, x, q, fb)])


def test_fopid_in_compiled_loop_equals_python_step(step_runs):
    fopid, run = step_runs["fopid"]
    errors = run.desired - run.force  # the loop forms exactly this difference
    # Python path: FOPID.step on the recorded errors, then the servo of the cascade.
    py = FOPID(fopid.gains, fopid.settings, n_channels=4)
    fb_py = np.array([py.step(e) for e in errors])
    # Compiled path, standalone: the casadi_step compiled to native code.
    step_c, info = compile_function(fopid.casadi_step("fopid_loop_test"))
    state = fopid.initial_state()
    fb_c = np.empty_like(fb_py)
    for k, e in enumerate(errors):
        state, u = step_c(state, e)
        fb_c[k] = np.array(u).ravel()
    # Same floating-point operations in the same order (FOPID docstring): bitwise equal,
    # unless the C compiler contracts a*b+c into an FMA, which changes the last bit only;
    # 1e-12 of the command limit (1) bounds that over 950 samples of these stable filters.
    np.testing.assert_allclose(fb_c, fb_py, rtol=0, atol=1e-12)
    # And inside the closed loop: the recorded valve commands are servo(x, q, feedback)
    # with the feedback of the Python path.
    plant = Plant(SEED, "eh")
    servo = _servo_function(plant).map(errors.shape[0])
    cmd = np.array(servo(run.result.states.T, run.result.road.T, fb_py.T)).T
    # The servo's own C-vs-VM rounding (sqrt, division) is a few ulp of ~0.1 A.
    np.testing.assert_allclose(run.command, cmd, rtol=0, atol=1e-12)
    assert np.max(np.abs(fb_py)) > 1e-3  # the feedback really acted (not a zero path)


def test_parametric_twin_equals_fopid_in_the_loop(step_runs):
    # The tuning evaluates ParametricFOPID (coefficients as law states); it must give the
    # very run of the FOPID it was loaded from.
    fopid, run = step_runs["fopid"]
    twin = ForceTrackingRig(SEED, STEPS).run(ParametricFOPID(fopid))
    # Same operations, only the constants travel as inputs: identical up to the C
    # compiler's constant folding, i.e. to the last bits of forces of ~2e3 N.
    np.testing.assert_allclose(twin.force, run.force, rtol=0, atol=1e-8)
    np.testing.assert_allclose(twin.command, run.command, rtol=0, atol=1e-12)


# ---------------------------------------------------------------- defaults, presets
@pytest.mark.parametrize("preset", ["seed", "alleyne-hedrick"])
def test_default_force_fopid_works_for_both_presets(preset):
    params = load_preset(preset)
    h = params.hydraulics
    fopid = default_force_fopid(params)
    assert fopid.name == "fopid" and fopid.n_channels == 4
    assert (fopid.settings.u_min, fopid.settings.u_max) == (-h.command_limit, h.command_limit)
    assert fopid.settings.anti_windup == "back-calculation"
    # Gains scale with the actuator: K_P K_f / ω_h is the preset-independent normalised gain.
    wh = hydraulic_frequency(params)
    assert fopid.gains.kp * flow_gain(h) / wh == pytest.approx(FORCE_FOPID_GAINS.kp,
                                                                rel=1e-12)
    # Steps at 15 % of the stall force A_p P_s (2 kN would be 58 % of the small
    # Alleyne-Hedrick cylinder's 3.5 kN).
    demand = StepDemand(size=0.15 * h.max_force)
    run = ForceTrackingRig(params, demand).run(fopid)
    replay = FOPID(fopid.gains, fopid.settings, n_channels=4)
    fb = np.array([replay.step(e) for e in run.error])
    assert np.all(np.abs(fb) <= h.command_limit)
    assert np.all(np.abs(run.command) <= h.command_limit)
    figs = step_figures(run, demand)
    print(f"\n{preset}: step {demand.size:.0f} N: rise {1e3 * figs.rise_time:.2f} ms, "
          f"overshoot {figs.overshoot:.2f} %, ITAE {figs.itae:.3f}")
    # Tracking: at the end of every window the force is within 5 % of the step of its
    # target (the loop has integral action; 5 % allows the residual coupling motion).
    for ev in demand.events():
        k = int(round(ev.end / demand.sample_time)) - 1
        assert abs(run.force[k, ev.corner] - ev.after) < 0.05 * demand.size


def test_fopid_output_saturates_at_the_valve_limit():
    fopid = default_force_fopid(SEED)
    limit = SEED.hydraulics.command_limit
    # An error of twice the stall force A_p P_s (more than any force error the actuator
    # can produce) held for 0.4 s: the output never leaves [-limit, limit], keeps the right
    # sign in every sample (the anti-windup must not drive it across), and sits exactly at
    # the limit from the third sample on.  Sample 1 dips to 0.979 of the limit: the
    # derivative kick of the step decays while back-calculation has already pulled the
    # integral path down by k_aw (u_sat − u) of sample 0 (measured; a property of
    # derivative-on-error with back-calculation, not of the clip).
    signs = np.array([1.0, -1.0, 1.0, -1.0])
    big = 2.0 * SEED.hydraulics.max_force * signs
    u = np.array([fopid.step(big) for _ in range(400)])
    assert np.all(np.abs(u) <= limit) and np.all(u * signs > 0.95 * limit)
    np.testing.assert_array_equal(u[2:], np.tile(limit * signs, (398, 1)))


def test_default_gains_are_consistent_and_validated():
    pid = default_force_pid(SEED)
    assert pid.name == "pid" and (pid.gains.lam, pid.gains.mu) == (1.0, 1.0)
    g = force_gains(SEED, FOPIDGains(kp=2.0, ki=3.0, kd=4.0, lam=0.7, mu=0.4))
    kf = flow_gain(SEED.hydraulics)
    # ω_h = sqrt(α A_p² / m_u) = sqrt(4.515e13 · 1.3e-3² / 45) = 1302.165 rad/s by hand.
    wh = hydraulic_frequency(SEED)
    assert wh == pytest.approx(1302.165, rel=1e-6)
    assert (g.kp * kf / wh, g.ki * kf / wh**1.7, g.kd * kf * wh**-0.6) == pytest.approx(
        (2.0, 3.0, 4.0), rel=1e-12)
    with pytest.raises(ParameterError, match="SuspensionParams"):
        default_force_fopid(SEED.hydraulics)
    with pytest.raises(ParameterError, match="dt"):
        default_force_fopid(SEED, dt=0.0)
    with pytest.raises(ParameterError, match="dt"):
        default_force_pid(SEED, dt=math.nan)
    # A slower controller keeps its band and roll-off below Nyquist.
    s = force_loop_settings(SEED, dt=2e-3)
    assert s.w_high < math.pi / 2e-3 and s.rolloff_frequency < math.pi / 2e-3


def test_skyhook_through_default_fopid_on_the_bump():
    from ehas.solvers.integrate import simulate

    plant = Plant(SEED, "eh")
    road = bump_road(20 / 3.6, 3.0, 1e-4, SEED.vehicle.wheelbase)
    controller = for_plant(Skyhook(SEED), plant, default_force_fopid(SEED))
    result = simulate(plant, controller, road)
    print(f"\nskyhook+fopid on the bump: clip count {result.meta['clip_count']}, "
          f"max |U| {np.max(np.abs(result.signals['forces'])):.0f} N")
    assert np.all(np.isfinite(result.states))
    assert result.meta["loop"] == "compiled"
    assert result.meta["clip_count"] == result.clip_count >= 0
    # The car went over the bump (the 3 cm bump lifts the wheels by centimetres).
    assert np.max(np.abs(result.states[:, 3:7])) > 5e-3


# ------------------------------------------------------------------------- demands
def test_demands_match_their_formulas_and_seeds():
    rd = RandomDemand(duration=1.0, seed=3)
    n = 1000
    f = rd.demand(n)
    freqs, phases = rd.draws()
    t = np.arange(n) * rd.sample_time
    fade = 0.5 * (1 - np.cos(np.pi * np.minimum(t / rd.fade, 1.0)))
    amp = rd.rms * math.sqrt(2.0 / rd.components)
    expected = (amp * fade[:, None]
                * np.sin(2 * np.pi * freqs[None, None, :] * t[:, None, None]
                         + phases[None, :, :]).sum(axis=2))
    # Second evaluation of the same formula in NumPy: sums of 16 sines of ~250 N, so a
    # few ulp of 1e3 N; 1e-9 N is ample.
    np.testing.assert_allclose(f, expected, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(RandomDemand(duration=1.0, seed=3).demand(n), f)
    assert not np.allclose(RandomDemand(duration=1.0, seed=4).demand(n), f)
    sd = StepDemand(size=1500.0)
    levels = sd.demand(int(round(sd.duration / sd.sample_time)))
    for ev in sd.events():
        k = int(round(ev.time / sd.sample_time))
        assert levels[k, ev.corner] == ev.after and levels[k - 1, ev.corner] == ev.before
    with pytest.raises(ParameterError, match="StepDemand.size"):
        StepDemand(size=-1.0)
    with pytest.raises(ParameterError, match="band_high"):
        RandomDemand(band_low=5.0, band_high=1.0)


# -------------------------------------------------------------------------- tuning
SMALL = TuningCriterion(steps=StepDemand(stagger=0.05, hold=0.15), random=None)


def test_reduced_pid_tuning_is_reproducible_and_improves():
    kwargs = dict(criterion=SMALL, starts=[(0.4, 3e-3, 0.1)], max_evaluations=12)
    a = tune_pid(SEED, **kwargs)
    b = tune_pid(SEED, **kwargs)
    print(f"\nreduced PID tuning: J {a.start_values[0]:.4f} -> {a.criterion.value:.4f} in "
          f"{a.evaluations} evaluations, {a.wall_time:.2f} s")
    assert a.normalised == b.normalised and a.criterion == b.criterion
    assert a.criterion.value < a.start_values[0]
    assert not a.criterion.diverged


def test_reduced_fopid_tuning_improves_and_its_criterion_is_that_of_the_fopid():
    crit = dataclasses.replace(SMALL, random=RandomDemand(duration=0.5))
    start = (0.4, 3e-3, 0.1, 0.9, 0.8)
    res = tune_fopid(SEED, criterion=crit, starts=[start], max_evaluations=8, seed=1)
    print(f"\nreduced FOPID tuning: J {res.start_values[0]:.4f} -> {res.criterion.value:.4f}"
          f" in {res.evaluations} evaluations, {res.wall_time:.2f} s")
    assert res.criterion.value < res.start_values[0]
    # Independent re-evaluation with the plain FOPID (not the parametric twin) and the
    # seeded demand: the same J to rounding (1e-9 relative: forces agree to ~1e-12).
    fopid = force_fopid(SEED, res.normalised)
    seeded = dataclasses.replace(crit, random=dataclasses.replace(crit.random, seed=1))
    assert evaluate_criterion(SEED, fopid, seeded).value == pytest.approx(
        res.criterion.value, rel=1e-9)
    with pytest.raises(ParameterError, match="start"):
        tune_fopid(SEED, criterion=crit, starts=[(1.0, 1.0, 1.0)], max_evaluations=2)


def test_random_tracking_error_is_one_for_an_actuator_that_does_not_move():
    from ehas.design.fullcar.fopid_tuning import TrackingRun

    rd = RandomDemand(duration=0.5)
    n = 500
    d = rd.demand(n)
    run = TrackingRun(time=np.arange(n) * 1e-3, desired=d, force=np.zeros_like(d),
                      command=np.zeros_like(d), saturation_fraction=0.0, result=None)
    assert random_tracking_error(run) == pytest.approx(1.0, rel=1e-14)
    run.force = d.copy()
    assert random_tracking_error(run) == 0.0


def test_loop_damping_constraint_flags_a_growing_oil_column_mode():
    """The defaults pass the constraint; the first, unconstrained tuning fails it, and the
    nonlinear simulation confirms the growth that the linearisation predicts."""
    from ehas.design.fullcar.baselines import Passive
    from ehas.design.fullcar.fopid_tuning import loop_is_stable, loop_modes
    from ehas.solvers.integrate import simulate

    assert loop_is_stable(SEED, default_force_fopid(SEED))
    assert loop_is_stable(SEED, default_force_pid(SEED))
    first = dataclasses.replace(FORCE_FOPID_GAINS, kp=1.8295702873992263, ki=1.017378492287543e-06,
                                kd=1.3496770969282756, lam=0.51606278535346, mu=1.0)
    unstable = force_fopid(SEED, first)
    assert not loop_is_stable(SEED, unstable)
    zeta, freq = loop_modes(SEED, unstable)
    worst = int(np.argmin(zeta))
    assert zeta[worst] < 0 and 300 < freq[worst] < 400
    growth = -zeta[worst] * 2 * math.pi * freq[worst] / math.sqrt(1 - zeta[worst] ** 2)
    f_grow = freq[worst]
    # Nonlinear check: start with a small force offset and compare the amplitude of the
    # growing mode in two windows 1.5 s apart.
    plant = Plant(SEED, "eh")
    x0 = plant.rest_state()
    x0[14] = 1.0  # 1 N on corner 1
    road = bump_road(20 / 3.6, 2.01, 1e-4, SEED.vehicle.wheelbase, start_distance=100.0)
    run = simulate(plant, for_plant(Passive(), plant, unstable), road, duration=2.0, x0=x0)
    force = run.signals["forces"][:, 0]

    def amplitude(k0: int) -> float:  # |Fourier coefficient| at f_grow over 0.1 s
        k = np.arange(k0, k0 + 100)
        return abs(np.sum(force[k] * np.exp(-2j * np.pi * f_grow * k * 1e-3)))

    observed = math.log(amplitude(1800) / amplitude(300)) / 1.5
    # What this confirms is the instability, not its rate: the nonlinear loop grows at
    # 4.1 1/s where the linearisation at rest says 5.4 1/s (measured; the gap is not yet
    # explained), so the assertion is growth at no less than half the linear rate.
    assert observed > 0.5 * growth
