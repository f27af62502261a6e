r"""Frequency-domain views of the car: linearised closed loops, transmissibilities, Bode plots,
and the hand-off to python-control.

The plant is linearised by CasADi Jacobians of its own ODE :math:`\dot x = f(x, u, q)` (and
of its recorded signals) at rest; nothing is typed a second time.  A controller is
linearised the same way from its CasADi law or step function
:math:`(c, x, q) \mapsto (c^+, u)` at its initial state.  The closed loop is then

* **continuous**, for a plant alone (``controller=None``: zero command, the passive car) or a
  memoryless law (no internal state): :math:`\dot x = (A + B K_x) x + (E + B K_q) q`;
* **sampled**, as the simulator runs it: the plant discretised with zero-order hold over the
  controller period :math:`\Delta t` (the command and the road held over the tick), the law
  evaluated at the samples:

  .. math::

      \begin{bmatrix} x \\ c \end{bmatrix}^+ =
      \begin{bmatrix} A_d + B_d K_x & B_d K_c \\ F_x & F_c \end{bmatrix}
      \begin{bmatrix} x \\ c \end{bmatrix} +
      \begin{bmatrix} E_d + B_d K_q \\ F_q \end{bmatrix} q .

Outputs (:data:`OUTPUT_NAMES`): the body accelerations (heave [m/s²], pitch and roll
[rad/s²]), the four suspension deflections z_i − z_ui [m], the four dynamic tyre loads [N]
and the body displacements z [m], θ, φ [rad].  Inputs: the road heights under the four
wheels [m].  The transmissibility from a road pattern (all wheels in phase, pitch or roll
anti-phase, or a travelling road with the rear wheels delayed by wheelbase / speed) is the
sum of the per-wheel responses weighted by that pattern.

python-control (optional extra ``pip install 'ehas[control]'``): :func:`to_statespace` gives
a ``control.StateSpace`` of any linearised system (continuous, or discrete with ``dt``), and
:func:`plant_iosystem` a ``control.NonlinearIOSystem`` of the nonlinear plant.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import scipy.linalg as sla

from ehas.errors import ParameterError
from ehas.metrics import iso2631_weighting
from ehas.report import save_figure
from ehas.solvers.block import Block
from ehas.solvers.integrate import controller_law

__all__ = ["LinearSystem", "OUTPUT_NAMES", "ROAD_PATTERNS", "linearise_plant",
           "linearise_controller", "closed_loop", "frequency_response", "road_pattern",
           "transmissibility", "iso2631_magnitude", "bode_plot", "to_statespace",
           "plant_iosystem"]

OUTPUT_NAMES: tuple[str, ...] = (
    "heave_acc", "pitch_acc", "roll_acc",
    "deflection_1", "deflection_2", "deflection_3", "deflection_4",
    "tyre_load_1", "tyre_load_2", "tyre_load_3", "tyre_load_4",
    "z", "theta", "phi")
"""Outputs of every linearised system here, in order (units in the module docstring)."""
OUTPUT_UNITS: tuple[str, ...] = ("m/s²", "rad/s²", "rad/s²", *("m",) * 4, *("N",) * 4, "m",
                                 "rad", "rad")
ROAD_INPUTS: tuple[str, ...] = ("q_1", "q_2", "q_3", "q_4")
ROAD_PATTERNS: tuple[str, ...] = ("heave", "pitch", "roll", "travel")
"""Road patterns of :func:`road_pattern`."""


@dataclass(frozen=True)
class LinearSystem:
    """A linear system x' = A x + B w, y = C x + D w (continuous, or discrete with ``dt``).

    ``w`` is the road (4 heights [m]) unless ``input_names`` says otherwise.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float | None
    """Sample time [s]; None for continuous time."""
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]

    @property
    def poles(self) -> np.ndarray:
        """Eigenvalues of A ([1/s] continuous, z-plane discrete)."""
        return np.linalg.eigvals(self.A)

    def output_index(self, name: str) -> int:
        """Index of the output ``name``; an unknown name raises ParameterError."""
        if name not in self.output_names:
            raise ParameterError(f"output {name!r} is unknown; allowed: "
                                 f"{', '.join(self.output_names)}")
        return self.output_names.index(name)


