"""Baseline controllers: passive, skyhook and LQR, and the exact stationary LQR bound.

All three decide forces: :meth:`block` gives the force-law block (inputs ``body_state``,
``road``; output ``force``), run through the actuators by
:func:`~ehas.design.fullcar.force_loop.for_plant`.

- **Passive**: no actuator force; the car on its springs and dampers.
- **Skyhook** (Karnopp, Crosby & Harwood 1974): ``U_i = −c_sky ż_i`` with the *absolute*
  body velocity at corner i, the passive damper kept in parallel.
- **LQR**: full-state feedback on the linear force-input model, continuous or discrete
  (exact sampled-data cost by Van Loan's method), on the performance outputs
  body accelerations, strokes, tyre deflections and forces (with the feed-through of the
  forces into the accelerations).  :func:`stationary_rms` gives its RMS responses on an
  ISO 8608 road exactly, from Lyapunov and Sylvester equations (no simulation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.linalg as sla

from ehas.design.fullcar.force_loop import force_block, force_law_function
from ehas.errors import DesignError, ParameterError
from ehas.models.params import SuspensionParams
from ehas.models.road import ISO8608_CLASSES, ou_coefficients
from ehas.models.vehicle import PERFORMANCE_NAMES, FullCar
from ehas.solvers.block import CasadiBlock
from ehas.solvers.linalg import continuous_lyapunov, dlqr, lqr, van_loan
from ehas.validation import non_negative, positive

__all__ = ["Passive", "Skyhook", "LQR", "RideWeights", "TUNED_SKYHOOK_GAIN", "TUNED_LQR_WEIGHTS",
           "critical_skyhook", "lqr_gain",
           "discrete_lqr_gain", "stationary_rms", "performance_weights"]


class _StaticForceLaw:
    """Shared plumbing of memoryless force laws (no law state)."""

    name = "static"
    sample_time = 1e-3

    def initial_law_state(self) -> np.ndarray:
        return np.zeros(0)

    def _force(self, xb: ca.SX, q: ca.SX) -> ca.SX:  # pragma: no cover - abstract
        raise TypeError

    def force_law(self) -> ca.Function:
        """``(law_state (0), body_state (14), road (4)) -> (law_state_next, force (4))``."""
        return force_law_function(f"force_{self.name}", 0,
                                  lambda c, xb, q: (c, self._force(xb, q)))

    def block(self) -> CasadiBlock:
        """The force law as a block: ``body_state``, ``road`` -> ``force`` [N]."""
        return force_block(self)


class Passive(_StaticForceLaw):
    """No actuator force: the passive car (spring and damper only)."""

    name = "passive"

    def _force(self, xb: ca.SX, q: ca.SX) -> ca.SX:
        return ca.SX.zeros(4)


def critical_skyhook(params: SuspensionParams) -> float:
    """Critical skyhook gain per corner, 2√(k m/4) [N·s/m] (≈ 4.6 kN·s/m for the seed)."""
    v = params.vehicle
    return 2.0 * math.sqrt(float(np.mean(v.spring_stiffness)) * v.sprung_mass / 4.0)


class Skyhook(_StaticForceLaw):
    """Skyhook damping on the absolute corner velocity, ``U_i = −c_sky ż_i``.

    Parameters
    ----------
    params : SuspensionParams
    gain : float, optional
        c_sky [N·s/m]; default :func:`critical_skyhook`.
    """

    name = "skyhook"

    def __init__(self, params: SuspensionParams, gain: float | None = None) -> None:
        self.gain = (critical_skyhook(params) if gain is None
                     else non_negative("Skyhook", "gain", gain, unit="N s/m"))
        self.car = FullCar(params.vehicle)

    def _force(self, xb: ca.SX, q: ca.SX) -> ca.SX:
        return -self.gain * self.car.corner_velocities(xb)


@dataclass(frozen=True)
class RideWeights:
    """Weights of the performance outputs, as the reciprocal of an acceptable size.

    The cost density is ``Σ (z_j / s_j)²`` over :data:`PERFORMANCE_NAMES`, with the scale
    ``s_j`` below; a larger scale is a cheaper output.
    """

    heave_acc: float = 1.0
    """Acceptable heave acceleration [m/s²]."""
    pitch_acc: float = 1.0
    """Acceptable pitch acceleration [rad/s²]."""
    roll_acc: float = 1.0
    """Acceptable roll acceleration [rad/s²]."""
    stroke: float = 0.04
    """Acceptable stroke [m] (half the 0.08 m limit)."""
    tyre_deflection: float = 0.015
    """Acceptable tyre deflection [m] (about 80 % of the static deflection, 0.0186 m front).
    Chosen with :func:`stationary_rms` on ISO-C at 72 km/h (seed set): 0.01 m gives the
    LQR −18 % RMS heave acceleration against passive for +31 % RMS tyre load, 0.015 m
    gives −31 % for +47 %, 0.02 m −37 % for +59 %; 0.015 m is the smallest scale that
    clears the −25 % comfort target with margin."""
    force: float = 3000.0
    """Acceptable actuator force [N]."""

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            positive("RideWeights", name, value)

    def vector(self) -> np.ndarray:
        """Diagonal of the performance weight matrix, 1/s_j²."""
        scales = ([self.heave_acc, self.pitch_acc, self.roll_acc] + [self.stroke] * 4
                  + [self.tyre_deflection] * 4 + [self.force] * 4)
        return 1.0 / np.square(scales)


def performance_weights(car: FullCar, weights: RideWeights
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """State, input and cross weights (Q_x, R, S) of ``∫ zᵀ W z dt`` with z = C_z x + D_zu u.

    The tyre deflection's road term (D_zq) is a disturbance, not weighted here.
    """
    c_z, d_zu, _ = car.linear_performance()
    w = np.diag(weights.vector())
    return c_z.T @ w @ c_z, d_zu.T @ w @ d_zu, c_z.T @ w @ d_zu


def lqr_gain(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray,
             s: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Continuous LQR with cross term: K (u = −Kx) and the CARE solution P
    (:func:`ehas.solvers.linalg.lqr`)."""
    return lqr(a, b, q, r, s, name="continuous LQR")


