"""Resource and numerics guards of a run, checked before any work starts.

:func:`check_run` refuses, with a :class:`~ehas.errors.ParameterError` naming the field to
change, a run that

* would need more memory than ``[study] memory_budget_mb`` (:func:`estimate_run`: the
  road sampled at ``plant_dt``, the road grid the simulator builds from it, and the
  recorded states, commands and signals at ``control_dt``);
* has fewer than :data:`MIN_TICKS` controller ticks (its metrics say nothing);
* sees a flat road from start to end (a bump that is reached after the run has ended:
  every metric would be zero);
* integrates the plant with an RK4 step ``plant_dt`` outside RK4's stability region for
  the linearised plant's fastest decaying mode (:func:`rk4_check`): the run would diverge
  and be reported as a controller runaway.  The message names the state of that mode, the
  parameter that sets it, and the largest stable ``plant_dt``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ehas.errors import ParameterError
from ehas.solvers.plant import ODEPlant
from ehas.solvers.stability import RK4_REAL_AXIS_LIMIT, rk4_max_step

__all__ = ["MIN_TICKS", "DEFAULT_MEMORY_BUDGET_MB", "RunEstimate", "estimate_run",
           "check_run", "check_road", "rk4_check", "RK4Check", "require_rk4_stable"]

MIN_TICKS = 10
"""Fewest controller ticks of a run whose metrics mean anything."""
DEFAULT_MEMORY_BUDGET_MB = 4096.0
"""Default ``[study] memory_budget_mb`` [MiB]: a run estimated above it is refused."""

# Copies of each stored float at the peak (the road is generated, interpolated and
# regridded; the records are chunked, then stacked).  Conservative: a passive iso-C run of
# 100 s grew ru_maxrss by 146 MB against 353 MB estimated (2.4x over).
_ROAD_COPIES = 6.0
_RECORD_COPIES = 2.5

_STATE_PARAMETER = (("x_v", "[hydraulics] spool_time_constant"),
                    ("U_", "[hydraulics] alpha, beta, gamma (the pressure-force dynamics)"),
                    ("z_u", "[vehicle] tyre_stiffness or unsprung_mass"),
                    ("", "[vehicle] spring_stiffness, damping or the masses"))


@dataclass(frozen=True)
class RunEstimate:
    """Samples and memory of one run."""

    plant_steps: int
    """RK4 steps of the plant (duration / plant_dt)."""
    ticks: int
    """Controller ticks (duration / control_dt)."""
    bytes: float
    """Estimated peak memory of the run's arrays [B]."""


def estimate_run(plant: ODEPlant, duration: float, plant_dt: float, control_dt: float
                 ) -> RunEstimate:
    """The plant steps, controller ticks and peak array memory of a run.

    Parameters
    ----------
    plant : ODEPlant
        Gives the sizes of the road, state, command and recorded signals.
    duration, plant_dt, control_dt : float
        Run length, RK4 step and controller tick [s].
    """
    steps = math.ceil((duration + 0.01) / plant_dt)
    ticks = math.floor(duration / control_dt + 1e-9)
    per_tick = (plant.n_states + plant.n_inputs + plant.n_road
                + sum(s.size for s in plant.recorded_signals))
    road = 8.0 * _ROAD_COPIES * (plant.n_road + 1) * (steps + ticks)
    records = 8.0 * _RECORD_COPIES * per_tick * ticks
    return RunEstimate(steps, ticks, road + records)


def check_run(plant: ODEPlant, *, duration: float, plant_dt: float, control_dt: float,
              budget_mb: float, duration_field: str = "duration") -> RunEstimate:
    """Refuse a run that is too short or over the memory budget (module docstring)."""
    est = estimate_run(plant, duration, plant_dt, control_dt)
    if est.ticks < MIN_TICKS:
        raise ParameterError(
            f"{duration_field} = {duration:g} s gives {est.ticks} controller tick(s) of "
            f"{control_dt:g} s; allowed: at least {MIN_TICKS} ticks "
            f"({duration_field} >= {MIN_TICKS * control_dt:g} s)")
    mb = est.bytes / 2 ** 20
    if mb > budget_mb:
        raise ParameterError(
            f"a run of {duration:g} s ({duration_field}) at study.plant_dt = {plant_dt:g} s "
            f"takes {est.plant_steps:.3g} plant steps and about {mb:,.0f} MB, over the "
            f"budget study.memory_budget_mb = {budget_mb:g}; allowed: raise study.plant_dt, "
            f"shorten {duration_field}, or raise study.memory_budget_mb")
    return est


