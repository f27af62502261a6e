"""Tests of ehas.solvers.sensor_faults: a controller reading biased, noisy or late data.

Expectations are independent of the wrapper: a static gain K turns a bias b into the output
offset K b; a delay of n ticks hands the controller the true signal n ticks earlier.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from ehas.errors import ParameterError
from ehas.solvers.block import CasadiBlock, PythonBlock, Signal, static_block
from ehas.solvers.sensor_faults import SensorChannels, with_sensor_faults

N_X = 6
N_ROAD = 4
SCALE = 2.0 ** -40
STATE = Signal("plant_state", N_X, "m")
ROAD = Signal("road", N_ROAD, "m")
COMMAND = Signal("command", 4, "-")
RNG = np.random.default_rng(7)
K = RNG.normal(size=(4, N_X))


def _channels(delay: int = 0, indices: tuple[int, ...] = ()) -> SensorChannels:
    # road (4), then 3 unused channels, then the errors (N_X), then the delay gate
    return SensorChannels(n_road=N_ROAD, n_exogenous=N_ROAD + 3 + N_X + 1,
                          error_offset=N_ROAD + 3, gate_index=N_ROAD + 3 + N_X, scale=SCALE,
                          delay_samples=delay, delay_indices=indices)


def _gain_block() -> CasadiBlock:
    return static_block("gain", [STATE, ROAD], [COMMAND],
                        lambda x, q: ca.mtimes(ca.DM(K), x) + 0 * q[0])


def _python_gain() -> PythonBlock:
    return PythonBlock("gain_py", 1e-3, [STATE, ROAD], [COMMAND],
                       lambda c, x, q: (np.zeros(0), K @ np.asarray(x)))


def _q(errors: np.ndarray, gate: float = 0.0, road: np.ndarray | None = None) -> np.ndarray:
    road = np.zeros(N_ROAD) if road is None else road
    return np.concatenate([road, np.full(3, 123.0), SCALE * errors, [SCALE * gate]])


@pytest.mark.parametrize("make", [_gain_block, _python_gain])
def test_bias_offsets_a_static_gain_by_k_times_the_bias(make) -> None:
    inner = make()
    wrapped = with_sensor_faults(inner, _channels(), n_states=N_X, x_initial=np.zeros(N_X),
                                 sample_time=1e-3)
    x = RNG.normal(size=N_X)
    bias = np.zeros(N_X)
    bias[2] = 0.005
    clean = wrapped.step(wrapped.initial_state(), x, _q(np.zeros(N_X)))[1]
    biased = wrapped.step(wrapped.initial_state(), x, _q(bias))[1]
    np.testing.assert_allclose(clean, K @ x, rtol=1e-12)
    # the offset is the gain's column times the bias (1e-12: one product of each entry)
    np.testing.assert_allclose(biased - clean, K[:, 2] * 0.005, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("python", [False, True])
def test_delay_hands_the_controller_the_signal_n_ticks_earlier(python: bool) -> None:
    n = 3
    delayed = (0, 4)
    # a probe: its command is the measured signals 0, 4, 1 and 5
    if python:
        inner = PythonBlock("probe", 1e-3, [STATE, ROAD], [COMMAND],
                            lambda c, x, q: (np.zeros(0), np.asarray(x)[[0, 4, 1, 5]]))
    else:
        inner = static_block("probe", [STATE, ROAD], [COMMAND],
                             lambda x, q: ca.vertcat(x[0], x[4], x[1], x[5]),
                             sample_time=1e-3)
    x_init = np.arange(N_X, dtype=float) + 100.0
    wrapped = with_sensor_faults(inner, _channels(n, delayed), n_states=N_X, x_initial=x_init,
                                 sample_time=1e-3)
    xs = RNG.normal(size=(12, N_X))
    c = wrapped.initial_state()
    seen = []
    for k, x in enumerate(xs):
        c, u = wrapped.step(c, x, _q(np.zeros(N_X), gate=1.0))
        seen.append(u)
        earlier = xs[k - n] if k >= n else x_init
        np.testing.assert_array_equal(u[:2], earlier[list(delayed)])
        np.testing.assert_array_equal(u[2:], x[[1, 5]])          # not delayed
    # with the gate closed the same wrapper passes the signal at once
    u_now = wrapped.step(c, xs[0], _q(np.zeros(N_X), gate=0.0))[1]
    np.testing.assert_array_equal(u_now, xs[0][[0, 4, 1, 5]])


def test_the_road_seen_is_the_road_part_only() -> None:
    inner = static_block("road_probe", [STATE, ROAD], [COMMAND], lambda x, q: q)
    wrapped = with_sensor_faults(inner, _channels(), n_states=N_X, x_initial=np.zeros(N_X),
                                 sample_time=1e-3)
    road = np.array([0.01, 0.02, 0.03, 0.04])
    u = wrapped.step(wrapped.initial_state(), np.zeros(N_X), _q(np.ones(N_X), road=road))[1]
    np.testing.assert_array_equal(u, road)
    assert wrapped.input("road").size == _channels().n_exogenous


def test_refusals_name_the_field() -> None:
    with pytest.raises(ParameterError, match="delay_indices"):
        _channels(2, ())
    with pytest.raises(ParameterError, match="x_initial"):
        with_sensor_faults(_gain_block(), _channels(), n_states=N_X, x_initial=np.zeros(2),
                           sample_time=1e-3)
    with pytest.raises(ParameterError, match="plant states"):
        with_sensor_faults(_gain_block(), _channels(), n_states=N_X + 1,
                           x_initial=np.zeros(N_X + 1), sample_time=1e-3)