def discrete_lqr_gain(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray,
                      s: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Sampled-data LQR: the continuous cost integrated exactly over each ZOH interval
    (:func:`ehas.solvers.linalg.van_loan`, then :func:`ehas.solvers.linalg.dlqr`).

    Returns K (u_k = −K x_k) and the DARE solution P.
    """
    return dlqr(*van_loan(a, b, q, r, s, dt), name="discrete LQR")


TUNED_SKYHOOK_GAIN = 50.0
"""c_sky [N·s/m] of the compared ``skyhook``: the result of ``benchmarks/tune_baselines.py``
(the RMPC's criterion and limits, linear model, alleyne-hedrick car).  It sits at the lower
end of the search (50 N·s/m, objective 21.0; passive-like): every gain that cuts the bump
peaks unloads the bump tyre beyond 1.06 × passive's (the critical gain, 4.6 kN·s/m, unloads
it to 1.145 × and gains only −4.9 / 2.8 / 3.4 % on the bump peaks, objective 54.5), so within
the limits the skyhook law cannot beat the passive car on this point-contact bump."""

class LQR(_StaticForceLaw):
    """LQR full-state feedback on the linear force-input full car.

    Parameters
    ----------
    params : SuspensionParams
    weights : RideWeights, optional
    discrete : bool
        Sampled-data design at ``sample_time`` (default) or the continuous gain.
    sample_time : float
        Controller period [s].
    """

    name = "lqr"

    def __init__(self, params: SuspensionParams, weights: RideWeights | None = None, *,
                 discrete: bool = True, sample_time: float = 1e-3) -> None:
        self.params = params
        self.weights = weights or RideWeights()
        self.sample_time = float(sample_time)
        self.car = FullCar(params.vehicle)
        lin = self.car.linear()
        qx, r, s = performance_weights(self.car, self.weights)
        if discrete:
            self.gain, _ = discrete_lqr_gain(lin.A, lin.B, qx, r, s, self.sample_time)
        else:
            self.gain, _ = lqr_gain(lin.A, lin.B, qx, r, s)
        self.linear = lin

    def _force(self, xb: ca.SX, q: ca.SX) -> ca.SX:
        return -ca.mtimes(ca.DM(self.gain), xb)

    def closed_loop(self) -> np.ndarray:
        """A − B K of the linear model (continuous)."""
        return self.linear.A - self.linear.B @ self.gain


TUNED_LQR_WEIGHTS = RideWeights(heave_acc=1.0, pitch_acc=1.0, roll_acc=2.66, stroke=0.0459,
                                tyre_deflection=0.0121, force=2690.0)
"""Scales of the compared ``lqr``: ``benchmarks/tune_baselines.py`` (the RMPC's criterion and
limits, linear model, alleyne-hedrick car; Nelder–Mead from the :class:`RideWeights`
defaults).  Linear model: 24.2 / 32.3 / 23.0 % (bump), 21.4 / 30.6 / 21.9 % (bump-paper),
22.5 % ISO-C RMS heave, ISO-C RMS tyre load 0.310 of static (the defaults: 0.409, over the
1/3 limit), objective 5.43 (defaults 56.9)."""


def stationary_rms(params: SuspensionParams, gain: np.ndarray, road_class: str,
                   speed: float) -> dict[str, float]:
    """Exact stationary RMS of the linear full car under state feedback on an ISO road.

    The left and right front tracks are independent Ornstein–Uhlenbeck processes
    (:func:`~ehas.models.road.ou_coefficients`), the rear wheels see them delayed by
    τ = wheelbase / speed.  Split the response as ``x(t) = x_F(t) + x_R(t)``, the parts
    driven by the front and by the rear inputs.  With ``s_F = [x_F; q_F]`` and
    ``s_R(t) = [x_R(t+τ); q_F(t)]``, both are driven by the same white noise, so their
    joint stationary covariance solves one Lyapunov equation.  Because ``s_F(t)`` equals
    ``e^{A_F τ} s_F(t−τ)`` plus noise after ``t−τ``,
    ``Cov(s_F(t), s_R(t−τ)) = e^{A_F τ} Σ_FR``.  This is exact, with no Padé
    approximation of the delay.

    Parameters
    ----------
    params : SuspensionParams
    gain : (4, 14) ndarray
        State feedback U = −K x (use zeros for the passive car).
    road_class : str
        ISO 8608 class "A".."H".
    speed : float
        Forward speed [m/s].

    Returns
    -------
    dict
        RMS of every :data:`~ehas.models.vehicle.PERFORMANCE_NAMES` output, plus
        ``rms_heave_acc``, ``rms_pitch_acc``, ``rms_roll_acc`` and ``rms_tyre_load_<i>``.
    """
    if road_class not in ISO8608_CLASSES:
        raise ParameterError(f"road_class {road_class!r} is unknown; allowed: "
                             f"{sorted(ISO8608_CLASSES)}")
    positive("", "speed", speed, unit="m/s")
    car = FullCar(params.vehicle)
    lin = car.linear()
    gain = np.asarray(gain, float)
    a_cl = lin.A - lin.B @ gain
    if np.max(np.linalg.eigvals(a_cl).real) >= 0:
        raise DesignError("stationary_rms: the closed loop is not stable")
    a_ou, b_ou = ou_coefficients(ISO8608_CLASSES[road_class], speed)
    tau = params.vehicle.wheelbase / speed
    n = a_cl.shape[0]
    e_front, e_rear = lin.E[:, :2], lin.E[:, 2:]
    # s = [x_F, q_F, x_R', q_F'] with q_F' = q_F (same noise)
    def block(e_in: np.ndarray) -> np.ndarray:
        return np.block([[a_cl, e_in], [np.zeros((2, n)), -a_ou * np.eye(2)]])
    a_f, a_r = block(e_front), block(e_rear)
    m = n + 2
    big = np.block([[a_f, np.zeros((m, m))], [np.zeros((m, m)), a_r]])
    g = np.zeros((2 * m, 2))
    g[n:n + 2] = b_ou * np.eye(2)
    g[m + n:] = b_ou * np.eye(2)
    sigma = continuous_lyapunov(big.T, g @ g.T)  # big Σ + Σ bigᵀ + g gᵀ = 0
    s_ff, s_rr, s_fr = sigma[:m, :m], sigma[m:, m:], sigma[:m, m:]
    cross = sla.expm(a_f * tau) @ s_fr  # Cov(s_F(t), s_R(t - tau))
    c_z, d_zu, d_zq = car.linear_performance()
    # z = (C_z - D_zu K) x + D_zq q, split into the front- and rear-driven parts
    c_x = c_z - d_zu @ gain
    m_f = np.hstack([c_x, d_zq[:, :2]])
    m_r = np.hstack([c_x, d_zq[:, 2:]])
    cov = m_f @ s_ff @ m_f.T + m_r @ s_rr @ m_r.T + m_f @ cross @ m_r.T + (m_f @ cross @ m_r.T).T
    rms = np.sqrt(np.maximum(np.diag(cov), 0.0))
    out = {name: float(v) for name, v in zip(PERFORMANCE_NAMES, rms, strict=True)}
    out["rms_heave_acc"], out["rms_pitch_acc"], out["rms_roll_acc"] = (float(v) for v in rms[:3])
    kt = np.asarray(params.vehicle.tyre_stiffness)
    for i in range(4):
        out[f"rms_tyre_load_{i + 1}"] = float(kt[i] * rms[7 + i])
    return out
