r"""Sampled-loop mode analysis of any plant with any CasADi controller block.

One closed-loop tick maps the controller state c and the plant state x at t_k to their values
at t_{k+1}.  Its Jacobian at an operating point (by default: the block's initial state, the
plant at rest, a zero road) has eigenvalues z, the sampled closed-loop modes;
:math:`\lambda = \log(z)/\Delta t` maps them to continuous time, with natural frequency
:math:`|\lambda|/2\pi` and damping :math:`\zeta = -\mathrm{Re}\,\lambda/|\lambda|`.

Two discretisations of the plant over the tick:

- ``"tick"``: exactly what :func:`ehas.solvers.integrate.simulate` computes (RK4 substeps,
  command held), differentiated by CasADi (:func:`sampled_loop_matrix`);
- ``"zoh"``: the plant linearised at the operating point and discretised exactly with a
  zero-order hold (matrix exponential, :func:`zoh_loop_matrix`), the law linearised by
  CasADi.  For a law without state, the continuous closed loop :math:`A + B K_x` is
  reported too.

:func:`loop_modes` gives a :class:`ModeReport` either way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import casadi as ca
import numpy as np

from ehas.errors import DesignError, ParameterError
from ehas.solvers.block import Block
from ehas.solvers.integrate import (
    SimulationSettings,
    check_controller,
    controller_law,
    plant_tick_function,
)
from ehas.solvers.linalg import zoh
from ehas.solvers.plant import ODEPlant, check_plant

__all__ = ["ModeReport", "LinearLoop", "damping", "linear_loop", "sampled_loop_matrix",
           "zoh_loop_matrix", "loop_modes", "map_to_continuous", "zoh"]


def damping(lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Natural frequency [Hz] and damping ratio of continuous eigenvalues [1/s].

    ζ = −Re λ / |λ|; an eigenvalue at the origin (a pure integrator) is reported as ζ = 0,
    i.e. undamped.
    """
    lam = np.asarray(lam)
    mag = np.abs(lam)
    scale = max(float(np.max(mag)) if mag.size else 1.0, 1.0)
    tiny = mag <= 1e-12 * scale
    zeta = np.where(tiny, 0.0, -lam.real / np.where(tiny, 1.0, mag))
    return mag / (2.0 * math.pi), zeta


def map_to_continuous(zs: np.ndarray, dt: float) -> np.ndarray:
    """λ = log(z)/Δt [1/s] (z = 0 is mapped from 1e-300)."""
    zs = np.asarray(zs).astype(complex)
    mag = np.maximum(np.abs(zs), 1e-300)
    return (np.log(mag) + 1j * np.angle(zs)) / dt


