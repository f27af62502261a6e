"""The force lead of the force-rate RMPC (issue #12): U_d = (F + τ U̇)/g, by hand."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from ehas.design.fullcar.rmpc import DesignWarning
from ehas.design.fullcar.rmpc_paper import (
    ForceLead,
    PaperRMPCController,
    _measured_force_law,
    lead_demand,
)
from ehas.errors import ParameterError
from ehas.models.params import load_preset
from ehas.models.plant import Plant

PARAMS = load_preset("alleyne-hedrick")
DT = 1e-3
LEAD = ForceLead(2.9e-3, 1.015, "model")  # the identified loop of alleyne-hedrick at 1 kHz


@pytest.fixture(scope="module")
def ctrl() -> PaperRMPCController:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DesignWarning)
        return PaperRMPCController(PARAMS, robust=False, sample_time=DT, check_modes=False)


def _rate(ctrl: PaperRMPCController, xb: np.ndarray, force: np.ndarray) -> np.ndarray:
    law = ctrl.rmpc.law
    return np.asarray(law.law(np.r_[xb, force], np.zeros(law.n_w), np.zeros(4))).ravel()


def test_lead_demand_is_the_first_order_inverse() -> None:
    # by hand: (F + τ U̇)/g, then clipped at ±limit
    force = np.array([100.0, -200.0, 0.0, 2900.0])
    rate = np.array([1e4, 5e4, -2e5, 1e5])
    got = np.asarray(lead_demand(force, rate, ForceLead(2e-3, 0.98), 3000.0)).ravel()
    want = [(100 + 20) / 0.98, (-200 + 100) / 0.98, -400 / 0.98, 3000.0]
    assert np.allclose(got, want, rtol=1e-14)


def test_model_lead_demands_the_held_force_led_by_tau(ctrl) -> None:
    led = ctrl.with_force_lead(LEAD)
    fun = led.force_law()
    rng = np.random.default_rng(5)
    for _ in range(4):
        xb = rng.normal(size=14) * 0.01
        held = rng.normal(size=4) * 300.0
        rate = _rate(ctrl, xb, held)
        c_next, demand = (np.asarray(v).ravel() for v in fun(held, xb, np.zeros(4)))
        # the integrator is unchanged; the demand is (U + τ U̇)/g (nothing saturates here)
        assert np.all(np.abs(held + DT * rate) < led.force_limit)
        assert np.allclose(c_next, held + DT * rate, rtol=1e-12, atol=1e-9)
        assert np.allclose(demand, (held + 2.9e-3 * rate) / 1.015, rtol=1e-12, atol=1e-9)


def test_model_lead_uses_the_realised_rate_at_the_force_limit(ctrl) -> None:
    led = ctrl.with_force_lead(LEAD)
    lim = led.force_limit
    held = np.array([lim - 1.0, -(lim - 1.0), 0.0, 0.0])
    xb = np.zeros(14)
    xb[7] = 5.0  # z_dot [m/s]: a large rate on every corner
    rate = _rate(ctrl, xb, held)
    c_next, demand = (np.asarray(v).ravel() for v in led.force_law()(held, xb, np.zeros(4)))
    want_next = np.clip(held + DT * rate, -lim, lim)
    assert np.any(np.abs(held + DT * rate) > lim)  # the case under test: the limit binds
    assert np.allclose(c_next, want_next, rtol=1e-12, atol=1e-9)
    realised = (want_next - held) / DT
    want = np.clip((held + 2.9e-3 * realised) / 1.015, -lim, lim)
    assert np.allclose(demand, want, rtol=1e-12, atol=1e-9)


def test_no_lead_keeps_the_shipped_demand(ctrl) -> None:
    rng = np.random.default_rng(6)
    xb, held = rng.normal(size=14) * 0.01, rng.normal(size=4) * 300.0
    a = np.asarray(ctrl.force_law()(held, xb, np.zeros(4))[1]).ravel()
    b = np.asarray(ctrl.with_force_lead(None).force_law()(held, xb, np.zeros(4))[1]).ravel()
    assert np.array_equal(a, b)
    assert np.allclose(a, held + DT * _rate(ctrl, xb, held), rtol=1e-12, atol=1e-9)


def test_measured_lead_decides_from_the_measured_force(ctrl) -> None:
    lead = ForceLead(2.9e-3, 1.015, "measured")
    fun = _measured_force_law("m", ctrl.rmpc.law, None, ctrl.force_limit, DT, False, lead)
    rng = np.random.default_rng(7)
    xb, fm = rng.normal(size=14) * 0.01, rng.normal(size=4) * 300.0
    rate = _rate(ctrl, xb, fm)
    _, demand = (np.asarray(v).ravel() for v in fun(np.zeros(4), xb, fm, np.zeros(4)))
    assert np.allclose(demand, (fm + 2.9e-3 * rate) / 1.015, rtol=1e-12, atol=1e-9)


def test_bad_leads_are_refused(ctrl) -> None:
    for bad in ({"lead_time": 0.0}, {"lead_time": float("nan")},
                {"lead_time": 1e-3, "gain": -1.0}, {"lead_time": 1e-3, "force": "cylinder"}):
        with pytest.raises(ParameterError):
            ForceLead(**bad)
    with pytest.raises(ParameterError):
        ctrl.with_force_lead(2.9e-3)  # type: ignore[arg-type]
    measured = ctrl.with_force_lead(ForceLead(2.9e-3, 1.0, "measured"))
    with pytest.raises(ParameterError):
        measured.force_law()  # a body-state force law cannot read the cylinder forces
    with pytest.raises(ParameterError):
        measured.controller_block(Plant(PARAMS, "ideal"))
