"""The EH force loop's fractional-order PID: tuned defaults and their scaling to a preset.

The generic fractional operators and the discrete FOPID live in :mod:`ehas.design.fopid`;
this module holds what is specific to the full car's valve-controlled cylinders: the
normalised tuned gains, their scaling by the actuator's flow gain and hydraulic
frequency, and the realisation settings at a controller rate.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from ehas.design.fopid import FOPID, PID, FOPIDGains, FOPIDSettings, sos_freqresp
from ehas.errors import ParameterError
from ehas.models.hydraulics import flow_gain
from ehas.models.params import SuspensionParams
from ehas.validation import positive

__all__ = [
    "FORCE_FOPID_GAINS",
    "FORCE_PID_GAINS",
    "force_loop_settings",
    "hydraulic_frequency",
    "force_gains",
    "force_fopid",
    "default_force_fopid",
    "default_force_pid",
]


# ------------------------------------------------------------ the EH force-loop defaults
# Gains of the force loop, dimensionless: normalised by the no-load flow gain of the
# actuator K_f = k_v γ A_p √P_s [N/(s·A)] (ehas.design.fullcar.force_loop.flow_gain) and by the
# hydraulic frequency ω_h = √(α A_p² / m_u) [rad/s] (the wheel mass on the oil column,
# :func:`hydraulic_frequency`): the FOPIDGains fields hold kp·K_f/ω_h, ki·K_f/ω_h^(1+λ)
# and kd·K_f·ω_h^(μ−1).  Behind the flow feed-forward of the valve servo the
# feedback-to-force path is U/i ≈ K_f / s, and the oil column sets the first mode the loop
# must respect, so the normalised gains place the loop (crossover, integral and derivative
# corners) at the same fractions of ω_h whatever the piston area, supply pressure, oil
# volume and valve size (see :func:`force_gains`).  Caveat: the 1 kHz sampling and the
# spool loop of the servo do not scale with ω_h; a preset with ω_h far above the seed's
# 1302 rad/s should be retuned.
#
# Produced by benchmarks/tune_fopid_defaults.py (ehas.design.fullcar.fopid_tuning.tune_fopid /
# tune_pid on the "seed" preset, dt = 1 ms, default TuningCriterion with the default
# ValveServo of ehas.design.fullcar.force_loop (spool feedback g_s = 1000 1/s), seed 0).  Retune
# when the servo defaults change.
FORCE_FOPID_GAINS = FOPIDGains(
    kp=1.6825862687452846, ki=1e-06, kd=0.5357920764120724,
    lam=0.5195871755811166, mu=1.0,
)
"""Normalised FOPID force-loop gains (see the comment above).

Tuned 2026-12-13 by benchmarks/tune_fopid_defaults.py (480 evaluations, 187 s) with
the loop-damping constraint of the criterion (every mode of the linearised sampled loop,
EH plant + servo + feedback, damped with ζ >= 0.1): criterion J = 3.6456 (mean step
ITAE 0.827, mean overshoot 11.6 %, random-demand error 1.21 %, valve
saturated 1.03 % of the time).  λ and K̂_I sit at the lower edges of the search box:
the optimum has almost no integral action (the flow feed-forward of the valve servo already
cancels the force disturbance of the stroke motion).  History: the first tuning, without
any loop constraint, returned K̂_P = 1.83, K̂_D = 1.35, whose 344 Hz oil-column mode grew at
5.4 1/s; a second, with a decay-rate floor only, left that mode at ζ = 0.007."""

FORCE_PID_GAINS = FOPIDGains(
    kp=1.3651964072573204, ki=0.00010236979583903148, kd=1.0093283655322145, lam=1.0, mu=1.0
)
"""Normalised integer-PID force-loop gains, tuned by the same procedure.

