"""The linear model of ``benchmarks/tune_rmpc_defaults.py`` against the simulator.

The tuning searches on an exact sampled-data simulation of the linear car; the shipped
defaults are only as good as that model's agreement with :func:`ehas.solvers.integrate.simulate`
(RK4 at 0.1 ms, the law sampled and held at 1 kHz).
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import tune_rmpc_defaults as tuning  # noqa: E402

from ehas.design.fullcar.rmpc import DesignWarning, FullCarDesign, RMPCController  # noqa: E402
from ehas.models.params import DEFAULT_PRESET, load_preset  # noqa: E402
from ehas.studies import StudyConfig, run_one  # noqa: E402

PARAMS = load_preset(DEFAULT_PRESET)
CONFIG = StudyConfig(params=PARAMS, bump_duration=1.5, iso_duration=4.0)


@pytest.fixture(scope="module")
def evaluator() -> tuning.LinearEvaluator:
    return tuning.LinearEvaluator(PARAMS, CONFIG)


@pytest.mark.parametrize("name", ["passive@ideal", "rmpc-nominal@ideal"])
@pytest.mark.parametrize("scenario", ["bump", "iso-C"])
def test_linear_tuning_model_equals_the_simulator(evaluator, name: str, scenario: str) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DesignWarning)
        gain = (np.zeros((4, 14)) if name.startswith("passive")
                else tuning._gain(PARAMS, FullCarDesign())[0])
    rows = evaluator.run(gain, scenario)
    outer = None
    if not name.startswith("passive"):  # the displacement design that the script tunes
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DesignWarning)
            outer = RMPCController(PARAMS, robust=False, design=FullCarDesign())
    sim = run_one(name, scenario, CONFIG, outer=outer).result
    n = rows.shape[0]
    assert sim.time.size == n
    static = np.asarray(PARAMS.vehicle.static_tyre_loads())
    tyre = sim.signals["tyre_loads"] / static
    # Same linear car, same sampling and hold: what is left is RK4's error at 0.1 ms against
    # the matrix exponential (measured ≤ 1.2e-10 of the static load, ≤ 2.4e-10 m/s²,
    # ≤ 1.9e-12 m, ≤ 8.7e-8 N); the limits sit two decades above.  Reading the road half a
    # plant step late, as this model once did, is off by 0.045 of the static load.
    assert np.max(np.abs(rows[:, 7:11] - tyre)) < 1e-8
    assert np.max(np.abs(rows[:, :3] - sim.signals["body_acc"])) < 1e-8
    assert np.max(np.abs(rows[:, 3:7] - sim.signals["strokes"])) < 1e-10
    assert np.max(np.abs(rows[:, 11:] - sim.signals["forces"])) < 1e-5


@pytest.fixture(scope="module")
def rate_evaluator():
    import tune_rmpc_paper

    return tune_rmpc_paper, tune_rmpc_paper.RateEvaluator(PARAMS, CONFIG)


@pytest.mark.parametrize("scenario", ["bump", "bump-paper", "iso-C"])
def test_force_rate_tuning_model_equals_the_simulator(rate_evaluator, scenario: str) -> None:
    # benchmarks/tune_rmpc_paper.py: the same sampled-data model with the law's force
    # integrator U+ = U + dt * Udot; the default rmpc-nominal@ideal is that force-rate law
    module, ev = rate_evaluator
    kx, ku = module.law_gains(PARAMS, module.paper_design())
    rows = ev.run_rate(kx, ku, scenario)
    sim = run_one("rmpc-nominal@ideal", scenario, CONFIG).result
    static = np.asarray(PARAMS.vehicle.static_tyre_loads())
    # as above: RK4 at 0.1 ms against the matrix exponential, limits two decades above
    assert sim.time.size == rows.shape[0]
    assert np.max(np.abs(rows[:, 7:11] - sim.signals["tyre_loads"] / static)) < 1e-8
    assert np.max(np.abs(rows[:, :3] - sim.signals["body_acc"])) < 1e-8
    assert np.max(np.abs(rows[:, 3:7] - sim.signals["strokes"])) < 1e-10
    assert np.max(np.abs(rows[:, 11:] - sim.signals["forces"])) < 1e-5


@pytest.mark.parametrize("lead", [None, 1e-3])
def test_lagged_tuning_model_tends_to_the_ideal_one(rate_evaluator, lead) -> None:
    # tune_rmpc_paper.LagRateEvaluator (tuning through a first-order force loop): with
    # τ = 1e-8 s, 1e-5 of the 1 ms tick, the delivered force reaches the demand within the
    # first 0.1 µs of each tick, so strokes and tyre loads (which depend on the state only)
    # equal the ideal-force model's to O(τ/Δt) = 1e-5 of their size (measured 4e-7);
    # lead = Δt, g = 1 demands U + Δt U̇ = U⁺, the same demand as lead=None.
    module, ev = rate_evaluator
    kx, ku = module.law_gains(PARAMS, module.paper_design())
    lagged = module.LagRateEvaluator(PARAMS, CONFIG, 1e-8, 1.0, lead)
    for scenario in ("bump", "iso-C"):
        want = ev.run_rate(kx, ku, scenario)
        got = lagged.run_rate(kx, ku, scenario)
        for cols in (slice(3, 7), slice(7, 11)):
            scale = np.max(np.abs(want[:, cols]))
            assert np.max(np.abs(got[:, cols] - want[:, cols])) < 1e-5 * scale
    # and a real lag changes them (the check can fail): τ = 3 ms moves the bump strokes by
    # 4.5 % of their peak (measured), asserted above 1 %
    slow = module.LagRateEvaluator(PARAMS, CONFIG, 3e-3, 1.0, lead)
    want = ev.run_rate(kx, ku, "bump")
    assert np.max(np.abs(slow.run_rate(kx, ku, "bump")[:, 3:7] - want[:, 3:7])) > 1e-2 * \
        np.max(np.abs(want[:, 3:7]))
