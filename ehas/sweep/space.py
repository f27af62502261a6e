"""The parameter box of a Monte Carlo sweep and its design of experiments.

A box is a set of relative deviations ``d`` of named physical parameters; the car as built
has each parameter times ``1 + d``.  Samples come from :mod:`scipy.stats.qmc` (a scrambled
Sobol sequence or a Latin hypercube) with a seed the caller sets.

==================  ==========================================================  ==========
name                what it scales                                              default
==================  ==========================================================  ==========
``sprung_mass``     body mass m_s                                               ±30 %
``inertia``         pitch and roll inertias J_y, J_x together                   ±20 %
``spring``          suspension spring rates, all corners together               ±20 %
``damper``          suspension damping, all corners together                    ±20 %
``flow_gain``       valve flow coefficient γ (actuator flow gain)               ±20 %
``supply_pressure`` supply pressure P_s                                         −20 … 0 %
``tyre_stiffness``  tyre stiffness, all corners together                        ±10 %
``unsprung_mass``   wheel masses, all corners together                          (off)
``bulk_modulus``    hydraulic compliance coefficient α = 4 β_e / V_t            (off)
==================  ==========================================================  ==========
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ehas.errors import ParameterError
from ehas.models.params import SuspensionParams

__all__ = ["PARAMETER_NAMES", "DEFAULT_RANGES", "ParameterBox", "apply_deviations",
           "sample_unit", "scale_unit"]

PARAMETER_NAMES: tuple[str, ...] = ("sprung_mass", "inertia", "spring", "damper", "flow_gain",
                                    "supply_pressure", "tyre_stiffness", "unsprung_mass",
                                    "bulk_modulus")
"""Every parameter a box may vary (module docstring)."""

DEFAULT_RANGES: Mapping[str, tuple[float, float]] = {
    "sprung_mass": (-0.30, 0.30), "inertia": (-0.20, 0.20), "spring": (-0.20, 0.20),
    "damper": (-0.20, 0.20), "flow_gain": (-0.20, 0.20), "supply_pressure": (-0.20, 0.0),
    "tyre_stiffness": (-0.10, 0.10)}
"""Relative deviations (low, high) of the default box."""


def _corners(values: tuple[float, ...], factor: float) -> tuple[float, ...]:
    return tuple(v * factor for v in values)


def apply_deviations(params: SuspensionParams, deviations: Mapping[str, float]
                     ) -> SuspensionParams:
    """The car as built: every named parameter times ``1 + deviation`` (validated).

    Raises ParameterError for an unknown name or a deviation that is not a finite
    number > −1.
    """
    f = {}
    for name, d in deviations.items():
        if name not in PARAMETER_NAMES:
            raise ParameterError(f"parameter box: unknown parameter {name!r}; allowed: "
                                 f"{', '.join(PARAMETER_NAMES)}")
        if not (isinstance(d, int | float) and math.isfinite(d) and d > -1.0):
            raise ParameterError(f"parameter box: deviation of {name} = {d!r}; allowed: a "
                                 "finite number > -1")
        f[name] = 1.0 + float(d)
    if not f:
        return params
    v, h = params.vehicle, params.hydraulics
    vehicle: dict[str, Any] = {}
    hydraulics: dict[str, Any] = {}
    if "sprung_mass" in f:
        vehicle["sprung_mass"] = v.sprung_mass * f["sprung_mass"]
    if "inertia" in f:
        vehicle["pitch_inertia"] = v.pitch_inertia * f["inertia"]
        vehicle["roll_inertia"] = v.roll_inertia * f["inertia"]
    for name, attr in (("spring", "spring_stiffness"), ("damper", "damping"),
                       ("tyre_stiffness", "tyre_stiffness"),
                       ("unsprung_mass", "unsprung_mass")):
        if name in f:
            vehicle[attr] = _corners(getattr(v, attr), f[name])
    if "flow_gain" in f:
        hydraulics["gamma"] = h.gamma * f["flow_gain"]
    if "supply_pressure" in f:
        hydraulics["supply_pressure"] = h.supply_pressure * f["supply_pressure"]
    if "bulk_modulus" in f:
        hydraulics["alpha"] = h.alpha * f["bulk_modulus"]
    return params.replace(vehicle=vehicle, hydraulics=hydraulics)


def sample_unit(method: str, dimension: int, n: int, seed: int) -> np.ndarray:
    """``n`` points of the unit cube ``[0, 1)^dimension`` by ``"sobol"`` or ``"lhs"``.

    Sobol: scrambled (Owen) with ``seed``; its balance holds for powers of two, other
    counts are allowed (the first ``n`` points).  LHS: scipy's Latin hypercube with
    ``seed``.
    """
    if method not in ("sobol", "lhs"):
        raise ParameterError(f"sweep.method = {method!r}; allowed: 'sobol', 'lhs'")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ParameterError(f"sweep.samples = {n!r}; allowed: an integer >= 1")
    if dimension == 0:
        return np.zeros((n, 0))
    # imported here: scipy.stats costs ~0.4 s, and a worker running tasks never samples
    from scipy.stats import qmc

    if method == "lhs":
        return qmc.LatinHypercube(d=dimension, seed=seed).random(n)
    with warnings.catch_warnings():  # "balance properties ... power of 2": documented above
        warnings.simplefilter("ignore", UserWarning)
        return qmc.Sobol(d=dimension, scramble=True, seed=seed).random(n)


def scale_unit(unit: np.ndarray, lows: np.ndarray, highs: np.ndarray,
               log: np.ndarray | None = None) -> np.ndarray:
    """Map unit-cube points to ``[low, high]`` per column (geometric where ``log``)."""
    lows, highs = np.asarray(lows, float), np.asarray(highs, float)
    log = np.zeros(lows.size, bool) if log is None else np.asarray(log, bool)
    out = lows + unit * (highs - lows)
    if log.any():
        lo, hi = np.log(lows[log]), np.log(highs[log])
        out[:, log] = np.exp(lo + unit[:, log] * (hi - lo))
    return out


@dataclass(frozen=True)
class ParameterBox:
    """Relative deviation ranges and the sampling of a Monte Carlo sweep."""

    ranges: Mapping[str, tuple[float, float]] = field(
        default_factory=lambda: dict(DEFAULT_RANGES))
    """Parameter name -> (low, high) relative deviation, low <= high, both > -1."""
    method: str = "sobol"
    """``"sobol"`` (scrambled Sobol) or ``"lhs"`` (Latin hypercube)."""
    seed: int = 0
    """Seed of the sampler."""

    def __post_init__(self) -> None:
        if not isinstance(self.ranges, Mapping):
            raise ParameterError(f"sweep.ranges must be a table, got {self.ranges!r}")
        clean = {}
        for name, pair in self.ranges.items():
            if name not in PARAMETER_NAMES:
                raise ParameterError(f"sweep.ranges: unknown parameter {name!r}; allowed: "
                                     f"{', '.join(PARAMETER_NAMES)}")
            try:
                low, high = (float(x) for x in pair)
            except (TypeError, ValueError):
                raise ParameterError(f"sweep.ranges.{name} = {pair!r}; allowed: [low, high] "
                                     "relative deviations") from None
            if not (math.isfinite(low) and math.isfinite(high) and -1.0 < low <= high):
                raise ParameterError(f"sweep.ranges.{name} = {pair!r}; allowed: "
                                     "-1 < low <= high, finite")
            clean[name] = (low, high)
        object.__setattr__(self, "ranges", clean)
        sample_unit(self.method, 0, 1, 0)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ParameterError(f"sweep.seed = {self.seed!r}; allowed: an integer")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.ranges)

    def sample(self, n: int) -> np.ndarray:
        """``(n, len(names))`` relative deviations."""
        return self.deviations(sample_unit(self.method, len(self.ranges), n, self.seed))

    def deviations(self, unit: np.ndarray) -> np.ndarray:
        """Relative deviations of unit-cube points ``(n, len(names))`` (each column mapped
        to its range); ``sample(n)`` is this of ``sample_unit(method, len(names), n,
        seed)``."""
        lows = np.array([r[0] for r in self.ranges.values()])
        highs = np.array([r[1] for r in self.ranges.values()])
        return scale_unit(unit, lows, highs)

    def replace(self, **changes: Any) -> ParameterBox:
        return dataclasses.replace(self, **changes)