_SIGNALS = ("body_acc", "strokes", "tyre_loads")


def _outputs(plant: Any, x: ca.SX, u: ca.SX, q: ca.SX) -> ca.SX:
    """[body_acc, strokes, tyre_loads, x[0:3]] from the plant's own signal function."""
    fun = plant.signal_function()
    names = [fun.name_out(i) for i in range(fun.n_out())]
    missing = [n for n in _SIGNALS if n not in names]
    if missing:
        raise ParameterError(f"plant {plant.name!r} records {names}; the analysis needs the "
                             f"signals {list(_SIGNALS)} (missing: {missing})")
    values = fun(x, u, q)
    values = values if isinstance(values, list | tuple) else [values]
    return ca.vertcat(*(values[names.index(n)] for n in _SIGNALS), x[0:3])


@dataclass(frozen=True)
class _PlantLinearisation:
    A: np.ndarray
    B_u: np.ndarray
    B_q: np.ndarray
    C: np.ndarray
    D_u: np.ndarray
    D_q: np.ndarray
    x0: np.ndarray
    state_names: tuple[str, ...]


def _linear_plant(plant: Any, x0: np.ndarray | None = None) -> _PlantLinearisation:
    x = ca.SX.sym("x", plant.n_states)
    u = ca.SX.sym("u", plant.n_inputs)
    q = ca.SX.sym("q", 4)
    xdot = plant.dynamics()(x, u, q)
    y = _outputs(plant, x, u, q)
    jac = ca.Function("plant_linearisation", [x, u, q], [
        ca.jacobian(xdot, x), ca.jacobian(xdot, u), ca.jacobian(xdot, q),
        ca.jacobian(y, x), ca.jacobian(y, u), ca.jacobian(y, q)])
    x0 = plant.rest_state() if x0 is None else np.asarray(x0, float).reshape(-1)
    mats = [np.array(m, dtype=float) for m in jac(x0, np.zeros(plant.n_inputs), np.zeros(4))]
    for m in mats:
        if not np.all(np.isfinite(m)):
            raise ParameterError("linearise_plant: the plant's Jacobian at the operating "
                                 "point is not finite; allowed: a point where f is smooth")
    return _PlantLinearisation(*mats, x0=x0, state_names=tuple(plant.state_names))


def linearise_plant(plant: Any, x0: np.ndarray | None = None, *,
                    inputs: str = "road") -> LinearSystem:
    """The plant linearised at rest (or ``x0``), continuous time.

    Parameters
    ----------
    plant : ehas.models.plant.Plant
        Any plant of the simulator (``ehas.solvers.plant.ODEPlant``: ``dynamics()``,
        ``signal_function()`` with the signals ``body_acc``, ``strokes``, ``tyre_loads``,
        ``rest_state()``, ``state_names``).
    x0 : ndarray, optional
        Operating point (default the rest state; command and road zero).
    inputs : {"road", "command+road"}
        The road alone (the plant with zero command: the passive car for an ideal plant),
        or the command followed by the road.
    """
    lin = _linear_plant(plant, x0)
    if inputs == "road":
        b, d, names = lin.B_q, lin.D_q, ROAD_INPUTS
    elif inputs == "command+road":
        b, d = np.hstack([lin.B_u, lin.B_q]), np.hstack([lin.D_u, lin.D_q])
        names = tuple(f"u_{i + 1}" for i in range(plant.n_inputs)) + ROAD_INPUTS
    else:
        raise ParameterError(f"inputs = {inputs!r}; allowed: 'road', 'command+road'")
    return LinearSystem(lin.A, b, lin.C, d, None, lin.state_names, names, OUTPUT_NAMES)


