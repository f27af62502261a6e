"""The input contract of ehas.metrics: every bad input raises ParameterError whose message
names the argument and the offending value (house rule), and the parts of the weighting
construction that the shipped filters do not reach are checked directly.

Added after mutation testing (docs/testing/mutation.md): the mutants that survived
test_metrics.py were mostly messages that lost the argument's name, and the real-root
branch of ``_pair``.
"""

from __future__ import annotations

import numpy as np
import pytest

from ehas import metrics as m
from ehas.errors import ParameterError

N = 500
FS = 1000.0
TIME = np.arange(N) / FS
GOOD = dict(time=TIME, body_acc=np.zeros((N, 3)), strokes=np.zeros((N, 4)),
            tyre_loads=np.zeros((N, 4)), static_tyre_loads=np.full(4, 3000.0),
            forces=np.zeros((N, 4)))


def _ride(**change):
    return m.ride_metrics(**{**GOOD, **change})


@pytest.mark.parametrize(("change", "words"), [
    ({"body_acc": np.zeros((N, 2))}, ("body_acc:", f"({N}, 3)")),
    ({"body_acc": "abc"}, ("body_acc:", "non-numeric")),
    ({"strokes": np.full((N, 4), np.nan)}, ("strokes:", "nan", "[0, 0]")),
    ({"tyre_loads": np.zeros((N, 3))}, ("tyre_loads:", f"({N}, 4)")),
    ({"forces": np.zeros((N + 1, 4))}, ("forces:",)),
    ({"static_tyre_loads": np.ones(3)}, ("static_tyre_loads:", "(4,)")),
    ({"static_tyre_loads": np.array([1.0, 2.0, 0.0, 4.0])}, ("static_tyre_loads:", "corner 3")),
    ({"static_tyre_loads": [1.0, np.inf, 1.0, 1.0]}, ("static_tyre_loads:", "inf", "index 1")),
    ({"time": TIME[:1], "body_acc": np.zeros((1, 3))}, ("time:", "1 sample")),
    ({"time": TIME[::-1]}, ("time:", "non-increasing", "index 0")),
    ({"time": np.r_[0.0, TIME[:-1]]}, ("time:", "non-increasing", "0.0", "at index 0")),
    ({"time": TIME * 10.0}, ("time:", "sampling rate", "Hz")),
    ({"time": np.r_[TIME[:-1], TIME[-1] + 1e-5]}, ("time:", "deviates", "uniform")),
    ({"time": [[0.0, 1.0]]}, ("time:", "1-D")),
    ({"pressure_margin": np.zeros((N, 2))}, ("pressure_margin:",)),
    ({"step_times": -np.ones(3)}, ("step_times:", "index 0", ">= 0")),
    ({"step_times": np.array([np.nan])}, ("step_times:", "nan")),
])
def test_ride_metrics_messages_name_the_argument(change: dict, words: tuple[str, ...]) -> None:
    with pytest.raises(ParameterError) as info:
        _ride(**change)
    msg = str(info.value)
    for w in words:
        assert w in msg, (w, msg)


def test_time_base_within_the_uniform_tolerance_is_accepted() -> None:
    # a step deviating by 1e-7 of dt (below the documented 1e-6) is uniform
    t = TIME.copy()
    t[-1] += 1e-7 / FS
    out = _ride(time=t)
    assert out["rms_heave_acc"] == 0.0
    # exactly 400 Hz (the Wk band limit factor) is the lowest accepted rate
    fs_min = m.MIN_FS_FACTOR * m.weighting_parameters("Wk").f2
    t = np.arange(N) / fs_min
    assert _ride(time=t)["max_stroke"] == 0.0
    with pytest.raises(ParameterError, match="time: sampling rate"):
        _ride(time=np.arange(N) / (fs_min * (1 - 1e-9)))


@pytest.mark.parametrize(("call", "words"), [
    (lambda: m.rms([]), ("signal:", "(0,)")),
    (lambda: m.peak([1.0, np.inf]), ("signal:", "inf", "index 1")),
    (lambda: m.rms("x"), ("signal:", "non-numeric")),
    (lambda: m.weighted_rms(np.zeros(10), "fast", "Wk"), ("fs:", "'fast'")),
    (lambda: m.weighted_rms(np.zeros(10), 100.0, "Wk"), ("fs:", "100", "Wk", "f2")),
    (lambda: m.weighted_rms(np.zeros(10), 1000.0, "Wz"), ("weighting name", "'Wz'", "Wk")),
    (lambda: m.vdv(np.zeros(10), "fast"), ("fs:", "'fast'")),
    (lambda: m.vdv(np.zeros(10), -1.0), ("fs:", "-1", "> 0")),
    (lambda: m.vdv(np.zeros(10), float("nan")), ("fs:", "nan")),
    (lambda: m.comfort_band(-0.1), ("a_w:", "-0.1")),
    (lambda: m.percent_change(None, 1.0), ("percent_change value:", "None")),
    (lambda: m.percent_change(1.0, "x"), ("percent_change reference:", "'x'")),
    (lambda: m.percent_change(np.inf, 1.0), ("percent_change value:", "inf")),
    (lambda: m.percent_change(1.0, 0.0), ("reference",)),
])
def test_scalar_metric_messages_name_the_argument(call, words: tuple[str, ...]) -> None:
    with pytest.raises(ParameterError) as info:
        call()
    msg = str(info.value)
    for w in words:
        assert w in msg, (w, msg)


