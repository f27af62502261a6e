"""The shared validator: accepted values come back as Python numbers, refused ones raise
ParameterError whose message names owner.field, the value received and what is allowed."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ehas.errors import ParameterError
from ehas.validation import (
    bounded,
    finite,
    in_range,
    integer_at_least,
    non_negative,
    positive,
    real,
    validate_fields,
)


def test_accepted_values_come_back_as_python_numbers() -> None:
    for value in (2, 2.0, np.float64(2.0), np.int32(2), np.array(2.0)):
        out = positive("Owner", "x", value)
        assert out == 2.0 and type(out) is float
    assert non_negative("", "x", 0) == 0.0
    assert finite("", "x", -3.5) == -3.5
    assert integer_at_least("", "n", np.int64(3), 1) == 3
    assert type(integer_at_least("", "n", np.int64(3), 1)) is int
    assert math.isinf(real("", "x", math.inf))


@pytest.mark.parametrize("value", [True, False, np.bool_(True), "1.0", None, [1.0],
                                   np.array([1.0]), 1j])
def test_non_numbers_and_booleans_are_refused(value: object) -> None:
    with pytest.raises(ParameterError, match=r"^Owner\.x = .*\(of type \w+\): allowed"):
        finite("Owner", "x", value)
    with pytest.raises(ParameterError, match="allowed an integer >= 0"):
        integer_at_least("Owner", "n", value, 0)


@pytest.mark.parametrize(("check", "value", "message"), [
    (positive, 0.0, "FOPIDSettings.dt = 0.0 s: allowed a finite number > 0 s"),
    (positive, -1, "FOPIDSettings.dt = -1 s: allowed a finite number > 0 s"),
    (positive, math.nan, "FOPIDSettings.dt = nan s: allowed a finite number > 0 s"),
    (positive, np.float64(-2.0), "FOPIDSettings.dt = -2.0 s: allowed a finite number > 0 s"),
    (non_negative, -1e-9, "FOPIDSettings.dt = -1e-09 s: allowed a finite number >= 0 s"),
    (finite, math.inf, "FOPIDSettings.dt = inf s: allowed a finite number s"),
])
def test_messages_name_owner_field_value_and_range(check, value, message) -> None:
    with pytest.raises(ParameterError) as info:
        check("FOPIDSettings", "dt", value, unit="s")
    assert str(info.value) == message


def test_interval_ends_open_and_closed() -> None:
    # [0, 1]: both ends in; (0, 1]: zero out; [0, 1): one out.
    assert in_range("", "f", 0.0, 0.0, 1.0) == 0.0
    assert in_range("", "f", 1.0, 0.0, 1.0) == 1.0
    with pytest.raises(ParameterError, match=r"^f = 0\.0: allowed 0 < f <= 1$"):
        in_range("", "f", 0.0, 0.0, 1.0, low_open=True)
    with pytest.raises(ParameterError, match=r"^f = 1\.0: allowed 0 <= f < 1$"):
        in_range("", "f", 1.0, 0.0, 1.0, high_open=True)
    with pytest.raises(ParameterError, match=r"^f = 1\.5: allowed a finite number <= 1$"):
        in_range("", "f", 1.5, high=1.0)


def test_integer_at_least_refuses_integral_floats_and_small_values() -> None:
    with pytest.raises(ParameterError, match=r"^order = 2\.0 \(of type float\): allowed an "
                                             r"integer >= 1$"):
        integer_at_least("", "order", 2.0, 1)
    with pytest.raises(ParameterError, match=r"^Settings\.order = 0: allowed an integer >= 1$"):
        integer_at_least("Settings", "order", 0, 1)


@dataclasses.dataclass(frozen=True)
class _Box:
    mass: float = dataclasses.field(default=1.0, metadata=bounded("kg", 0.0, 10.0))
    corners: tuple[float, ...] = dataclasses.field(default=(1.0, 2.0),
                                                   metadata=bounded("m", 0.0, 5.0, length=2))
    label: str = "free"  # no range: not checked

    def __post_init__(self) -> None:
        validate_fields(self)


def test_field_metadata_validator() -> None:
    box = _Box(mass=np.float64(3.0), corners=[1, 2])
    assert box.mass == 3.0 and type(box.mass) is float
    assert box.corners == (1.0, 2.0) and isinstance(box.corners, tuple)
    # bounded() defaults to (low, high]: the upper bound is allowed, the lower is not.
    assert _Box(mass=10.0).mass == 10.0
    with pytest.raises(ParameterError, match=r"^_Box\.mass = 0\.0 kg: allowed 0 < mass <= 10 kg$"):
        _Box(mass=0.0)
    with pytest.raises(ParameterError, match=r"^_Box\.corners\[1\] = 6\.0 m: allowed"):
        _Box(corners=(1.0, 6.0))
    with pytest.raises(ParameterError, match=r"_Box\.mass = True"):
        _Box(mass=True)
    # a sequence where one number is expected, or the wrong count, is refused
    with pytest.raises(ParameterError, match=r"^_Box\.mass = \(1\.0, 2\.0\) \(of type tuple\)"):
        _Box(mass=(1.0, 2.0))
    with pytest.raises(ParameterError, match=r"^_Box\.corners = \(1\.0,\): allowed 2 numbers m$"):
        _Box(corners=(1.0,))