@dataclass(frozen=True, eq=False)
class ModeReport:
    """Eigen-analysis of a linearised closed loop (plant and law together).

    Frequencies are natural frequencies |λ|/(2π) [Hz]; damping ratios ζ = −Re λ/|λ|
    (negative: unstable).  Complex pairs appear twice.
    """

    eigenvalues: np.ndarray | None
    """Continuous closed-loop eigenvalues [1/s] (None for a law with internal states, whose
    continuous closed loop is not defined)."""
    frequencies_hz: np.ndarray | None
    """Natural frequencies of ``eigenvalues`` [Hz]."""
    damping: np.ndarray | None
    """Damping ratios of ``eigenvalues``."""
    sampled_eigenvalues_z: np.ndarray
    """Eigenvalues of the sampled closed loop, z-plane."""
    sampled_eigenvalues: np.ndarray
    """The same mapped back by log(z)/Δt [1/s]."""
    sampled_frequencies_hz: np.ndarray
    """Natural frequencies of ``sampled_eigenvalues`` [Hz]."""
    sampled_damping: np.ndarray
    """Damping ratios of ``sampled_eigenvalues``."""
    sample_time: float
    """Δt [s] of the sampled analysis."""
    threshold: float
    """ζ below which a mode counts as poorly damped."""

    @classmethod
    def from_matrices(cls, sampled: np.ndarray, sample_time: float, threshold: float,
                      continuous: np.ndarray | None = None) -> ModeReport:
        """The report of a sampled loop matrix (and optionally a continuous one)."""
        zs = np.linalg.eigvals(sampled).astype(complex)
        mapped = map_to_continuous(zs, sample_time)
        s_freq, s_zeta = damping(mapped)
        cont = None if continuous is None else np.linalg.eigvals(continuous)
        c_freq, c_zeta = damping(cont) if cont is not None else (None, None)
        return cls(eigenvalues=cont, frequencies_hz=c_freq, damping=c_zeta,
                   sampled_eigenvalues_z=zs, sampled_eigenvalues=mapped,
                   sampled_frequencies_hz=s_freq, sampled_damping=s_zeta,
                   sample_time=sample_time, threshold=threshold)

    @property
    def worst_damping(self) -> float:
        """Smallest ζ over the continuous (if available) and the sampled modes."""
        vals = [float(np.min(self.sampled_damping))]
        if self.damping is not None:
            vals.append(float(np.min(self.damping)))
        return min(vals)

    @property
    def worst_mode(self) -> tuple[float, float]:
        """(frequency [Hz], ζ) of the least damped mode (continuous if available)."""
        if self.damping is not None and self.frequencies_hz is not None:
            i = int(np.argmin(self.damping))
            return float(self.frequencies_hz[i]), float(self.damping[i])
        i = int(np.argmin(self.sampled_damping))
        return float(self.sampled_frequencies_hz[i]), float(self.sampled_damping[i])

    @property
    def stable(self) -> bool:
        """All sampled eigenvalues strictly inside the unit circle (and, if available, all
        continuous ones in the open left half plane)."""
        ok = bool(np.all(np.abs(self.sampled_eigenvalues_z) < 1.0))
        if self.eigenvalues is not None:
            ok = ok and bool(np.all(self.eigenvalues.real < 0.0))
        return ok

    def poorly_damped(self) -> list[tuple[float, float]]:
        """Distinct (frequency [Hz], ζ) with ζ below ``threshold``, continuous or sampled,
        sorted by ζ (pairs merged to 1e-6 relative)."""
        found: list[tuple[float, float]] = []
        sets = [(self.sampled_frequencies_hz, self.sampled_damping)]
        if self.frequencies_hz is not None and self.damping is not None:
            sets.insert(0, (self.frequencies_hz, self.damping))
        for freqs, zetas in sets:
            for f, z in zip(freqs, zetas, strict=True):
                if z < self.threshold and not any(
                        abs(f - g) <= 1e-6 * max(f, 1e-9) + 1e-9 and abs(z - y) <= 1e-6
                        for g, y in found):
                    found.append((float(f), float(z)))
        return sorted(found, key=lambda fz: fz[1])

    @property
    def all_damped(self) -> bool:
        """No mode below the threshold."""
        return not self.poorly_damped()

    def table(self) -> str:
        """Plain-text table of the distinct modes (frequency, ζ), continuous and sampled."""
        lines = ["  f [Hz]     zeta   (continuous)     f [Hz]     zeta   (sampled)"]
        cont = (list(zip(self.frequencies_hz, self.damping, strict=True))
                if self.frequencies_hz is not None and self.damping is not None else [])
        samp = list(zip(self.sampled_frequencies_hz, self.sampled_damping, strict=True))

        def distinct(pairs: list) -> list:
            out: list = []
            for f, z in sorted(pairs, key=lambda fz: (fz[0], fz[1])):
                new_f = not out or abs(f - out[-1][0]) > 1e-9 * max(f, 1.0)
                if new_f or abs(z - out[-1][1]) > 1e-9:
                    out.append((float(f), float(z)))
            return out

        cont, samp = distinct(cont), distinct(samp)
        for k in range(max(len(cont), len(samp))):
            left = f"{cont[k][0]:9.3f} {cont[k][1]:8.3f}" if k < len(cont) else " " * 18
            right = f"{samp[k][0]:9.3f} {samp[k][1]:8.3f}" if k < len(samp) else ""
            lines.append(f"{left}                {right}")
        return "\n".join(lines)