def _controller_function(controller: Any, plant: Any) -> tuple[ca.Function, np.ndarray]:
    """(c, x, q) -> (c_next, u) and the initial law state of a controller."""
    if isinstance(controller, ca.Function):
        return controller, np.zeros(controller.size1_in(0))
    if isinstance(controller, Block):  # inputs plant_state and road, output command
        return (controller_law(controller, plant),
                np.asarray(controller.initial_state(), float).reshape(-1))
    raise ParameterError(f"controller: got {type(controller).__name__}; allowed: a CasADi "
                         "controller Block (inputs plant_state, road; output command), or a "
                         "casadi.Function (c, x, q) -> (c_next, u)")


def linearise_controller(controller: Any, plant: Any) -> tuple[np.ndarray, ...]:
    r"""Jacobians of a controller's law at its initial state, the plant at rest, a flat road.

    Returns ``(K_x, K_c, K_q, F_x, F_c, F_q)`` of
    :math:`u = K_x x + K_c c + K_q q`, :math:`c^+ = F_x x + F_c c + F_q q`.
    """
    fun, c0 = _controller_function(controller, plant)
    if fun.n_in() != 3 or fun.n_out() != 2:
        raise ParameterError(f"controller law {fun.name()!r}: {fun.n_in()} inputs and "
                             f"{fun.n_out()} outputs; allowed: (c, x, q) -> (c_next, u)")
    if fun.size1_in(1) != plant.n_states or fun.size1_out(1) != plant.n_inputs:
        raise ParameterError(f"controller law takes a state of size {fun.size1_in(1)} and "
                             f"gives {fun.size1_out(1)} commands; the plant has "
                             f"{plant.n_states} states and {plant.n_inputs} inputs")
    c = ca.SX.sym("c", fun.size1_in(0))
    x = ca.SX.sym("x", plant.n_states)
    q = ca.SX.sym("q", fun.size1_in(2))
    c_next, u = fun(c, x, q)
    jac = ca.Function("law_linearisation", [c, x, q], [
        ca.jacobian(u, x), ca.jacobian(u, c), ca.jacobian(u, q),
        ca.jacobian(c_next, x), ca.jacobian(c_next, c), ca.jacobian(c_next, q)])
    shapes = [(plant.n_inputs, plant.n_states), (plant.n_inputs, c.numel()),
              (plant.n_inputs, 4), (c.numel(), plant.n_states), (c.numel(), c.numel()),
              (c.numel(), 4)]
    out = tuple(np.asarray(m, float).reshape(s) for m, s in
                zip(jac(c0, plant.rest_state(), np.zeros(4)), shapes, strict=True))
    for m in out:
        if not np.all(np.isfinite(m)):
            raise ParameterError("linearise_controller: the law's Jacobian at rest is not "
                                 "finite; allowed: a law differentiable at rest (the RMPC's "
                                 "FLS and robust terms are not, at zero: linearise "
                                 "'rmpc-nominal', the same law without them)")
    return out