Tuned 2026-12-13 by benchmarks/tune_fopid_defaults.py (239 evaluations, 50 s):
criterion J = 3.7528 (mean step ITAE 0.961, mean overshoot 5.2 %, random-demand
error 1.49 %, valve saturated 1.04 % of the time)."""

_FORCE_BAND_LOW = 0.1
"""Lower edge of the fractional band of the force loop [rad/s]."""
_FORCE_BAND_HIGH = 1000.0
"""Upper edge of the band and derivative roll-off of the force loop [rad/s] at dt <= 1 ms."""


def _check_params(params: Any) -> SuspensionParams:
    if not isinstance(params, SuspensionParams):
        raise ParameterError(
            f"params must be a SuspensionParams, got {type(params).__name__}"
        )
    return params


def force_loop_settings(params: SuspensionParams, dt: float = 1e-3) -> FOPIDSettings:
    r"""Realisation of the EH force-loop controller at sample time ``dt``.

    Oustaloup order 4 over [0.1, 1000] rad/s, derivative roll-off at 1000 rad/s, Tustin
    pre-warped at the band centre, output limits :math:`\pm` the valve command limit and
    back-calculation anti-windup (k_aw = 100 1/s^λ; :func:`force_fopid` lowers it where
    the fractional integral needs it).  For ``dt > 0.94 ms`` the upper band
    edge and the roll-off are lowered to 0.3 π/dt, so that they stay well below Nyquist.

    Parameters
    ----------
    params : SuspensionParams
        Parameter set (its hydraulics give the command limit).
    dt : float
        Controller sample time [s], > 0.

    Returns
    -------
    FOPIDSettings
    """
    h = _check_params(params).hydraulics
    dt = positive("", "dt", dt, unit="s")
    w_high = min(_FORCE_BAND_HIGH, 0.3 * math.pi / dt)
    if w_high <= 10.0 * _FORCE_BAND_LOW:
        raise ParameterError(
            f"dt = {dt!r} s is too long for the force loop: allowed is dt < "
            f"{0.3 * math.pi / (10.0 * _FORCE_BAND_LOW):.6g} s"
        )
    limit = float(h.command_limit)
    return FOPIDSettings(
        dt=dt,
        w_low=_FORCE_BAND_LOW,
        w_high=w_high,
        order=4,
        approximation="oustaloup",
        rolloff_frequency=w_high,
        discretization="tustin",
        u_min=-limit,
        u_max=limit,
        anti_windup="back-calculation",
        aw_gain=100.0,
    )


def hydraulic_frequency(params: SuspensionParams) -> float:
    r"""Oil-column frequency of the wheel, :math:`\omega_h = \sqrt{\alpha A_p^2 / m_u}`.

    With :math:`m_u` the mean unsprung mass: 1302 rad/s (207 Hz) for the seed set, 336 rad/s
    for the Alleyne–Hedrick cylinder.

    Parameters
    ----------
    params : SuspensionParams

    Returns
    -------
    float
        :math:`\omega_h` [rad/s].
    """
    p = _check_params(params)
    m_u = float(np.mean(p.vehicle.unsprung_mass))
    return math.sqrt(p.hydraulics.hydraulic_stiffness / m_u)


def force_gains(params: SuspensionParams, normalised: FOPIDGains) -> FOPIDGains:
    r"""Absolute force-loop gains from normalised (dimensionless) ones.

    .. math:: K_P = \frac{\hat K_P\,\omega_h}{K_f},\quad
              K_I = \frac{\hat K_I\,\omega_h^{1+\lambda}}{K_f},\quad
              K_D = \frac{\hat K_D\,\omega_h^{1-\mu}}{K_f},\qquad
              K_f = k_v \gamma A_p \sqrt{P_s}

    with :math:`\omega_h` of :func:`hydraulic_frequency`: the loop
    :math:`K_f G(s)/s` is then the same function of :math:`s/\omega_h` for every actuator.

    Parameters
    ----------
    params : SuspensionParams
        Parameter set (its hydraulics give K_f [N/(s·A)] and ω_h).
    normalised : FOPIDGains
        :math:`\hat K_P, \hat K_I, \hat K_D` [-], λ and μ.

    Returns
    -------
    FOPIDGains
        K_P [A/N], K_I [A/(N s^λ)], K_D [A s^μ/N], same orders.
    """
    h = _check_params(params).hydraulics
    if not isinstance(normalised, FOPIDGains):
        raise ParameterError(
            f"normalised must be a FOPIDGains, got {type(normalised).__name__}"
        )
    kf = flow_gain(h)
    wh = hydraulic_frequency(params)
    return FOPIDGains(
        kp=normalised.kp * wh / kf,
        ki=normalised.ki * wh ** (1.0 + normalised.lam) / kf,
        kd=normalised.kd * wh ** (1.0 - normalised.mu) / kf,
        lam=normalised.lam,
        mu=normalised.mu,
    )


_AW_NYQUIST_LOOP_GAIN = 0.5
"""Largest back-calculation loop gain k_aw |H_{-λ}(z = -1)| at Nyquist accepted by
:func:`force_fopid`: the one-sample-delayed anti-windup loop oscillates at Nyquist above 1."""


def force_fopid(params: SuspensionParams, normalised: FOPIDGains, dt: float = 1e-3) -> FOPID:
    r"""The 4-channel force-loop FOPID of normalised gains ``normalised`` for ``params``.

    Gains from :func:`force_gains`, realisation from :func:`force_loop_settings`, with one
    safeguard on the back-calculation gain.  Under saturation the anti-windup closes the
    loop :math:`k_{aw} H_{-\lambda}(z)` with a one-sample delay.  A Tustin-discretised
    Oustaloup integral of fractional order keeps a finite gain at Nyquist,
    :math:`|H_{-\lambda}(-1)| \approx \omega_h^{-\lambda}` (about 0.028 for λ = 0.52),
    and with k_aw = 100 the saturated loop would chatter between the two limits.  So

    .. math:: k_{aw} = \min\bigl(100,\ 0.5 / |H_{-\lambda}(z=-1)|\bigr)

    The exact integrator (λ = 1) has its Tustin zero at z = −1 and keeps k_aw = 100.

    Parameters
    ----------
    params : SuspensionParams
    normalised : FOPIDGains
        Dimensionless gains and orders (see :func:`force_gains`).
    dt : float
        Controller sample time [s], > 0.

    Returns
    -------
    FOPID
    """
    settings = force_loop_settings(params, dt)
    gains = force_gains(params, normalised)
    fopid = FOPID(gains, settings, n_channels=4)
    h_nyq = abs(complex(sos_freqresp(fopid.sos_i, np.array([math.pi / settings.dt]),
                                     settings.dt)[0]))
    if h_nyq * settings.aw_gain > _AW_NYQUIST_LOOP_GAIN:
        settings = dataclasses.replace(settings, aw_gain=_AW_NYQUIST_LOOP_GAIN / h_nyq)
        fopid = FOPID(gains, settings, n_channels=4)
    return fopid


def default_force_fopid(params: SuspensionParams, dt: float = 1e-3) -> FOPID:
    """The tuned FOPID force loop of the four EH corners.

    Gains :data:`FORCE_FOPID_GAINS` scaled to the actuator (:func:`force_gains`),
    realised by :func:`force_loop_settings`; 4 channels, output limits ± the valve command
    limit, back-calculation anti-windup (built by :func:`force_fopid`).

    Parameters
    ----------
    params : SuspensionParams
        Parameter set.
    dt : float
        Controller sample time [s], > 0.

    Returns
    -------
    FOPID
        A :class:`~ehas.design.fullcar.force_loop.ForceFeedback` (``name == "fopid"``).
    """
    return force_fopid(params, FORCE_FOPID_GAINS, dt)


def default_force_pid(params: SuspensionParams, dt: float = 1e-3) -> PID:
    """The integer-PID baseline of the force loop, tuned by the same procedure.

    Gains :data:`FORCE_PID_GAINS` scaled to the actuator, the realisation of
    :func:`force_loop_settings` (λ = μ = 1 are exact, so the band is unused).

    Parameters
    ----------
    params : SuspensionParams
        Parameter set.
    dt : float
        Controller sample time [s], > 0.

    Returns
    -------
    PID
        A :class:`~ehas.design.fullcar.force_loop.ForceFeedback` (``name == "pid"``).
    """
    g = force_fopid(params, FORCE_PID_GAINS, dt)  # λ = μ = 1: k_aw stays 100
    return PID(g.gains.kp, g.gains.ki, g.gains.kd, g.settings, n_channels=4)