@pytest.mark.parametrize(("omega", "q"), [(10.0, 0.3), (2.0, 0.5), (5.0, 0.7071), (1.0, 3.0)])
def test_pair_roots_against_numpy(omega: float, q: float) -> None:
    # p² + (ω/Q) p + ω²: real roots for Q < 1/2, a double root at 1/2, complex above
    got = np.sort_complex(m._pair(omega, q))
    want = np.sort_complex(np.roots([1.0, omega / q, omega**2]).astype(complex))
    np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-7 * omega)
    assert got.dtype == complex


def test_index_and_time_offset_of_the_time_base() -> None:
    # the first bad step is named by its own index, not the first step's
    t = TIME.copy()
    t[6] = t[5]
    with pytest.raises(ParameterError, match="at index 5"):
        _ride(time=t)
    # the rate does not depend on where the record starts (mean step from t[-1] − t[0])
    late = _ride(time=TIME + 100.0, body_acc=np.sin(2 * np.pi * 5 * TIME)[:, None]
                 * np.ones((1, 3)))
    early = _ride(body_acc=np.sin(2 * np.pi * 5 * TIME)[:, None] * np.ones((1, 3)))
    assert late.keys() == early.keys()
    for key, value in early.items():  # the rate differs by round-off only
        assert late[key] == (None if value is None else pytest.approx(value, rel=1e-9)), key
    # two samples are the shortest time base
    t2, fs = m._sampling_rate([0.5, 0.501])
    assert fs == pytest.approx(1000.0, rel=1e-12) and t2.size == 2


def test_boundary_values_of_the_other_arguments_are_accepted() -> None:
    # step times of exactly 0 s and static loads below 1 N are valid inputs
    out = _ride(step_times=np.array([0.0, 2e-5, 0.0]), static_tyre_loads=np.full(4, 0.5))
    assert out["control_step_time_median"] == 0.0
    with pytest.raises(ParameterError, match="at index 2"):
        _ride(step_times=np.array([0.5, 0.7, -1e-9]))
    # a valid 0 s before the negative one: the index is that of the negative value
    with pytest.raises(ParameterError, match=r"-1e-09\)? s at index 1"):
        _ride(step_times=np.array([0.0, -1e-9]))
    # the rate limit is printed with its value
    fs_min = m.MIN_FS_FACTOR * m.weighting_parameters("Wk").f2
    with pytest.raises(ParameterError, match=f"{fs_min:g} Hz"):
        _ride(time=np.arange(N) / 100.0)
    # vdv without a weighting accepts any positive rate, even below 1 Hz: (Σ a⁴/fs)^¼
    a = np.array([1.0, -2.0, 0.5])
    assert m.vdv(a, 0.5) == pytest.approx((np.sum(a**4) / 0.5) ** 0.25, rel=1e-12)


@pytest.mark.parametrize("call", [
    lambda: m.vdv(np.array([np.nan]), 100.0),
    lambda: m.weighted_acceleration(np.zeros((2, 2)), 1000.0, "Wk"),
    lambda: m.weighted_rms(np.array([np.inf]), 1000.0, "Wk"),
])
def test_signal_messages_name_the_signal(call) -> None:
    with pytest.raises(ParameterError, match=r"^signal: "):
        call()


def test_characteristic_frequencies_of_the_sections() -> None:
    # each section's pre-warping frequency is its own characteristic one: the pair's
    # natural frequency, and √(ω5 ω6) for the section of two pairs (ISO 2631-1 Wk/We)
    for name in ("Wk", "We"):
        prm = m.weighting_parameters(name)
        sections = m.iso2631_sections(name)
        for zeros, poles, _, w0 in sections:
            if zeros.size == 2 and poles.size == 2 and np.all(np.abs(zeros) > 0):
                assert w0 == pytest.approx(np.sqrt(np.abs(zeros[0]) * np.abs(poles[0])),
                                           rel=1e-12)
        if prm.f5 is not None:
            w56 = 2 * np.pi * np.sqrt(prm.f5 * prm.f6)
            assert any(s[3] == pytest.approx(w56, rel=1e-12) for s in sections)
