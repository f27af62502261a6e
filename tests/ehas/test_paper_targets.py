"""Regression floors of the paper-RMPC figures through the EH actuators (slow).

Floors, not targets: each is the figure measured with ``benchmarks/verify_rmpc_paper.py``
for the default design (``paper_design()``, tuned through the force lag) minus 2 percentage
points (the spread of reruns is ~1e-10; 2 points lets a deliberate retuning move a figure
a little without editing this file); where the measurement meets the paper's figure
(heave 32.5 %, pitch 31.8 %) the floor is that figure, which may lie less than 2 points
under the measurement (the seed-consistent pitch).  The limits are those
of ``ehas check``.
"""

from __future__ import annotations

import dataclasses
import warnings

import pytest

from ehas.design.fullcar.force_fopid import default_force_fopid
from ehas.design.fullcar.force_loop import for_plant
from ehas.design.fullcar.rmpc import DesignWarning, default_fuzzy_settings
from ehas.design.fullcar.rmpc_paper import (
    PaperRMPCController,
    paper_design,
    rmpc_controller,
    tracking_error,
)
from ehas.models.params import load_preset
from ehas.models.plant import Plant
from ehas.models.road import iso8608_road
from ehas.solvers.integrate import SimulationSettings, simulate
from ehas.studies import StudyConfig, run_one

pytestmark = pytest.mark.slow

KEYS = ("peak_heave_acc", "peak_pitch_acc", "peak_roll_acc")

# (preset, scenario) -> floors of the heave / pitch / roll peak reductions [%], for the
# shipped force-lag tuning.  Measured 2 points lower than the ideal-force tuning's roll
# and ISO-C heave, so four floors are lowered with the change of default (the integrator's
# decision: every limit met on both presets, docs/design/rmpc-paper.md §3): seed-consistent
# bump roll 18.4 -> 17.2 (measured 20.4 -> 19.2), bump-paper roll 19.3 -> 18.4
# (21.3 -> 20.4), ISO-C heave 11.9 -> 10.5 and 12.8 -> 11.3 (13.9 -> 12.5, 14.8 -> 13.3).
# The seed-consistent pitch floors sit at the paper's 31.8 %, 1.4 and 0.5 points under
# the measured 33.2 and 32.3 %.  alleyne-hedrick bump-paper is worse than passive in roll
# (the actuator alone is, §3): its floors are the measured figures less 2 points, and its
# tyre unloading (measured 1.098 x passive) is the limit this tuning was chosen to meet.
BUMP_FLOORS = {
    ("alleyne-hedrick", "bump"): (32.5, 31.8, 14.9),          # measured 36.4 / 35.0 / 16.9
    ("alleyne-hedrick", "bump-paper"): (6.4, 10.7, -72.0),    # measured 8.4 / 12.7 / -70.0
    ("seed-consistent", "bump"): (32.5, 31.8, 17.2),          # measured 35.8 / 33.2 / 19.2
    ("seed-consistent", "bump-paper"): (32.5, 31.8, 18.4),    # measured 34.3 / 32.3 / 20.4
}
ISO_FLOORS = {"alleyne-hedrick": 10.5, "seed-consistent": 11.3}  # measured 12.5 / 13.3 %


def _rmpc(preset: str):
    params = load_preset(preset)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DesignWarning)
        return params, rmpc_controller(params, robust=True)


@pytest.mark.parametrize(("preset", "scenario"), sorted(BUMP_FLOORS))
def test_bump_peak_reductions_and_limits(preset: str, scenario: str) -> None:
    params, ctrl = _rmpc(preset)
    config = StudyConfig(params=params)
    ref = run_one("passive", scenario, config).metrics
    m = run_one("rmpc", scenario, config, outer=ctrl).metrics
    red = [100.0 * (1.0 - m[k] / ref[k]) for k in KEYS]
    for got, floor, key in zip(red, BUMP_FLOORS[(preset, scenario)], KEYS, strict=True):
        assert got >= floor, f"{key}: {got:.1f} % < floor {floor} %"
    assert m["max_stroke"] <= 0.08
    assert m["max_tyre_unload_ratio"] <= 1.1 * ref["max_tyre_unload_ratio"]


@pytest.mark.parametrize("preset", sorted(ISO_FLOORS))
def test_iso_c_heave_reduction_and_road_holding(preset: str) -> None:
    params, ctrl = _rmpc(preset)
    config = StudyConfig(params=params)
    ref = run_one("passive", "iso-C", config).metrics
    m = run_one("rmpc", "iso-C", config, outer=ctrl).metrics
    assert 100.0 * (1.0 - m["rms_heave_acc"] / ref["rms_heave_acc"]) >= ISO_FLOORS[preset]
    assert m["rms_tyre_load_ratio"] <= 1.0 / 3.0
    assert m["max_stroke"] <= 0.08


def test_fls_on_the_accelerations_cuts_the_mismatch_tracking_error() -> None:
    # The stronger member of the law family of docs/design/rmpc-paper.md §3a (FLS on the
    # three acceleration channels, Γ = 1.75e8, σ-leak 0.5 1/s, no tanh term) on the shipped
    # force-lag tuning: +30 % sprung mass and γ × 0.8 in the plant only, ISO-C 72 km/h, 8 s.
    # Measured 21.4 % lower than rmpc-nominal (benchmarks/robust_rmpc_paper.py, §3a; the
    # ideal-force tuning measured 20.2 %); floor 19.4 % (2 points below).  The shipped
    # default's terms measure 0.0 %: this pins that a stronger law does act.
    params = load_preset("alleyne-hedrick")
    plant = params.replace(vehicle={"sprung_mass": 1.3 * params.vehicle.sprung_mass},
                           hydraulics={"gamma": 0.8 * params.hydraulics.gamma})
    road = iso8608_road("C", 20.0, 8.01, 1e-4, params.vehicle.wheelbase, seed=0)
    design = paper_design()
    fz = dataclasses.replace(default_fuzzy_settings(), weight_gain=1.75e8,
                             weight_mode="sigma", weight_sigma=0.5 / 1.75e8)
    errors = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DesignWarning)
        for ctrl in (PaperRMPCController(params, robust=False, check_modes=False,
                                         design=design),
                     PaperRMPCController(params, robust=True, fuzzy=fz, check_modes=False,
                                         design=design,
                                         channels=("heave_acc", "pitch_acc", "roll_acc"),
                                         use_robust=False)):
            cascade = for_plant(ctrl, Plant(params, "eh"), default_force_fopid(params))
            res = simulate(Plant(plant, "eh"), cascade, road, SimulationSettings(),
                           duration=8.0)
            errors[ctrl.name] = tracking_error(res, ctrl)
    assert 1.0 - errors["rmpc"] / errors["rmpc-nominal"] >= 0.194