def check_road(heights: np.ndarray, *, scenario: str, speed_kmh: float, duration: float,
               speed_field: str = "speed_kmh", duration_field: str = "duration") -> None:
    """Refuse a road that is flat under every wheel for the whole run (nothing to see)."""
    q = np.asarray(heights, dtype=float)
    if q.size and float(np.ptp(q)) == 0.0:
        raise ParameterError(
            f"scenario {scenario!r} at {speed_field} = {speed_kmh:g} km/h over "
            f"{duration_field} = {duration:g} s: the road is flat under every wheel for the "
            "whole run (the wheels do not reach the bump), so every metric would be 0; "
            f"allowed: a faster {speed_field} or a longer {duration_field}")


@dataclass(frozen=True)
class RK4Check:
    """RK4 stability of the plant's linearisation at rest."""

    plant_dt: float
    """The RK4 step [s]."""
    max_stable_dt: float
    """Largest stable RK4 step for every decaying mode [s]."""
    eigenvalue: complex | None
    """The mode that sets it [1/s]."""
    state: str
    """The state that dominates that mode."""
    parameter: str
    """The parameter that sets that mode."""

    @property
    def stable(self) -> bool:
        """True when ``plant_dt`` is inside RK4's stability region for every mode."""
        return self.plant_dt <= self.max_stable_dt

    @property
    def margin(self) -> float:
        """``max_stable_dt / plant_dt`` (> 1 is stable)."""
        return self.max_stable_dt / self.plant_dt

    def describe(self) -> str:
        """One line: the mode, its state and parameter, and the step limit."""
        lam = self.eigenvalue
        shown = "none" if lam is None else (f"{lam.real:.4g}" if lam.imag == 0 else
                                            f"{lam.real:.4g}{lam.imag:+.4g}j")
        return (f"fastest-limiting mode lambda = {shown} 1/s (state {self.state}, set by "
                f"{self.parameter}); RK4 is stable for plant_dt <= {self.max_stable_dt:.3g} s "
                f"(|lambda h| <= {RK4_REAL_AXIS_LIMIT:.3f} on the real axis); plant_dt = "
                f"{self.plant_dt:g} s")


def rk4_check(plant: ODEPlant, plant_dt: float) -> RK4Check:
    """RK4 stability of the plant linearised at its rest equilibrium (zero input and road)."""
    f = plant.dynamics()
    x = ca.MX.sym("x", plant.n_states)
    jac = ca.Function("A", [x], [ca.jacobian(f(x, np.zeros(plant.n_inputs),
                                                 np.zeros(plant.n_road)), x)])
    a = np.array(jac(np.asarray(plant.equilibrium(), float)).full(), dtype=float)
    values, vectors = np.linalg.eig(a)
    h_max, lam = rk4_max_step(values)
    state, parameter = "-", "-"
    if lam is not None:
        k = int(np.argmin(np.abs(values - lam)))
        scales = np.maximum(np.abs(np.asarray(plant.state_scales(), float)), 1e-300)
        state = str(plant.state_names[int(np.argmax(np.abs(vectors[:, k]) / scales))])
        parameter = next(p for prefix, p in _STATE_PARAMETER if state.startswith(prefix))
    return RK4Check(float(plant_dt), h_max, lam, state, parameter)


def require_rk4_stable(plant: ODEPlant, plant_dt: float) -> RK4Check:
    """:func:`rk4_check`, raising ParameterError (naming the parameter) when unstable."""
    check = rk4_check(plant, plant_dt)
    if not check.stable:
        raise ParameterError(
            f"study.plant_dt = {plant_dt:g} s is outside RK4's stability region for this "
            f"plant: {check.describe()}; allowed: study.plant_dt <= "
            f"{check.max_stable_dt:.3g} s, or a slower mode ({check.parameter})")
    return check