def _operating_point(plant: ODEPlant, controller: Block, x0: np.ndarray | None,
                     q0: np.ndarray | None, c0: np.ndarray | None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x0 = plant.rest_state() if x0 is None else np.asarray(x0, float).reshape(-1)
    q0 = np.zeros(plant.n_road) if q0 is None else np.asarray(q0, float).reshape(-1)
    c0 = controller.initial_state() if c0 is None else np.asarray(c0, float).reshape(-1)
    for what, v, n in (("x0", x0, plant.n_states), ("q0", q0, plant.n_road),
                       ("c0", c0, controller.n_states)):
        if v.shape != (n,):
            raise ParameterError(f"mode analysis: {what} has {v.size} entries; allowed: {n}")
    return x0, q0, c0


def sampled_loop_matrix(plant: ODEPlant, controller: Block,
                        settings: SimulationSettings | None = None,
                        x0: np.ndarray | None = None, q0: np.ndarray | None = None,
                        c0: np.ndarray | None = None) -> np.ndarray:
    """Jacobian of one closed-loop tick of the simulator, d(c_next, x_next)/d(c, x).

    The exact linearisation of what :func:`~ehas.solvers.integrate.simulate` computes
    (RK4 substeps, ZOH law) at (``c0``, ``x0``) on the constant road ``q0``; defaults: the
    block's initial state, the plant's rest state, a zero road.
    """
    plant = check_plant(plant, "sampled_loop_matrix")
    settings = settings or SimulationSettings()
    law = controller_law(controller, plant)
    tick = plant_tick_function(plant, settings, law)
    x0, q0, c0 = _operating_point(plant, controller, x0, q0, c0)
    c = ca.MX.sym("c", controller.n_states)
    x = ca.MX.sym("x", plant.n_states)
    road = ca.DM(np.repeat(q0[:, None], settings.substeps + 1, axis=1))
    out = tick(c, x, road)
    z = ca.vertcat(c, x)
    jac = ca.Function("tick_jacobian", [z], [ca.jacobian(ca.vertcat(out[0], out[1]), z)])
    return np.array(jac(np.concatenate([c0, x0])))


@dataclass(frozen=True)
class LinearLoop:
    """Jacobians of a plant and a controller block at an operating point.

    ``u = u0 + K_x δx + K_c δc``, ``c+ = F_x δx + F_c δc`` (+ const), ``ẋ = A δx + B δu``.
    """

    A: np.ndarray
    B: np.ndarray
    Kx: np.ndarray
    Kc: np.ndarray
    Fx: np.ndarray
    Fc: np.ndarray
    u0: np.ndarray


def linear_loop(plant: ODEPlant, controller: Block, *, x0: np.ndarray | None = None,
                q0: np.ndarray | None = None, c0: np.ndarray | None = None,
                required: tuple[str, ...] = ("Kx", "Kc", "Fx", "Fc", "A", "B")
                ) -> LinearLoop:
    """Linearise ``plant`` and ``controller`` at (c0, x0, q0), the plant at the command u0
    the block gives there (defaults as in :func:`sampled_loop_matrix`).

    Raises
    ------
    DesignError
        A Jacobian named in ``required`` is not finite at the operating point (e.g. a law
        with a norm ‖v‖ of its state, whose Jacobian is 0/0 at v = 0; leave those out then.
        ehas's own adaptive laws project with a norm that is differentiable at rest,
        :func:`ehas.design.fuzzy.radial_projection`, so they linearise at zero weights).
    """
    plant = check_plant(plant, "linear_loop")
    check_controller(controller, plant, python_inputs=False)
    law = controller_law(controller, plant)
    x0, q0, c0 = _operating_point(plant, controller, x0, q0, c0)
    n_c, n_x = controller.n_states, plant.n_states
    c = ca.SX.sym("c", n_c)
    x = ca.SX.sym("x", n_x)
    q = ca.SX.sym("q", plant.n_road)
    u = ca.SX.sym("u", plant.n_inputs)
    c_next, cmd = law(c, x, q)
    xdot = plant.dynamics()(x, u, q)
    jac = ca.Function("loop_jac", [c, x, q, u], [
        ca.jacobian(cmd, x), ca.jacobian(cmd, c), ca.jacobian(c_next, x),
        ca.jacobian(c_next, c), ca.jacobian(xdot, x), ca.jacobian(xdot, u)])
    u0 = np.array(ca.Function("u0", [c, x, q], [cmd])(c0, x0, q0), dtype=float).reshape(-1)
    shapes = [(plant.n_inputs, n_x), (plant.n_inputs, n_c), (n_c, n_x), (n_c, n_c),
              (n_x, n_x), (n_x, plant.n_inputs)]
    mats = [np.asarray(m, dtype=float).reshape(s) for m, s in
            zip(jac(c0, x0, q0, u0), shapes, strict=True)]
    kx, kc, fx, fc, a, b = mats
    for name, key, m in (("dU/dx", "Kx", kx), ("dU/dc", "Kc", kc), ("dc+/dx", "Fx", fx),
                         ("dc+/dc", "Fc", fc), ("df/dx", "A", a), ("df/du", "B", b)):
        if key in required and not np.all(np.isfinite(m)):
            raise DesignError(f"mode analysis of {controller.name!r} on {plant.name!r}: the "
                              f"Jacobian {name} at the operating point is not finite; "
                              "allowed: a loop differentiable there")
    return LinearLoop(a, b, kx, kc, fx, fc, u0)


def zoh_loop_matrix(plant: ODEPlant, controller: Block, sample_time: float, *,
                    x0: np.ndarray | None = None, q0: np.ndarray | None = None,
                    c0: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray | None]:
    r"""The sampled closed loop with the plant linearised and held over ``sample_time``.

    :math:`x^+ = (A_d + B_d K_x) x + B_d K_c c`, :math:`c^+ = F_x x + F_c c`, with
    :math:`(A_d, B_d)` the ZOH discretisation of the plant's Jacobians
    (:func:`linear_loop`).  Returns the sampled matrix over ``[x; c]``
    (:func:`sampled_loop_matrix` orders ``[c; x]``) and, for a block without state, the
    continuous :math:`A + B K_x` (else None).
    """
    lin = linear_loop(plant, controller, x0=x0, q0=q0, c0=c0)
    ad, bd = zoh(lin.A, lin.B, sample_time)
    n_c = controller.n_states
    closed = ad + bd @ lin.Kx
    big = np.block([[closed, bd @ lin.Kc], [lin.Fx, lin.Fc]]) if n_c else closed
    return big, (lin.A + lin.B @ lin.Kx if n_c == 0 else None)


def loop_modes(plant: ODEPlant, controller: Block, *, sample_time: float | None = None,
               method: Literal["zoh", "tick"] = "zoh", threshold: float = 0.1,
               settings: SimulationSettings | None = None, x0: np.ndarray | None = None,
               q0: np.ndarray | None = None) -> ModeReport:
    """The :class:`ModeReport` of ``controller`` closing the loop around ``plant``.

    Parameters
    ----------
    plant : ODEPlant
    controller : Block
        A CasADi controller block (inputs ``plant_state``, ``road``; output ``command``).
    sample_time : float, optional
        Δt [s]; default the block's (``settings.control_dt`` for ``"tick"``).
    method : {"zoh", "tick"}
        See the module docstring.
    threshold : float
        ζ below which a mode counts as poorly damped, in [0, 1].
    settings : SimulationSettings, optional
        The simulator's steps (``"tick"``).
    """
    if not (isinstance(threshold, int | float) and 0 <= threshold <= 1):
        raise ParameterError(f"threshold: got {threshold!r}; allowed: a number in [0, 1]")
    if method == "tick":
        settings = settings or SimulationSettings(
            control_dt=sample_time or controller.sample_time or 1e-3)
        matrix = sampled_loop_matrix(plant, controller, settings, x0=x0, q0=q0)
        return ModeReport.from_matrices(matrix, settings.control_dt, float(threshold))
    if method != "zoh":
        raise ParameterError(f"method: got {method!r}; allowed: 'zoh', 'tick'")
    dt = sample_time if sample_time is not None else controller.sample_time
    if dt is None or not (math.isfinite(dt) and dt > 0):
        raise ParameterError(f"sample_time: got {dt!r}; allowed: a number > 0 s")
    big, cont = zoh_loop_matrix(plant, controller, float(dt), x0=x0, q0=q0)
    return ModeReport.from_matrices(big, float(dt), float(threshold), cont)
