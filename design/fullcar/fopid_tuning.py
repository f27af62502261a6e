r"""Force-tracking rig and tuning of the FOPID (and integer PID) force loop of the EH corners.

The rig (docs/theory/equations.md §2 and §7) runs, per corner, the chain

    desired force → feedback (FOPID / PID) → valve servo → spool → cylinder

on the full nonlinear EH plant (``Plant(params, "eh")``, load-pressure cylinder with the
clipped orifice drop), the car standing on a flat road (or on any road input).  The valve
servo is that of the cascade (:class:`~ehas.design.fullcar.force_loop.ValveServo`, default
settings unless stated): the feedback acts through its closed spool loop, so tuned gains
belong to a servo setting.  The desired
forces come from a force-demand outer controller, a
:class:`~ehas.design.fullcar.force_loop.ForceController` whose law state is a tick counter:

* :class:`StepDemand`: force steps of a stated size at staggered times per corner;
* :class:`RandomDemand`: a seeded, band-limited random demand (a sum of sinusoids with
  random frequencies in a band and random phases, faded in).

Every run goes through :func:`ehas.solvers.integrate.simulate` (the compiled loop).

Tuning
------
:func:`tune_fopid` minimises

.. math::

    J = w_s \frac{1}{n_s}\sum_k \frac{\int_{t_k}^{t_k + T_h} (t - t_k)\,|e|\,dt}
                                   {|\Delta F_k|\,T_r^2}
        + w_r \frac{\int t\,|e|\,dt}{\int t\,|F_d|\,dt}
        + w_o\,\overline{\mathrm{OS}} + w_{sat}\, f_{sat}

over :math:`(\hat K_P, \hat K_I, \hat K_D, \lambda, \mu)`: the mean step ITAE normalised by
that of a first-order lag with time constant :math:`T_r` (:math:`\int t A e^{-t/T} dt = A
T^2`, so a value of 1 is a 10 ms lag for the default :math:`T_r`), the time-weighted
absolute error of the random demand relative to the demand itself (1 for no tracking at
all), the mean step overshoot (as a fraction: an ITAE alone tolerates a fast but ringing
response), and the fraction of (sample, corner) pairs with the valve command at its limit.
The gains are dimensionless, normalised by the flow gain K_f and the oil-column frequency
ω_h (:func:`ehas.design.fopid.force_gains`).

Cost of one evaluation and the choice made: every gain set changes the constants of the
generated C, so a plain FOPID costs fresh compilations per evaluation (measured on the seed
car, step and random runs: 1.8–3.2 s per evaluation with a plain FOPID, 0.30–0.35 s with
the parametric twin).  Here the controller's coefficients travel as constant *law states*
(:class:`ParametricFOPID`: K_P, K_I, k_aw and all second-order-section coefficients), so
the generated C depends only on the number of sections; one compilation serves every
(K_P, K_I, K_D, λ, μ) of a tuning run (and the on-disk cache serves the reruns).  The
parametric step performs the same floating-point operations as
:meth:`ehas.design.fopid.FOPID.casadi_step` (checked in the tests).

The optimiser is Nelder–Mead (``scipy.optimize.minimize``, bounded) on
``(log10 K̂_P, log10 K̂_I, log10 K̂_D, λ, μ)`` from fixed starting points: deterministic, so a
rerun with the same seed gives the same result.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
import scipy.optimize as spo

from ehas.design.fopid import FOPID, FOPIDGains
from ehas.design.fullcar.baselines import Passive
from ehas.design.fullcar.force_fopid import force_fopid, force_gains
from ehas.design.fullcar.force_loop import (
    ForceFeedback,
    ValveServo,
    for_plant,
    force_block,
    force_law_function,
)
from ehas.errors import DesignError, ParameterError, SimulationError
from ehas.models.params import SuspensionParams
from ehas.models.plant import Plant
from ehas.models.road import RoadProfile
from ehas.models.vehicle import N_BODY_STATES
from ehas.solvers.block import CasadiBlock
from ehas.solvers.integrate import (
    SimulationResult,
    SimulationSettings,
    simulate,
)
from ehas.solvers.modes import sampled_loop_matrix
from ehas.validation import non_negative, positive

__all__ = [
    "StepDemand",
    "RandomDemand",
    "StepEvent",
    "ParametricFOPID",
    "ForceTrackingRig",
    "TrackingRun",
    "StepResponse",
    "StepFigures",
    "step_figures",
    "random_tracking_error",
    "TuningCriterion",
    "CriterionValue",
    "loop_modes",
    "loop_is_stable",
    "evaluate_criterion",
    "TuningBounds",
    "TuningResult",
    "FOPID_STARTS",
    "PID_STARTS",
    "tune_fopid",
    "tune_pid",
    "flat_road",
]


def flat_road(duration: float, speed: float = 10.0) -> RoadProfile:
    """A flat road (zero height under all four wheels) lasting ``duration`` [s]."""
    duration = positive("flat_road", "duration", duration)
    return RoadProfile(time=np.array([0.0, duration]), heights=np.zeros((2, 4)),
                       speed=speed, description="flat road")


# ----------------------------------------------------------------------------- demands
class _TimedDemand:
    """A force-demand law ``F_d(t)``; its law state is the tick counter k (t = k·dt)."""

    name = "force-demand"
    sample_time: float = 1e-3

    def _forces(self, t: Any) -> Any:  # pragma: no cover - abstract
        raise TypeError(f"{type(self).__name__} must implement _forces()")

    def initial_law_state(self) -> np.ndarray:
        """The tick counter starts at 0."""
        return np.zeros(1)

    def force_law(self) -> ca.Function:
        """``(law_state (1), body_state (14), road (4)) -> (law_state_next, force (4))``."""
        return force_law_function(
            f"force_{self.name.replace('-', '_')}", 1,
            lambda c, xb, q: (c + 1.0, self._forces(c[0] * self.sample_time)))

    def block(self) -> CasadiBlock:
        """The demand as a force-law block (``body_state``, ``road`` -> ``force``)."""
        return force_block(self)

    def demand(self, n_ticks: int) -> np.ndarray:
        """Desired forces at the ticks 0 … n_ticks−1, shape (n_ticks, 4) [N].

        Evaluated from :meth:`force_law` itself, so the numbers are those of the loop.
        """
        if isinstance(n_ticks, bool) or not isinstance(n_ticks, int | np.integer) \
                or n_ticks < 1:
            raise ParameterError(f"n_ticks must be an integer >= 1, got {n_ticks!r}")
        law = self.force_law().map(int(n_ticks))
        k = np.arange(int(n_ticks), dtype=float)[None, :]
        _, force = law(k, np.zeros((N_BODY_STATES, int(n_ticks))), np.zeros((4, int(n_ticks))))
        return np.array(force, dtype=float).T


@dataclass(frozen=True)
class StepEvent:
    """One step of a :class:`StepDemand`."""

    time: float
    """Step time [s]."""
    corner: int
    """Corner index 0…3 (FL, FR, RL, RR)."""
    before: float
    """Demand before the step [N]."""
    after: float
    """Demand after the step [N]."""
    end: float
    """End of the evaluation window (next change of this corner, or the run end) [s]."""


@dataclass(frozen=True)
class StepDemand(_TimedDemand):
    """Staggered force steps: corner c steps to ``sign_c · size`` at ``first + c·stagger``
    and back to zero ``hold`` later (signs +, −, +, − for FL, FR, RL, RR), so that every
    corner makes one step away from zero and one back, in both directions over the car.

    The steps overlap in time, so each corner also sees the body motion that the others
    cause (the coupling through the car is part of the test).
    """

    size: float = 2000.0
    """Step size |ΔF| [N], > 0."""
    first: float = 0.05
    """Time of the first step (corner 1) [s], >= 0."""
    stagger: float = 0.1
    """Delay between the steps of consecutive corners [s], >= 0."""
    hold: float = 0.3
    """Time each level is held, also the evaluation window of a step [s], > 0."""
    sample_time: float = 1e-3
    """Controller tick [s], > 0."""

    name = "force-steps"

    def __post_init__(self) -> None:
        positive("StepDemand", "size", self.size)
        non_negative("StepDemand", "first", self.first)
        non_negative("StepDemand", "stagger", self.stagger)
        positive("StepDemand", "hold", self.hold)
        positive("StepDemand", "sample_time", self.sample_time)
        if self.hold < 10 * self.sample_time:
            raise ParameterError(f"StepDemand.hold must be >= 10 sample times "
                                 f"({10 * self.sample_time!r} s), got {self.hold!r}")

    @property
    def signs(self) -> tuple[float, ...]:
        """Direction of the first step of each corner."""
        return (1.0, -1.0, 1.0, -1.0)

    @property
    def duration(self) -> float:
        """Run length covering every evaluation window [s]."""
        return self.first + 3 * self.stagger + 2 * self.hold

    def events(self) -> tuple[StepEvent, ...]:
        """All steps, sorted by time."""
        out = []
        for c in range(4):
            on = self.first + c * self.stagger
            level = self.signs[c] * self.size
            out.append(StepEvent(on, c, 0.0, level, on + self.hold))
            out.append(StepEvent(on + self.hold, c, level, 0.0, on + 2 * self.hold))
        return tuple(sorted(out, key=lambda e: (e.time, e.corner)))

    def _forces(self, t: Any) -> Any:
        half = 0.5 * self.sample_time  # a step at t_s is seen from the tick nearest t_s on
        rows = []
        for c in range(4):
            on = self.first + c * self.stagger
            up = ca.if_else(t >= on - half, 1.0, 0.0)
            down = ca.if_else(t >= on + self.hold - half, 1.0, 0.0)
            rows.append(self.signs[c] * self.size * (up - down))
        return ca.vertcat(*rows)


@dataclass(frozen=True)
class RandomDemand(_TimedDemand):
    r"""Seeded band-limited random force demand, independent per corner.

    .. math:: F_c(t) = w(t) \sum_{j=1}^{K} a \sin(2\pi f_j t + \varphi_{cj}),\qquad
              a = F_{rms}\sqrt{2/K}

    with the frequencies :math:`f_j` drawn uniformly in the band (shared by the corners),
    the phases :math:`\varphi_{cj}` uniformly in [0, 2π), all from
    ``numpy.random.default_rng(seed)``, and the fade-in
    :math:`w(t) = \tfrac12 (1 - \cos(\pi \min(t/T_f, 1)))`.  After the fade-in the RMS over
    a long record is :math:`F_{rms}` (distinct frequencies).
    """

    rms: float = 1000.0
    """RMS of the demand per corner after the fade-in [N], > 0."""
    band_low: float = 0.5
    """Lower edge of the frequency band [Hz], > 0."""
    band_high: float = 5.0
    """Upper edge of the frequency band [Hz], > band_low."""
    components: int = 16
    """Number K of sinusoids, >= 1."""
    duration: float = 2.0
    """Run length [s], > fade."""
    fade: float = 0.1
    """Fade-in time T_f [s], > 0."""
    seed: int = 0
    """Seed of ``numpy.random.default_rng`` for the frequencies and phases."""
    sample_time: float = 1e-3
    """Controller tick [s], > 0."""

    name = "force-random"

    def __post_init__(self) -> None:
        positive("RandomDemand", "rms", self.rms)
        lo = positive("RandomDemand", "band_low", self.band_low)
        hi = positive("RandomDemand", "band_high", self.band_high)
        if hi <= lo:
            raise ParameterError(f"RandomDemand.band_high must be > band_low = {lo!r} Hz, "
                                 f"got {self.band_high!r}")
        if isinstance(self.components, bool) or not isinstance(self.components, int) \
                or self.components < 1:
            raise ParameterError(f"RandomDemand.components must be an integer >= 1, got "
                                 f"{self.components!r}")
        fade = positive("RandomDemand", "fade", self.fade)
        if positive("RandomDemand", "duration", self.duration) <= fade:
            raise ParameterError(f"RandomDemand.duration must be > fade = {fade!r} s, got "
                                 f"{self.duration!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer):
            raise ParameterError(f"RandomDemand.seed must be an integer, got {self.seed!r}")
        positive("RandomDemand", "sample_time", self.sample_time)

    def draws(self) -> tuple[np.ndarray, np.ndarray]:
        """Frequencies (K,) [Hz] and phases (4, K) [rad] of the seeded draw."""
        rng = np.random.default_rng(int(self.seed))
        freqs = rng.uniform(self.band_low, self.band_high, self.components)
        phases = rng.uniform(0.0, 2.0 * math.pi, (4, self.components))
        return freqs, phases

    def _forces(self, t: Any) -> Any:
        freqs, phases = self.draws()
        amp = self.rms * math.sqrt(2.0 / self.components)
        fade = 0.5 * (1.0 - ca.cos(math.pi * ca.fmin(t / self.fade, 1.0)))
        rows = []
        for c in range(4):
            total = 0.0
            for f, ph in zip(freqs, phases[c], strict=True):
                total = total + ca.sin(2.0 * math.pi * float(f) * t + float(ph))
            rows.append(amp * fade * total)
        return ca.vertcat(*rows)


# ------------------------------------------------------------------ parametric FOPID
def _cascade(coefficients: Sequence[Any], states: Sequence[Any], x: Any
             ) -> tuple[Any, list[Any]]:
    """FOPID's second-order sections (DF2T) on symbolic rows (b0, b1, b2, a1, a2)."""
    rows = [(*coefficients[5 * i:5 * i + 3], 1.0, *coefficients[5 * i + 3:5 * i + 5])
            for i in range(len(coefficients) // 5)]
    return FOPID._cascade(tuple(rows), list(states), x)


class ParametricFOPID:
    """A :class:`~ehas.design.fopid.FOPID` whose coefficients are constant law states.

    The flat state is ``[filter states of the 4 channels (layout of FOPID.state),
    K_P, K_I, k_aw, section coefficients]``; the coefficients pass through the step unchanged.
    The compiled step therefore depends only on the number of sections, not on the gains
    or orders, and one compilation serves a whole tuning run.  The arithmetic is that of
    :meth:`FOPID.casadi_step` under back-calculation anti-windup with K_I > 0.

    Parameters
    ----------
    controller : FOPID
        The controller whose coefficients are loaded (its settings must use
        back-calculation with ``aw_gain > 0``, and K_I > 0).
    """

    name = "fopid"

    def __init__(self, controller: FOPID) -> None:
        if not isinstance(controller, FOPID):
            raise ParameterError(f"controller must be a FOPID, got {type(controller).__name__}")
        s = controller.settings
        if s.anti_windup != "back-calculation" or s.aw_gain == 0.0:
            raise ParameterError("ParametricFOPID needs back-calculation anti-windup with "
                                 f"aw_gain > 0, got {s.anti_windup!r} with aw_gain "
                                 f"{s.aw_gain!r}")
        if controller.gains.ki == 0.0:
            raise ParameterError("ParametricFOPID needs K_I > 0, got 0")
        self.controller = controller
        self.name = controller.name
        self.n_channels = controller.n_channels
        self.sections = (len(controller.sos_i), len(controller.sos_d))
        rows_i = controller.sos_i[:, [0, 1, 2, 4, 5]].ravel()
        rows_d = controller.sos_d[:, [0, 1, 2, 4, 5]].ravel()
        self.parameters = np.concatenate([[controller.gains.kp, controller.gains.ki,
                                           s.aw_gain], rows_i, rows_d])

    @property
    def n_filter_states(self) -> int:
        """Filter and anti-windup states of all channels."""
        return self.controller.n_states

    def initial_state(self) -> np.ndarray:
        """Filters at rest, followed by the coefficients."""
        return np.concatenate([np.zeros(self.n_filter_states), self.parameters])

    def casadi_step(self) -> ca.Function:
        """``(state, error (n_channels)) -> (state_next, command (n_channels))``."""
        s = self.controller.settings
        n_i, n_d = self.sections
        per = 2 * n_i + 2 * n_d + 1
        n_x = self.n_filter_states
        n_p = self.parameters.size
        x = ca.SX.sym("state", n_x + n_p)
        e = ca.SX.sym("error", self.n_channels)
        par = [x[n_x + j] for j in range(n_p)]
        kp, ki, kaw = par[0], par[1], par[2]
        rows_i = par[3:3 + 5 * n_i]
        rows_d = par[3 + 5 * n_i:]
        x_next, u = [], []
        for c in range(self.n_channels):
            st = [x[c * per + j] for j in range(per)]
            mem = st[-1]
            y_d, new_d = _cascade(rows_d, st[2 * n_i:2 * n_i + 2 * n_d], e[c])
            y_i, new_i = _cascade(rows_i, st[:2 * n_i], ki * e[c] + kaw * mem)
            u_lin = (kp * e[c] + y_i) + y_d
            uc = ca.fmin(ca.fmax(u_lin, s.u_min), s.u_max)
            x_next.extend([*new_i, *new_d, uc - u_lin])
            u.append(uc)
        return ca.Function("fopid_param_step", [x, e],
                           [ca.vertcat(*x_next, *par), ca.vertcat(*u)],
                           ["state", "error"], ["state_next", "command"], {"cse": True})


# -------------------------------------------------------------------------------- rig
@dataclass
class TrackingRun:
    """One force-tracking run of the rig, sampled at the controller ticks.

    Attributes
    ----------
    time : (n,) ndarray
        Tick times [s].
    desired, force : (n, 4) ndarray
        Demanded and actuator forces [N].
    command : (n, 4) ndarray
        Valve commands applied [A or normalised].
    saturation_fraction : float
        Fraction of (tick, corner) pairs with |command| at the valve limit [-].
    result : SimulationResult
        The full simulation.
    """

    time: np.ndarray
    desired: np.ndarray
    force: np.ndarray
    command: np.ndarray
    saturation_fraction: float
    result: SimulationResult = field(repr=False)

    @property
    def error(self) -> np.ndarray:
        """Force error desired − actual [N], shape (n, 4)."""
        return self.desired - self.force


class ForceTrackingRig:
    """Force-tracking test rig on the full EH plant.

    Parameters
    ----------
    params : SuspensionParams
        Parameter set.
    demand : StepDemand or RandomDemand
        The force-demand outer controller.
    road : RoadProfile, optional
        Road input; default a flat road.
    duration : float, optional
        Run length [s]; default the demand's duration.
    simulation : SimulationSettings, optional
        Plant step, tick, compile mode.
    servo : ValveServo, optional
        The valve servo of the cascade (default :class:`ValveServo`).
    """

    def __init__(self, params: SuspensionParams, demand: _TimedDemand, *,
                 road: RoadProfile | None = None, duration: float | None = None,
                 simulation: SimulationSettings | None = None,
                 servo: ValveServo | None = None) -> None:
        if not isinstance(params, SuspensionParams):
            raise ParameterError(f"params must be a SuspensionParams, got "
                                 f"{type(params).__name__}")
        if not isinstance(demand, _TimedDemand):
            raise ParameterError(f"demand must be a StepDemand or RandomDemand, got "
                                 f"{type(demand).__name__}")
        self.params = params
        self.demand = demand
        self.simulation = simulation or SimulationSettings(control_dt=demand.sample_time)
        if abs(self.simulation.control_dt - demand.sample_time) > 1e-12:
            raise ParameterError(f"simulation.control_dt = {self.simulation.control_dt!r} s "
                                 f"must equal the demand's sample_time "
                                 f"{demand.sample_time!r} s")
        self.duration = float(demand.duration if duration is None
                              else positive("ForceTrackingRig", "duration", duration))
        self.road = road if road is not None else flat_road(self.duration + 0.01)
        self.servo = servo or ValveServo()
        self.plant = Plant(params, "eh")

    def run(self, feedback: ForceFeedback) -> TrackingRun:
        """Simulate the cascade demand → ``feedback`` → servo → cylinder.

        Raises
        ------
        SimulationError
            If the loop diverges.
        """
        controller = for_plant(self.demand, self.plant, feedback, self.servo)
        result = simulate(self.plant, controller, self.road, self.simulation,
                          duration=self.duration)
        n = result.time.size
        desired = self.demand.demand(n)
        limit = self.params.hydraulics.command_limit
        # The servo clips at exactly ±limit, so equality marks a saturated sample; the
        # relative 1e-12 margin absorbs the rounding of the clip bound itself.
        saturated = np.abs(result.commands) >= limit * (1.0 - 1e-12)
        return TrackingRun(time=result.time, desired=desired,
                           force=np.asarray(result.signals["forces"], float),
                           command=np.asarray(result.commands, float),
                           saturation_fraction=float(np.mean(saturated)), result=result)


# ---------------------------------------------------------------------------- metrics
@dataclass(frozen=True)
class StepResponse:
    """Figures of one force step (see :func:`step_figures`)."""

    event: StepEvent
    """The step."""
    rise_time: float
    """Time from 10 % to 90 % of the step [s]; ``inf`` if 90 % is never reached."""
    overshoot: float
    """Largest excursion beyond the target, in % of the step size (>= 0)."""
    itae: float
    """∫ (t − t_k) |e| dt over the window [N·s²]."""
    itae_normalised: float
    """ITAE / (|ΔF| T_r²) [-]: 1 for a first-order lag of time constant T_r."""


@dataclass(frozen=True)
class StepFigures:
    """Aggregated step-tracking figures of a run."""

    steps: tuple[StepResponse, ...]
    """Every step."""
    rise_time: float
    """Mean 10–90 % rise time over the steps [s]."""
    overshoot: float
    """Largest overshoot over the steps [%]."""
    itae: float
    """Mean normalised ITAE over the steps [-]."""


def _crossing(t: np.ndarray, y: np.ndarray, level: float) -> float:
    """First time y reaches ``level`` (linear interpolation), inf if never."""
    above = np.flatnonzero(y >= level)
    if above.size == 0:
        return math.inf
    i = int(above[0])
    if i == 0:
        return float(t[0])
    y0, y1 = y[i - 1], y[i]
    return float(t[i - 1] + (level - y0) / (y1 - y0) * (t[i] - t[i - 1]))


def step_figures(run: TrackingRun, demand: StepDemand, reference_time: float = 0.01
                 ) -> StepFigures:
    """Rise time (10–90 %), overshoot and ITAE of every step of ``demand`` in ``run``.

    Each step is judged on its own corner over its window ``[t_k, end)``, with the
    response normalised as ``(U − F_before)/(F_after − F_before)``.  The ITAE is the
    rectangle rule on the tick grid, ``Σ (t_j − t_k) |e_j| dt``.

    Parameters
    ----------
    run : TrackingRun
        A run of a :class:`ForceTrackingRig` with this demand.
    demand : StepDemand
        The demand of the run.
    reference_time : float
        T_r of the ITAE normalisation [s], > 0.
    """
    if not isinstance(demand, StepDemand):
        raise ParameterError(f"demand must be a StepDemand, got {type(demand).__name__}")
    t_ref = positive("step_figures", "reference_time", reference_time)
    dt = demand.sample_time
    out = []
    for ev in demand.events():
        k0 = int(round(ev.time / dt))
        k1 = min(int(round(ev.end / dt)), run.time.size)
        if k1 - k0 < 2:
            raise ParameterError(f"the run ({run.time[-1]:.3f} s) does not cover the step at "
                                 f"{ev.time:.3f} s of corner {ev.corner + 1}")
        t = run.time[k0:k1] - run.time[k0]
        delta = ev.after - ev.before
        y = (run.force[k0:k1, ev.corner] - ev.before) / delta
        t10, t90 = _crossing(t, y, 0.1), _crossing(t, y, 0.9)
        rise = t90 - t10 if math.isfinite(t90) else math.inf
        overshoot = 100.0 * max(0.0, float(np.max(y)) - 1.0)
        err = np.abs(run.desired[k0:k1, ev.corner] - run.force[k0:k1, ev.corner])
        itae = float(np.sum(t * err) * dt)
        out.append(StepResponse(ev, rise, overshoot, itae, itae / (abs(delta) * t_ref**2)))
    rises = [s.rise_time for s in out]
    return StepFigures(steps=tuple(out), rise_time=float(np.mean(rises)),
                       overshoot=max(s.overshoot for s in out),
                       itae=float(np.mean([s.itae_normalised for s in out])))


def random_tracking_error(run: TrackingRun) -> float:
    """Time-weighted tracking error of a run, ∫ t |e| dt / ∫ t |F_d| dt over all corners [-].

    0 is perfect tracking, 1 the error of an actuator that does not move.
    """
    t = run.time[:, None]
    ref = float(np.sum(t * np.abs(run.desired)))
    if ref <= 0.0:
        raise ParameterError("random_tracking_error: the demand of the run is zero")
    return float(np.sum(t * np.abs(run.error))) / ref


# -------------------------------------------------------------------------- criterion
@dataclass(frozen=True)
class TuningCriterion:
    """The tuning criterion J (module docstring) and the runs it is made of."""

    steps: StepDemand = field(default_factory=StepDemand)
    """Step demand of the step run."""
    random: RandomDemand | None = field(default_factory=RandomDemand)
    """Band-limited random demand of the second run; None to tune on the steps only."""
    reference_time: float = 0.01
    """T_r of the step-ITAE normalisation [s]."""
    step_weight: float = 1.0
    """w_s, weight of the mean normalised step ITAE [-]."""
    random_weight: float = 100.0
    """w_r, weight of the relative time-weighted random-demand error [-]: a 10 % error
    costs 10, as much as a step ITAE ten times that of the reference lag."""
    overshoot_weight: float = 5.0
    """w_o, weight of the mean step overshoot (as a fraction of the step) [-]: a 20 %
    overshoot costs 1, about the step ITAE of a well-tuned loop."""
    saturation_weight: float = 100.0
    """w_sat, weight of the saturated fraction of (sample, corner) pairs [-]: 1 % of the
    time at the valve limit costs 1."""
    divergence_value: float = 1e3
    """J of a gain set whose run diverges (SimulationError) [-]: far above any stable one."""
    servo: ValveServo = field(default_factory=ValveServo)
    """Valve servo of the cascade (the gains are tuned for this servo: its spool-position
    feedback sets the speed of the spool the feedback acts through)."""
    min_damping: float = 0.1
    """Every mode of the linearised sampled force loop (EH plant + valve servo + feedback,
    zero demand) must have a damping ratio of at least this [-], the limit that
    ``ehas check`` applies to the closed loop; a gain set that violates it counts as
    diverged.  The step and random runs alone cannot see a lightly damped or slowly
    growing oil-column mode: the first tuning without this constraint returned a loop
    whose 344 Hz mode grew at 5.4 1/s, invisible in a 1 s run, a limit cycle in a 20 s
    one; a second, with only a decay-rate floor, left that mode at ζ = 0.007."""

    def __post_init__(self) -> None:
        if not isinstance(self.steps, StepDemand):
            raise ParameterError(f"TuningCriterion.steps must be a StepDemand, got "
                                 f"{type(self.steps).__name__}")
        if self.random is not None and not isinstance(self.random, RandomDemand):
            raise ParameterError(f"TuningCriterion.random must be a RandomDemand or None, "
                                 f"got {type(self.random).__name__}")
        if self.random is not None and self.random.sample_time != self.steps.sample_time:
            raise ParameterError("TuningCriterion: steps and random demands must share the "
                                 f"sample time, got {self.steps.sample_time!r} and "
                                 f"{self.random.sample_time!r} s")
        positive("TuningCriterion", "reference_time", self.reference_time)
        for name in ("step_weight", "random_weight", "overshoot_weight",
                     "saturation_weight"):
            non_negative("TuningCriterion", name, getattr(self, name))
        positive("TuningCriterion", "divergence_value", self.divergence_value)
        if not 0.0 <= self.min_damping < 1.0:
            raise ParameterError(f"TuningCriterion.min_damping must be in [0, 1), got "
                                 f"{self.min_damping!r}")
        if not isinstance(self.servo, ValveServo):
            raise ParameterError(f"TuningCriterion.servo must be a ValveServo, got "
                                 f"{type(self.servo).__name__}")


@dataclass(frozen=True)
class CriterionValue:
    """J and its parts for one gain set."""

    value: float
    """J [-]."""
    step_itae: float
    """Mean normalised step ITAE [-] (inf if diverged)."""
    overshoot: float
    """Mean step overshoot [%] (inf if diverged)."""
    random_error: float
    """Relative time-weighted random-demand error [-] (0 if no random run)."""
    saturation_fraction: float
    """Saturated fraction over all runs [-]."""
    diverged: bool
    """True if a run raised SimulationError (then value = divergence_value)."""


def loop_modes(params: SuspensionParams, feedback: ForceFeedback,
               servo: ValveServo | None = None, dt: float = 1e-3
               ) -> tuple[np.ndarray, np.ndarray]:
    """Damping ratios [-] and frequencies [Hz] of the sampled EH force loop's modes.

    The loop is the zero-demand cascade on the EH plant at rest, linearised exactly over
    one tick (:func:`~ehas.solvers.modes.sampled_loop_matrix`); a mode z maps to
    s = ln(z)/dt, with ζ = −Re(s)/|s| and f = |Im(s)|/(2π).
    """
    plant = Plant(params, "eh")
    settings = SimulationSettings(control_dt=dt)
    matrix = sampled_loop_matrix(plant, for_plant(Passive(), plant, feedback, servo),
                                 settings)
    z = np.linalg.eigvals(matrix)
    s = np.log(z[np.abs(z) > 0].astype(complex)) / dt
    return -s.real / np.abs(s), np.abs(s.imag) / (2 * math.pi)


def loop_is_stable(params: SuspensionParams, feedback: ForceFeedback,
                   criterion: TuningCriterion | None = None) -> bool:
    """Every mode of the force loop damped with ζ >= ``criterion.min_damping``."""
    crit = criterion or TuningCriterion()
    if isinstance(feedback, ParametricFOPID):  # its coefficient states are constant
        feedback = feedback.controller
    zeta, _ = loop_modes(params, feedback, crit.servo, crit.steps.sample_time)
    return bool(np.all(zeta >= crit.min_damping))


def evaluate_criterion(params: SuspensionParams, feedback: ForceFeedback,
                       criterion: TuningCriterion | None = None) -> CriterionValue:
    """Run the step (and random) demands with ``feedback`` and return J.

    Parameters
    ----------
    params : SuspensionParams
    feedback : ForceFeedback
        E.g. a FOPID, a PID or a :class:`ParametricFOPID`.
    criterion : TuningCriterion, optional
    """
    crit = criterion or TuningCriterion()
    if not loop_is_stable(params, feedback, crit):
        return CriterionValue(crit.divergence_value, math.inf, math.inf, math.inf, 1.0, True)
    try:
        step_run = ForceTrackingRig(params, crit.steps, servo=crit.servo).run(feedback)
        figures = step_figures(step_run, crit.steps, crit.reference_time)
        sat = [step_run.saturation_fraction]
        random_error = 0.0
        if crit.random is not None:
            random_run = ForceTrackingRig(params, crit.random, servo=crit.servo).run(feedback)
            random_error = random_tracking_error(random_run)
            sat.append(random_run.saturation_fraction)
    except SimulationError:
        return CriterionValue(crit.divergence_value, math.inf, math.inf, math.inf, 1.0, True)
    sat_fraction = float(np.mean(sat))
    overshoot = float(np.mean([s.overshoot for s in figures.steps]))
    value = (crit.step_weight * figures.itae + crit.random_weight * random_error
             + crit.overshoot_weight * overshoot / 100.0
             + crit.saturation_weight * sat_fraction)
    if not math.isfinite(value):
        return CriterionValue(crit.divergence_value, figures.itae, overshoot, random_error,
                              sat_fraction, True)
    return CriterionValue(float(value), figures.itae, overshoot, random_error, sat_fraction,
                          False)


# ----------------------------------------------------------------------------- tuning
@dataclass(frozen=True)
class TuningBounds:
    """Search box of the normalised gains (see :func:`ehas.design.fopid.force_gains`)."""

    kp: tuple[float, float] = (0.01, 10.0)
    """K̂_P = K_P K_f / ω_h [-]: about the crossover of the loop K_f K_P / s, in units of
    the oil-column frequency ω_h."""
    ki: tuple[float, float] = (1e-6, 10.0)
    """K̂_I = K_I K_f / ω_h^(1+λ) [-]."""
    kd: tuple[float, float] = (1e-3, 10.0)
    """K̂_D = K_D K_f ω_h^(μ−1) [-]."""
    lam: tuple[float, float] = (0.5, 1.5)
    """λ [-]; the integer 1 is inside, so the FOPID family contains the PID."""
    mu: tuple[float, float] = (0.2, 1.0)
    """μ [-]."""

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "lam", "mu"):
            lo, hi = getattr(self, name)
            positive("TuningBounds", f"{name}[0]", lo)
            if not (math.isfinite(hi) and hi > lo):
                raise ParameterError(f"TuningBounds.{name} must be (low, high) with "
                                     f"high > low = {lo!r}, got {hi!r}")
        for name in ("lam", "mu"):
            if getattr(self, name)[1] > 2.0:
                raise ParameterError(f"TuningBounds.{name} upper bound must be <= 2, got "
                                     f"{getattr(self, name)[1]!r}")

    def box(self, fractional: bool) -> list[tuple[float, float]]:
        """Bounds of the optimiser variables (log10 of the gains, then λ, μ)."""
        out = [(math.log10(lo), math.log10(hi)) for lo, hi in (self.kp, self.ki, self.kd)]
        if fractional:
            out += [tuple(self.lam), tuple(self.mu)]
        return out


FOPID_STARTS: tuple[tuple[float, float, float, float, float], ...] = (
    (0.8, 6e-3, 0.1, 0.9, 0.8),
    (0.25, 2e-3, 1.0, 1.2, 0.5),
    (1.5, 0.06, 0.01, 0.7, 0.9),
)
"""Default fixed starts of :func:`tune_fopid`: (K̂_P, K̂_I, K̂_D, λ, μ)."""

PID_STARTS: tuple[tuple[float, float, float], ...] = (
    (0.8, 6e-3, 0.1),
    (0.25, 2e-3, 1.0),
    (1.5, 0.06, 0.01),
)
"""Default fixed starts of :func:`tune_pid`: (K̂_P, K̂_I, K̂_D)."""


@dataclass(frozen=True)
class TuningResult:
    """Outcome of :func:`tune_fopid` / :func:`tune_pid`."""

    kind: str
    """"fopid" or "pid"."""
    normalised: FOPIDGains
    """Best gains, dimensionless (the form of FORCE_FOPID_GAINS, see force_gains)."""
    gains: FOPIDGains
    """Best gains for ``params`` (K_P [A/N], …)."""
    criterion: CriterionValue
    """J and its parts at the best gains."""
    starts: tuple[tuple[float, ...], ...]
    """The starting points used (normalised gains, then orders)."""
    start_values: tuple[float, ...]
    """J at each start."""
    final_values: tuple[float, ...]
    """J at the end of each start's search."""
    evaluations: int
    """Number of distinct criterion evaluations (simulation pairs)."""
    wall_time: float
    """Wall time of the tuning [s]."""
    seed: int
    """Seed of the random demand."""


def _normalised_from_z(z: np.ndarray, fractional: bool) -> FOPIDGains:
    kp, ki, kd = (float(10.0 ** v) for v in z[:3])
    if fractional:
        return FOPIDGains(kp=kp, ki=ki, kd=kd, lam=float(z[3]), mu=float(z[4]))
    return FOPIDGains(kp=kp, ki=ki, kd=kd, lam=1.0, mu=1.0)


def _tune(params: SuspensionParams, fractional: bool, criterion: TuningCriterion | None,
          bounds: TuningBounds | None, starts: Sequence[Sequence[float]] | None, seed: int,
          max_evaluations: int, dt: float) -> TuningResult:
    if not isinstance(params, SuspensionParams):
        raise ParameterError(f"params must be a SuspensionParams, got {type(params).__name__}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise ParameterError(f"seed must be an integer, got {seed!r}")
    if isinstance(max_evaluations, bool) or not isinstance(max_evaluations, int) \
            or max_evaluations < 1:
        raise ParameterError(f"max_evaluations must be an integer >= 1, got "
                             f"{max_evaluations!r}")
    crit = criterion or TuningCriterion()
    if abs(crit.steps.sample_time - dt) > 1e-15:
        crit = dataclasses.replace(crit, steps=dataclasses.replace(crit.steps, sample_time=dt))
    if crit.random is not None:
        crit = dataclasses.replace(crit, random=dataclasses.replace(
            crit.random, seed=int(seed), sample_time=dt))
    bounds = bounds or TuningBounds()
    n_var = 5 if fractional else 3
    starts = tuple(tuple(float(v) for v in s) for s in
                   (starts if starts is not None else
                    (FOPID_STARTS if fractional else PID_STARTS)))
    if not starts:
        raise ParameterError("starts must hold at least one starting point")
    box = bounds.box(fractional)
    z_starts = []
    for s in starts:
        if len(s) != n_var:
            raise ParameterError(f"every start must have {n_var} values "
                                 f"({'K̂_P, K̂_I, K̂_D, λ, μ' if fractional else 'K̂_P, K̂_I, K̂_D'}"
                                 f"), got {s!r}")
        if min(s[:3]) <= 0:
            raise ParameterError(f"start gains must be > 0, got {s!r}")
        z = np.array([math.log10(v) for v in s[:3]] + list(s[3:]))
        for j, (lo, hi) in enumerate(box):
            if not lo <= z[j] <= hi:
                raise ParameterError(f"start {s!r} lies outside the bounds {bounds!r}")
        z_starts.append(z)

    cache: dict[tuple[float, ...], CriterionValue] = {}

    def value(z: np.ndarray) -> CriterionValue:
        z = np.clip(np.asarray(z, float), [b[0] for b in box], [b[1] for b in box])
        key = tuple(float(v) for v in z)
        if key not in cache:
            feedback = ParametricFOPID(force_fopid(params, _normalised_from_z(z, fractional),
                                                   dt))
            cache[key] = evaluate_criterion(params, feedback, crit)
        return cache[key]

    t0 = time.perf_counter()
    start_values, final_values, best = [], [], None
    for z0 in z_starts:
        start_values.append(value(z0).value)
        res = spo.minimize(lambda z: value(z).value, z0, method="Nelder-Mead", bounds=box,
                           options={"maxfev": max_evaluations, "xatol": 1e-3,
                                    "fatol": 1e-4})
        z_best = np.clip(res.x, [b[0] for b in box], [b[1] for b in box])
        v = value(z_best)
        final_values.append(v.value)
        if best is None or v.value < best[1].value:
            best = (z_best, v)
    wall = time.perf_counter() - t0
    if best is None:  # unreachable: starts is non-empty (checked above)
        raise DesignError("tuning ran no start")
    normalised = _normalised_from_z(best[0], fractional)
    return TuningResult(kind="fopid" if fractional else "pid", normalised=normalised,
                        gains=force_gains(params, normalised), criterion=best[1],
                        starts=starts, start_values=tuple(start_values),
                        final_values=tuple(final_values), evaluations=len(cache),
                        wall_time=wall, seed=int(seed))


def tune_fopid(params: SuspensionParams, *, criterion: TuningCriterion | None = None,
               bounds: TuningBounds | None = None,
               starts: Sequence[Sequence[float]] | None = None, seed: int = 0,
               max_evaluations: int = 120, dt: float = 1e-3) -> TuningResult:
    """Tune the FOPID force loop: minimise J over (K̂_P, K̂_I, K̂_D, λ, μ).

    Parameters
    ----------
    params : SuspensionParams
        Parameter set of the rig.
    criterion : TuningCriterion, optional
        The criterion (its random demand's seed is replaced by ``seed``).
    bounds : TuningBounds, optional
        Search box.
    starts : sequence of 5-tuples, optional
        Fixed starts (K̂_P, K̂_I, K̂_D, λ, μ); default :data:`FOPID_STARTS`.
    seed : int
        Seed of the random demand.
    max_evaluations : int
        Criterion evaluations per start (Nelder–Mead ``maxfev``).
    dt : float
        Controller sample time [s].

    Returns
    -------
    TuningResult
        The best of the starts' searches; the same numbers on a rerun.
    """
    return _tune(params, True, criterion, bounds, starts, seed, max_evaluations, dt)


def tune_pid(params: SuspensionParams, *, criterion: TuningCriterion | None = None,
             bounds: TuningBounds | None = None,
             starts: Sequence[Sequence[float]] | None = None, seed: int = 0,
             max_evaluations: int = 80, dt: float = 1e-3) -> TuningResult:
    """Tune the integer PID (λ = μ = 1) by the procedure of :func:`tune_fopid`.

    ``starts`` are 3-tuples (K̂_P, K̂_I, K̂_D); default :data:`PID_STARTS`.
    """
    return _tune(params, False, criterion, bounds, starts, seed, max_evaluations, dt)