def _zoh(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    n, m = b.shape
    big = np.zeros((n + m, n + m))
    big[:n, :n], big[:n, n:] = a, b
    e = sla.expm(big * dt)
    return e[:n, :n], e[:n, n:]


def closed_loop(plant: Any, controller: Any = None, *, sample_time: float | None = None,
                continuous: bool | None = None) -> LinearSystem:
    """The linearised closed loop from the road to :data:`OUTPUT_NAMES`.

    Parameters
    ----------
    plant : ehas.models.plant.Plant
    controller : optional
        A CasADi controller Block (e.g. from :func:`ehas.studies.build_controller`) or a
        casadi.Function (c, x, q) -> (c+, u);
        None is the plant with zero command.
    sample_time : float, optional
        Controller period Δt [s] of the sampled loop (default the controller's
        ``sample_time``, else 1e-3).
    continuous : bool, optional
        Continuous closed loop (only for no controller or a memoryless law).  Default:
        continuous exactly when that is possible.

    Returns
    -------
    LinearSystem
        States ``[x, c]`` (plant then law), inputs the road, outputs :data:`OUTPUT_NAMES`.
    """
    lin = _linear_plant(plant)
    if controller is None:
        kx = np.zeros((plant.n_inputs, plant.n_states))
        kc = np.zeros((plant.n_inputs, 0))
        kq = np.zeros((plant.n_inputs, 4))
        fx, fc, fq = np.zeros((0, plant.n_states)), np.zeros((0, 0)), np.zeros((0, 4))
    else:
        kx, kc, kq, fx, fc, fq = linearise_controller(controller, plant)
    n_c = fc.shape[0]
    if continuous is None:
        continuous = n_c == 0
    names = lin.state_names + tuple(f"c_{i}" for i in range(n_c))
    c_cl = np.hstack([lin.C + lin.D_u @ kx, lin.D_u @ kc])
    d_cl = lin.D_q + lin.D_u @ kq
    if continuous:
        if n_c:
            raise ParameterError(f"closed_loop: the law has {n_c} internal states, whose "
                                 "continuous closed loop is not defined; allowed: "
                                 "continuous=False (the sampled loop)")
        return LinearSystem(lin.A + lin.B_u @ kx, lin.B_q + lin.B_u @ kq, c_cl, d_cl, None,
                            names, ROAD_INPUTS, OUTPUT_NAMES)
    own = controller.sample_time if isinstance(controller, Block) else getattr(
        controller, "sample_time", None)
    dt = sample_time if sample_time is not None else float(own or 1e-3)
    if not (isinstance(dt, int | float) and np.isfinite(dt) and dt > 0):
        raise ParameterError(f"closed_loop: sample_time must be > 0 s, got {dt!r}")
    ad, bd = _zoh(lin.A, np.hstack([lin.B_u, lin.B_q]), dt)
    bu, bq = bd[:, :plant.n_inputs], bd[:, plant.n_inputs:]
    a_cl = np.block([[ad + bu @ kx, bu @ kc], [fx, fc]])
    b_cl = np.vstack([bq + bu @ kq, fq])
    return LinearSystem(a_cl, b_cl, c_cl, d_cl, float(dt), names, ROAD_INPUTS, OUTPUT_NAMES)


def frequency_response(system: LinearSystem, freq_hz: Sequence[float] | np.ndarray
                       ) -> np.ndarray:
    """The complex response C (sI − A)⁻¹ B + D at s = j2πf (z = e^{j2πf Δt} if discrete).

    Returns an array of shape (n_freq, n_outputs, n_inputs).
    """
    freq = np.atleast_1d(np.asarray(freq_hz, float))
    if not np.all(np.isfinite(freq)) or np.any(freq < 0):
        raise ParameterError("frequency_response: frequencies must be finite and >= 0 Hz")
    n = system.A.shape[0]
    out = np.empty((freq.size, system.C.shape[0], system.B.shape[1]), complex)
    eye = np.eye(n)
    for k, f in enumerate(freq):
        s = 2j * np.pi * f
        point = np.exp(s * system.dt) if system.dt is not None else s
        out[k] = system.C @ np.linalg.solve(point * eye - system.A, system.B) + system.D
    return out


def road_pattern(pattern: str, freq_hz: np.ndarray, *, wheelbase: float | None = None,
                 speed: float | None = None) -> np.ndarray:
    """Road heights of the four wheels (FL, FR, RL, RR) per unit input, (n_freq, 4).

    ``"heave"``: all four in phase; ``"pitch"``: front +1, rear −1; ``"roll"``: left +1,
    right −1; ``"travel"``: every wheel the same road, the rear delayed by wheelbase / speed
    [m, m/s].
    """
    freq = np.atleast_1d(np.asarray(freq_hz, float))
    fixed = {"heave": (1, 1, 1, 1), "pitch": (1, 1, -1, -1), "roll": (1, -1, 1, -1)}
    if pattern in fixed:
        return np.tile(np.asarray(fixed[pattern], complex), (freq.size, 1))
    if pattern == "travel":
        if not (wheelbase and speed and wheelbase > 0 and speed > 0):
            raise ParameterError("road_pattern 'travel' needs wheelbase > 0 m and speed > 0 "
                                 f"m/s, got {wheelbase!r} and {speed!r}")
        delay = np.exp(-2j * np.pi * freq * wheelbase / speed)
        one = np.ones_like(delay)
        return np.stack([one, one, delay, delay], axis=1)
    raise ParameterError(f"road pattern {pattern!r} is unknown; allowed: "
                         f"{', '.join(ROAD_PATTERNS)}")


def transmissibility(system: LinearSystem, freq_hz: Sequence[float] | np.ndarray,
                     output: str = "heave_acc", pattern: str = "heave", *,
                     wheelbase: float | None = None, speed: float | None = None
                     ) -> np.ndarray:
    """Complex transmissibility from a road pattern to one output, shape (n_freq,).

    Units: the output's unit per metre of road (e.g. (m/s²)/m for ``heave_acc``, N/m for a
    tyre load, m/m for ``z`` or a deflection).
    """
    freq = np.atleast_1d(np.asarray(freq_hz, float))
    resp = frequency_response(system, freq)[:, system.output_index(output), :]
    weights = road_pattern(pattern, freq, wheelbase=wheelbase, speed=speed)
    return np.sum(resp * weights, axis=1)


def iso2631_magnitude(name: str, freq_hz: Sequence[float] | np.ndarray) -> np.ndarray:
    """|W(j2πf)| of the ISO 2631-1 weighting ``"Wk"`` or ``"We"``."""
    zeros, poles, gain = iso2631_weighting(name)
    s = 2j * np.pi * np.atleast_1d(np.asarray(freq_hz, float))
    num = gain * np.prod([s - z for z in zeros], axis=0)
    den = np.prod([s - p for p in poles], axis=0)
    return np.abs(num / den)


def bode_plot(systems: dict[str, LinearSystem], path: str | Path, *,
              outputs: Sequence[str] = ("heave_acc", "pitch_acc", "roll_acc"),
              patterns: Sequence[str] | None = None,
              freq_hz: np.ndarray | None = None, weighted: bool = True) -> Path:
    """Bode magnitude (and phase) of road → ``outputs`` for several closed loops.

    Each output is driven by its own road pattern (default heave → heave, pitch → pitch,
    roll → roll, ``"heave"`` for the others).  With ``weighted``, the ISO 2631 weighting
    (W_k for heave, W_e for pitch and roll) is overlaid, and the weighted magnitude drawn
    dotted: what a seated occupant feels per metre of road.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    freq = np.logspace(-1, 2, 400) if freq_hz is None else np.asarray(freq_hz, float)
    default = {"heave_acc": "heave", "pitch_acc": "pitch", "roll_acc": "roll"}
    patterns = list(patterns) if patterns is not None else [default.get(o, "heave")
                                                             for o in outputs]
    colours = ("#000000", "#D55E00", "#0072B2", "#009E73", "#E69F00")
    fig, axes = plt.subplots(2, len(outputs), figsize=(4.2 * len(outputs), 5.6), sharex=True,
                             squeeze=False)
    for j, (out, pat) in enumerate(zip(outputs, patterns, strict=True)):
        mag_ax, ph_ax = axes[0, j], axes[1, j]
        wname = "Wk" if out == "heave_acc" else "We"
        for i, (label, system) in enumerate(systems.items()):
            h = transmissibility(system, freq, out, pat)
            colour = colours[i % len(colours)]
            mag_ax.loglog(freq, np.abs(h), color=colour, lw=1.3, label=label)
            if weighted and out.endswith("_acc"):
                mag_ax.loglog(freq, np.abs(h) * iso2631_magnitude(wname, freq), color=colour,
                              lw=1.0, ls=":")
            ph_ax.semilogx(freq, np.degrees(np.unwrap(np.angle(h))), color=colour, lw=1.1)
        if weighted and out.endswith("_acc"):
            twin = mag_ax.twinx()
            twin.semilogx(freq, iso2631_magnitude(wname, freq), color="#777777", ls="--",
                          lw=1.0)
            twin.set_ylabel(f"ISO 2631 |{wname}| (dashed)")
            twin.set_ylim(0, 1.2)
        unit = OUTPUT_UNITS[OUTPUT_NAMES.index(out)]
        mag_ax.set_title(f"{pat} road → {out}", fontsize=9)
        mag_ax.set_ylabel(f"|H| [({unit})/m]")
        mag_ax.grid(alpha=0.3, which="both")
        ph_ax.set_ylabel("phase [deg]")
        ph_ax.set_xlabel("frequency [Hz]")
        ph_ax.grid(alpha=0.3, which="both")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    if weighted:
        handles.append(plt.Line2D([], [], color="#444444", ls=":"))
        labels.append("ISO-weighted (dotted)")
    fig.legend(handles, labels, loc="outside right center", fontsize=8, frameon=False)
    fig.set_layout_engine("constrained")
    return save_figure(fig, Path(path), option="path")


def _control() -> Any:
    try:
        import control
    except ImportError as exc:
        raise ImportError("python-control is not installed; install the optional extra: "
                          "pip install 'ehas[control]'") from exc
    return control


def to_statespace(system: LinearSystem, *, name: str | None = None) -> Any:
    """A ``control.StateSpace`` of a linearised system (discrete with ``dt`` if sampled).

    States, inputs and outputs keep their names.
    """
    control = _control()
    kwargs: dict[str, Any] = dict(states=list(system.state_names),
                                  inputs=list(system.input_names),
                                  outputs=list(system.output_names))
    if name is not None:
        kwargs["name"] = name
    if system.dt is not None:
        return control.StateSpace(system.A, system.B, system.C, system.D, system.dt, **kwargs)
    return control.StateSpace(system.A, system.B, system.C, system.D, **kwargs)


def plant_iosystem(plant: Any, *, name: str | None = None) -> Any:
    """The nonlinear plant as a ``control.NonlinearIOSystem`` (continuous time).

    Inputs: the command ``u_1..u_4`` then the road ``q_1..q_4``; states: the plant's;
    outputs: :data:`OUTPUT_NAMES`.  The update and output functions are the plant's own
    CasADi functions.
    """
    control = _control()
    x = ca.SX.sym("x", plant.n_states)
    u = ca.SX.sym("u", plant.n_inputs)
    q = ca.SX.sym("q", 4)
    f = ca.Function("f", [x, u, q], [plant.dynamics()(x, u, q)])
    g = ca.Function("g", [x, u, q], [_outputs(plant, x, u, q)])
    n_u = plant.n_inputs

    def update(t: float, xs: np.ndarray, us: np.ndarray, params: Any = None) -> np.ndarray:
        us = np.asarray(us, float).reshape(-1)
        return np.asarray(f(xs, us[:n_u], us[n_u:]), float).reshape(-1)

    def output(t: float, xs: np.ndarray, us: np.ndarray, params: Any = None) -> np.ndarray:
        us = np.asarray(us, float).reshape(-1)
        return np.asarray(g(xs, us[:n_u], us[n_u:]), float).reshape(-1)

    return control.NonlinearIOSystem(
        update, output, states=list(plant.state_names),
        inputs=[f"u_{i + 1}" for i in range(n_u)] + list(ROAD_INPUTS),
        outputs=list(OUTPUT_NAMES), name=name or plant.name.replace("/", "-"))
