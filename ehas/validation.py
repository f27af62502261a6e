"""Validation of scalar inputs, shared by every layer.

Like :mod:`ehas.errors`, every layer (models, solvers, design, the workbench) may import this
module; it imports only :mod:`ehas.errors`, :mod:`math` and :mod:`numpy`.  Each check returns
the value as a Python ``float`` (or ``int``) or raises :class:`~ehas.errors.ParameterError`
with one message form::

    <owner>.<name> = <value> <unit>: allowed <what is allowed>

e.g. ``FOPIDSettings.dt = -0.001 s: allowed a finite number > 0 s``.  ``owner`` is the class
(or may be ``""`` for a plain function argument, then the message starts at ``<name>``).

Booleans are never accepted as numbers (``True`` is not a gain of 1), nor are strings.
NumPy scalars and zero-dimensional numeric arrays are.

Dataclass fields can carry their unit and range in their metadata (:func:`bounded`);
:func:`validate_fields` then checks every such field of an instance, which is how
:mod:`ehas.models.params` validates its parameter sets.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from ehas.errors import ParameterError

__all__ = [
    "real",
    "finite",
    "positive",
    "non_negative",
    "in_range",
    "integer_at_least",
    "integer_in_range",
    "shown",
    "bounded",
    "check_field",
    "validate_fields",
]

_INF = math.inf
_LONGEST_SHOWN_INTEGER = 30
"""Digits of the longest integer a message prints whole (a 300-digit TOML integer is
described by its length)."""


def _label(owner: str, name: str) -> str:
    return f"{owner}.{name}" if owner else name


def shown(value: Any) -> str:
    """The value as a user reads it in a message: ``-1.0``, not ``np.float64(-1.0)``; an
    integer of more than 30 digits as ``an integer of N digits``."""
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value.item()
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, int) and not isinstance(value, bool):
        digits = len(str(abs(value)))
        if digits > _LONGEST_SHOWN_INTEGER:
            return f"an integer of {digits} digits"
    return repr(value)


def _suffix(unit: str) -> str:
    return f" {unit}" if unit else ""


def _is_number(value: Any) -> bool:
    if isinstance(value, bool | np.bool_):
        return False
    if isinstance(value, int | float | np.integer | np.floating):
        return True
    return (isinstance(value, np.ndarray) and value.ndim == 0
            and value.dtype.kind in "iuf")


def _fail(owner: str, name: str, value: Any, allowed: str, unit: str = "") -> ParameterError:
    text = shown(value)
    if _is_number(value):
        text += _suffix(unit)
    else:
        text += f" (of type {type(value).__name__})"
    return ParameterError(f"{_label(owner, name)} = {text}: allowed {allowed}")


def real(owner: str, name: str, value: Any, *, unit: str = "") -> float:
    """``value`` as a float; any real number, including ±inf and NaN, but no bool or str."""
    if not _is_number(value):
        raise _fail(owner, name, value, f"a real number{_suffix(unit)}", unit)
    return float(value)


def _range_text(name: str, low: float, high: float, low_open: bool, high_open: bool,
                unit: str) -> str:
    lo_rel = "<" if low_open else "<="
    hi_rel = "<" if high_open else "<="
    if low > -_INF and high < _INF:
        return f"{low:g} {lo_rel} {name} {hi_rel} {high:g}{_suffix(unit)}"
    if low > -_INF:
        return f"a finite number {'>' if low_open else '>='} {low:g}{_suffix(unit)}"
    if high < _INF:
        return f"a finite number {hi_rel} {high:g}{_suffix(unit)}"
    return f"a finite number{_suffix(unit)}"


def in_range(owner: str, name: str, value: Any, low: float = -_INF, high: float = _INF, *,
             low_open: bool = False, high_open: bool = False, unit: str = "") -> float:
    """``value`` as a finite float in ``[low, high]`` (an end is excluded when ``*_open``).

    Parameters
    ----------
    owner, name : str
        Where the value belongs (class and field), for the message.
    value : number
        The value received.
    low, high : float
        Bounds of the allowed interval, in the unit of ``value``; ±inf for none.
    low_open, high_open : bool
        Exclude the bound itself.
    unit : str
        Unit of ``value``, printed in the message.

    Raises
    ------
    ParameterError
        If ``value`` is not a number (bools and strings are not), is not finite, or lies
        outside the interval.
    """
    base = _range_text(name, low, high, low_open, high_open, unit)
    if not _is_number(value):
        raise _fail(owner, name, value, base, unit)
    try:
        v = float(value)
    except OverflowError:  # an integer beyond the floats' range
        raise _fail(owner, name, value, base, unit) from None
    below = v < low or (low_open and v == low)
    above = v > high or (high_open and v == high)
    if not math.isfinite(v) or below or above:
        raise _fail(owner, name, value, base, unit)
    return v


def finite(owner: str, name: str, value: Any, *, unit: str = "") -> float:
    """``value`` as a finite float (see :func:`in_range`)."""
    return in_range(owner, name, value, unit=unit)


def positive(owner: str, name: str, value: Any, *, unit: str = "") -> float:
    """``value`` as a finite float > 0 (see :func:`in_range`)."""
    return in_range(owner, name, value, 0.0, low_open=True, unit=unit)


def non_negative(owner: str, name: str, value: Any, *, unit: str = "") -> float:
    """``value`` as a finite float >= 0 (see :func:`in_range`)."""
    return in_range(owner, name, value, 0.0, unit=unit)


def integer_at_least(owner: str, name: str, value: Any, low: int) -> int:
    """``value`` as an ``int`` >= ``low``; an integral float such as ``2.0`` is refused.

    Raises
    ------
    ParameterError
        If ``value`` is not an integer (bools are not) or is below ``low``.
    """
    allowed = f"an integer >= {low}"
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise ParameterError(f"{_label(owner, name)} = {shown(value)} (of type "
                             f"{type(value).__name__}): allowed {allowed}")
    if int(value) < low:
        raise ParameterError(f"{_label(owner, name)} = {shown(value)}: allowed {allowed}")
    return int(value)


def integer_in_range(owner: str, name: str, value: Any, low: int, high: int) -> int:
    """``value`` as an ``int`` in [``low``, ``high``]; bools, floats and strings are refused.

    Raises
    ------
    ParameterError
        If ``value`` is not an integer or lies outside the interval.
    """
    allowed = f"an integer in [{low}, {high}]"
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise ParameterError(f"{_label(owner, name)} = {shown(value)} (of type "
                             f"{type(value).__name__}): allowed {allowed}")
    if not low <= int(value) <= high:
        raise ParameterError(f"{_label(owner, name)} = {shown(value)}: allowed {allowed}")
    return int(value)


def bounded(unit: str, low: float = -_INF, high: float = _INF, *, low_open: bool = True,
            high_open: bool = False, **extra: Any) -> dict[str, Any]:
    """Field metadata for :func:`validate_fields`: unit and allowed interval.

    The default interval ``(low, high]`` is the one of :mod:`ehas.models.params`; ``extra``
    entries (a source, a per-corner flag) are kept alongside for the field's owner.
    """
    return {"unit": unit, "range": (low, high), "low_open": low_open,
            "high_open": high_open, **extra}


def check_field(owner: str, name: str, value: Any, meta: Mapping[str, Any]) -> float:
    """Check one value against the ``unit``/``range`` metadata made by :func:`bounded`."""
    low, high = meta["range"]
    return in_range(owner, name, value, low, high, low_open=meta.get("low_open", True),
                    high_open=meta.get("high_open", False), unit=meta.get("unit", ""))


def validate_fields(instance: Any) -> None:
    """Check every field of a dataclass instance whose metadata carries a ``range``.

    A field whose metadata also gives a ``length`` must hold that many numbers (a tuple or a
    list), each checked (named ``field[i]``) and stored back as a tuple of floats; any other
    checked field must hold one number, stored back as a float.  Works on frozen
    dataclasses (call it from ``__post_init__``).

    Raises
    ------
    ParameterError
        Naming the first field that fails, its value and what is allowed.
    """
    owner = type(instance).__name__
    for f in dataclasses.fields(instance):
        meta = f.metadata
        if "range" not in meta:
            continue
        value = getattr(instance, f.name)
        length = meta.get("length")
        checked: Any
        if length is None:
            checked = check_field(owner, f.name, value, meta)
        elif isinstance(value, tuple | list) and len(value) == length:
            checked = tuple(check_field(owner, f"{f.name}[{i}]", v, meta)
                            for i, v in enumerate(value))
        else:
            raise ParameterError(f"{_label(owner, f.name)} = {shown(value)}: allowed {length} "
                                 f"numbers{_suffix(meta.get('unit', ''))}")
        object.__setattr__(instance, f.name, checked)
