"""Ride metrics: peaks, RMS, ISO 2631-1 frequency weighting, VDV and the limits used.

Every function here is pure and works on plain arrays, so that the workbench layer can feed
it from any simulation result.  Units are SI throughout: accelerations in m/s² (heave) or
rad/s² (pitch, roll), displacements in m, forces in N, pressures in Pa, times in s.

The frequency weightings follow ISO 2631-1:1997 (parameters as in ISO 8041), in the
corrected form of docs/theory/equations.md §8:

.. math::

    W(p) = H_h(p)\\,H_l(p)\\,H_t(p)\\,H_s(p), \\qquad p = j\\omega,

with the band-limiting high pass :math:`H_h`, the band-limiting low pass :math:`H_l`, the
acceleration–velocity transition :math:`H_t` and the upward step :math:`H_s` (``"Wk"``
only).  The metric names returned by :func:`ride_metrics` are the contract of docs/conventions.md
and are listed in :data:`METRIC_NAMES`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ehas.errors import ParameterError
from ehas.validation import shown

__all__ = [
    "METRIC_NAMES",
    "WEIGHTING_NAMES",
    "MIN_FS_FACTOR",
    "WeightingParameters",
    "weighting_parameters",
    "iso2631_weighting",
    "iso2631_sections",
    "iso2631_filter",
    "weighted_acceleration",
    "weighted_rms",
    "vdv",
    "rms",
    "peak",
    "comfort_band",
    "ride_metrics",
    "percent_change",
]

METRIC_NAMES: tuple[str, ...] = (
    "peak_heave_acc",
    "peak_pitch_acc",
    "peak_roll_acc",
    "rms_heave_acc",
    "rms_pitch_acc",
    "rms_roll_acc",
    "iso2631_awz",
    "max_stroke",
    "max_tyre_load_ratio",
    "max_actuator_force",
    "min_pressure_margin",
    "control_step_time_median",
)
"""The metric keys of ``results.json`` (docs/conventions.md), in the order :func:`ride_metrics`
returns them."""

WEIGHTING_NAMES: tuple[str, ...] = ("Wk", "We")
"""The ISO 2631-1 weightings this module implements."""

MIN_FS_FACTOR: float = 4.0
"""The sampling rate must be at least this multiple of the band-limiting frequency f_2
(100 Hz), i.e. fs >= 400 Hz, which puts the band limit at fs/4 or below.  At 400 Hz the
discrete Wk still follows the analogue one to 0.4 % up to 20 Hz (3.5 % up to 50 Hz); at
1 kHz to 0.07 % up to 20 Hz and 1 % up to 70 Hz (see :func:`iso2631_filter`).  Closer to
Nyquist the band limit itself would be distorted and the filter would no longer be the
standard's weighting."""

_SQRT2 = float(np.sqrt(2.0))


@dataclass(frozen=True)
class WeightingParameters:
    """Parameters of one ISO 2631-1 frequency weighting (ISO 8041 Table 3.1 form)."""

    name: str
    """Weighting name, ``"Wk"`` or ``"We"``."""
    f1: float
    """High-pass band-limiting corner frequency [Hz] (Butterworth, Q_1 = 1/√2)."""
    f2: float
    """Low-pass band-limiting corner frequency [Hz] (Butterworth, Q_2 = 1/√2)."""
    f3: float
    """Acceleration–velocity transition zero frequency [Hz]."""
    f4: float
    """Acceleration–velocity transition pole-pair natural frequency [Hz]."""
    q4: float
    """Quality factor of the transition pole pair [-]."""
    f5: float | None
    """Upward-step zero-pair natural frequency [Hz]; ``None`` when there is no H_s."""
    q5: float | None
    """Quality factor of the upward-step zero pair [-]; ``None`` when there is no H_s."""
    f6: float | None
    """Upward-step pole-pair natural frequency [Hz]; ``None`` when there is no H_s."""
    q6: float | None
    """Quality factor of the upward-step pole pair [-]; ``None`` when there is no H_s."""


_PARAMETERS: dict[str, WeightingParameters] = {
    "Wk": WeightingParameters("Wk", 0.4, 100.0, 12.5, 12.5, 0.63, 2.37, 0.91, 3.35, 0.91),
    "We": WeightingParameters("We", 0.4, 100.0, 1.0, 1.0, 0.63, None, None, None, None),
}


def weighting_parameters(name: str) -> WeightingParameters:
    """Return the parameters of an ISO 2631-1 weighting.

    Parameters
    ----------
    name : str
        ``"Wk"`` (vertical, z-axis) or ``"We"`` (rotational).

    Returns
    -------
    WeightingParameters
        Frequencies in Hz and dimensionless quality factors.

    Raises
    ------
    ParameterError
        If ``name`` is not a known weighting.
    """
    if not isinstance(name, str) or name not in _PARAMETERS:
        raise ParameterError(
            f"weighting name: got {name!r}; allowed values are {', '.join(WEIGHTING_NAMES)}"
        )
    return _PARAMETERS[name]


def _pair(omega: float, q: float) -> np.ndarray:
    """Roots of p² + (ω/Q) p + ω², computed in closed form [rad/s]."""
    disc = 1.0 - 1.0 / (4.0 * q * q)
    re = -omega / (2.0 * q)
    if disc >= 0.0:
        im = omega * np.sqrt(disc)
        return np.array([re + 1j * im, re - 1j * im])
    d = omega * np.sqrt(-disc)
    return np.array([re + d, re - d], dtype=complex)


Section = tuple[np.ndarray, np.ndarray, float, float]
"""(zeros [rad/s], poles [rad/s], gain, characteristic angular frequency [rad/s])."""


def iso2631_sections(name: str) -> list[Section]:
    """Analogue factors of an ISO 2631-1 weighting, each in zpk form.

    The roots of every factor are written down analytically from its natural frequency and
    quality factor; nothing is expanded into a polynomial and root-found.

    Parameters
    ----------
    name : str
        ``"Wk"`` or ``"We"``.

    Returns
    -------
    list of (zeros, poles, gain, omega0)
        One entry per factor, in the order H_h, H_l, H_t[, H_s].  Roots in rad/s (the
        :mod:`scipy.signal` convention, so a zero at −ω means a factor (p + ω)); ``omega0``
        [rad/s] is the factor's characteristic frequency, used as its pre-warp frequency.

    Raises
    ------
    ParameterError
        If ``name`` is not a known weighting.

    Notes
    -----
    With ω_i = 2π f_i and Q_1 = Q_2 = 1/√2:

    .. math::

        H_h &= \\frac{p^2}{p^2 + \\sqrt2\\,\\omega_1 p + \\omega_1^2}, \\qquad
        H_l = \\frac{\\omega_2^2}{p^2 + \\sqrt2\\,\\omega_2 p + \\omega_2^2}, \\\\
        H_t &= \\frac{\\omega_4^2}{\\omega_3}\\,
               \\frac{p + \\omega_3}{p^2 + p\\,\\omega_4/Q_4 + \\omega_4^2}, \\qquad
        H_s = \\frac{p^2 + p\\,\\omega_5/Q_5 + \\omega_5^2}{p^2 + p\\,\\omega_6/Q_6 + \\omega_6^2},

    which are docs/theory/equations.md §8 multiplied through (the factor (ω_5/ω_6)² of H_s cancels
    the leading coefficients exactly).
    """
    prm = weighting_parameters(name)
    w1, w2, w3, w4 = (2.0 * np.pi * f for f in (prm.f1, prm.f2, prm.f3, prm.f4))
    butter = 1.0 / _SQRT2
    sections: list[Section] = [
        (np.zeros(2, dtype=complex), _pair(w1, butter), 1.0, w1),
        (np.zeros(0, dtype=complex), _pair(w2, butter), w2 * w2, w2),
        (np.array([-w3], dtype=complex), _pair(w4, prm.q4), w4 * w4 / w3, w4),
    ]
    if prm.f5 is not None and prm.q5 is not None and prm.f6 is not None and prm.q6 is not None:
        w5, w6 = 2.0 * np.pi * prm.f5, 2.0 * np.pi * prm.f6
        sections.append((_pair(w5, prm.q5), _pair(w6, prm.q6), 1.0, float(np.sqrt(w5 * w6))))
    return sections


def iso2631_weighting(name: str) -> tuple[np.ndarray, np.ndarray, float]:
    """Analogue ISO 2631-1 frequency weighting W(p) in zpk form.

    Parameters
    ----------
    name : str
        ``"Wk"`` (vertical acceleration, seated/standing/recumbent) or ``"We"`` (rotational
        acceleration).

    Returns
    -------
    zeros : numpy.ndarray
        Zeros of W(p) [rad/s] (``scipy.signal`` convention: roots, so a zero at −ω).
    poles : numpy.ndarray
        Poles of W(p) [rad/s].
    gain : float
        Gain k in W(p) = k ∏(p − z_i) / ∏(p − p_i).

    Raises
    ------
    ParameterError
        If ``name`` is not ``"Wk"`` or ``"We"``.

    Notes
    -----
    W = H_h·H_l·H_t·H_s exactly as docs/theory/equations.md §8 (no H_s for ``"We"``); see
    :func:`iso2631_sections` for the factors.  For ``"Wk"`` the result has 5 zeros and
    8 poles, for ``"We"`` 3 zeros and 6 poles.
    """
    sections = iso2631_sections(name)
    zeros = np.concatenate([s[0] for s in sections])
    poles = np.concatenate([s[1] for s in sections])
    gain = float(np.prod([s[2] for s in sections]))
    return zeros, poles, gain


def _check_fs(fs: float, name: str) -> float:
    """Validate a sampling rate against the band limit of a weighting."""
    prm = weighting_parameters(name)
    try:
        value = float(fs)
    except (TypeError, ValueError):
        raise ParameterError(f"fs: got {shown(fs)}; must be a real number in Hz") from None
    fs_min = MIN_FS_FACTOR * prm.f2
    if not np.isfinite(value) or value < fs_min:
        raise ParameterError(
            f"fs: got {shown(fs)} Hz; the {name} band limit f2 = {prm.f2:g} Hz needs a finite "
            f"fs >= {MIN_FS_FACTOR:g}*f2 = {fs_min:g} Hz"
        )
    return value


def iso2631_filter(name: str, fs: float) -> np.ndarray:
    """Discrete ISO 2631-1 weighting filter as second-order sections.

    Parameters
    ----------
    name : str
        ``"Wk"`` or ``"We"``.
    fs : float
        Sampling rate [Hz]; at least ``MIN_FS_FACTOR * f2`` = 400 Hz.

    Returns
    -------
    numpy.ndarray
        Array of shape (n_sections, 6) for :func:`scipy.signal.sosfilt`: one row per factor
        H_h, H_l, H_t[, H_s].

    Raises
    ------
    ParameterError
        If ``name`` is unknown or ``fs`` is not finite or too low.

    Notes
    -----
    Each analogue factor is discretised on its own by the bilinear transform with
    pre-warping at its own characteristic frequency ω_0 (ω_1, ω_2, ω_4, and √(ω_5 ω_6) for
    H_s):

    .. math::

        p \\leftarrow K\\,\\frac{z - 1}{z + 1}, \\qquad
        K = \\frac{\\omega_0}{\\tan(\\omega_0 / (2 f_s))},

    so that every factor's response at its own ω_0 (its corner, or its resonance) is
    reproduced exactly.  One common pre-warp frequency cannot do this: the factors' corners
    span 0.4 Hz to 100 Hz, and a common pre-warp at 100 Hz would shift the 0.4–12.5 Hz
    corners by the same factor (3.3 % at fs = 1 kHz, a 6.5 % gain error in the pass band),
    while a low one (or none) leaves the 100 Hz band limit 3.3 % low.  Only H_l is materially
    affected by warping (the other corners are below 13 Hz, where tan(ω/2fs) ≈ ω/2fs to
    0.06 % at fs = 1 kHz), and pre-warping it at f_2 puts the band-limiting −3 dB point
    exactly at 100 Hz.  Measured at fs = 1 kHz (|W| > 0.01): |W| within 0.07 % of the
    analogue up to 20 Hz and within 1 % up to 70 Hz (plain bilinear: 0.12 % and 51 Hz); at
    fs = 10 kHz within 0.5 % up to fs/4.  Above f_2 the bilinear frequency compression makes
    the digital roll-off steeper than the analogue one, which only affects frequencies the
    weighting already attenuates.
    """
    # imported on use (~1 s): the client of a distributed sweep never calls it
    from scipy import signal as _sig

    fs_value = _check_fs(fs, name)
    rows = []
    for zeros, poles, gain, omega0 in iso2631_sections(name):
        # scipy's bilinear_zpk uses p = 2*fs_arg*(z-1)/(z+1); choose fs_arg so that
        # 2*fs_arg = K = omega0 / tan(omega0 / (2 fs)).
        fs_warp = omega0 / (2.0 * np.tan(omega0 / (2.0 * fs_value)))
        zd, pd, kd = _sig.bilinear_zpk(zeros, poles, gain, fs_warp)
        rows.append(_sig.zpk2sos(zd, pd, kd))
    return np.vstack(rows)


def _as_signal(x: object, what: str) -> np.ndarray:
    """Validate a one-dimensional finite real signal."""
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"{what}: got a non-numeric value; must be a 1-D real array") from None
    if arr.ndim != 1 or arr.size == 0:
        raise ParameterError(f"{what}: got shape {arr.shape}; must be a non-empty 1-D array")
    bad = ~np.isfinite(arr)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ParameterError(
            f"{what}: got non-finite value {shown(arr[i])} at index {i}; all samples must be finite"
        )
    return arr


def weighted_acceleration(signal: np.ndarray, fs: float, name: str) -> np.ndarray:
    """Frequency-weighted acceleration a_w(t), filtered from rest.

    Parameters
    ----------
    signal : array_like, shape (n,)
        Acceleration [m/s² for ``"Wk"``, rad/s² for ``"We"``], sampled uniformly at ``fs``.
    fs : float
        Sampling rate [Hz], at least 400 Hz.
    name : str
        ``"Wk"`` or ``"We"``.

    Returns
    -------
    numpy.ndarray, shape (n,)
        Weighted acceleration, same unit as ``signal``.  The filter starts from zero state,
        so the first ~1/f_1 seconds carry the high pass's start-up transient.

    Raises
    ------
    ParameterError
        On a bad name, a too-low ``fs``, or a signal that is not 1-D and finite.
    """
    sos = iso2631_filter(name, fs)
    x = _as_signal(signal, "signal")
    from scipy import signal as _sig  # imported on use (~1 s), as in iso2631_filter

    return _sig.sosfilt(sos, x)


def rms(signal: np.ndarray) -> float:
    """Root mean square over the whole record.

    .. math:: x_{rms} = \\sqrt{\\tfrac1n \\textstyle\\sum_k x_k^2}

    Parameters
    ----------
    signal : array_like, shape (n,)
        Samples (any unit).

    Returns
    -------
    float
        RMS, same unit as ``signal``.

    Raises
    ------
    ParameterError
        If ``signal`` is not a non-empty finite 1-D array.
    """
    x = _as_signal(signal, "signal")
    return float(np.sqrt(np.mean(x * x)))


def peak(signal: np.ndarray) -> float:
    """Largest absolute value, max |x_k|.

    Parameters
    ----------
    signal : array_like, shape (n,)
        Samples (any unit).

    Returns
    -------
    float
        Peak, same unit as ``signal``.

    Raises
    ------
    ParameterError
        If ``signal`` is not a non-empty finite 1-D array.
    """
    x = _as_signal(signal, "signal")
    return float(np.max(np.abs(x)))


def weighted_rms(signal: np.ndarray, fs: float, name: str) -> float:
    """ISO 2631-1 weighted RMS acceleration a_w over the whole record.

    Parameters
    ----------
    signal : array_like, shape (n,)
        Acceleration [m/s² or rad/s²] sampled at ``fs``.
    fs : float
        Sampling rate [Hz], at least 400 Hz.
    name : str
        ``"Wk"`` or ``"We"``.

    Returns
    -------
    float
        a_w, same unit as ``signal``.

    Raises
    ------
    ParameterError
        As :func:`weighted_acceleration`.
    """
    return rms(weighted_acceleration(signal, fs, name))


def vdv(signal: np.ndarray, fs: float, name: str | None = None) -> float:
    """Vibration dose value, VDV = (∫ a_w⁴ dt)^{1/4}.

    Parameters
    ----------
    signal : array_like, shape (n,)
        Acceleration [m/s² or rad/s²] sampled at ``fs``.
    fs : float
        Sampling rate [Hz].  Any positive finite value when ``name`` is ``None``; at least
        400 Hz when a weighting is applied.
    name : str or None
        ``"Wk"`` or ``"We"`` to weight the signal first; ``None`` to use it as given (for a
        signal that is already weighted).

    Returns
    -------
    float
        VDV [m/s^1.75 for m/s² input].

    Raises
    ------
    ParameterError
        On a bad name or ``fs``, or a signal that is not 1-D and finite.

    Notes
    -----
    The integral is the rectangle sum Σ a_k⁴ / fs, which is exact for band-limited periodic
    signals sampled over whole periods.
    """
    if name is None:
        try:
            fs_value = float(fs)
        except (TypeError, ValueError):
            raise ParameterError(f"fs: got {shown(fs)}; must be a positive real number in "
                                 "Hz") from None
        if not np.isfinite(fs_value) or fs_value <= 0.0:
            raise ParameterError(f"fs: got {shown(fs)} Hz; must be finite and > 0")
        a = _as_signal(signal, "signal")
    else:
        fs_value = _check_fs(fs, name)
        a = weighted_acceleration(signal, fs_value, name)
    return float(np.sum(a**4) / fs_value) ** 0.25


_COMFORT_BANDS: tuple[tuple[float, float, str], ...] = (
    (0.0, 0.315, "not uncomfortable"),
    (0.315, 0.63, "a little uncomfortable"),
    (0.5, 1.0, "fairly uncomfortable"),
    (0.8, 1.6, "uncomfortable"),
    (1.25, 2.5, "very uncomfortable"),
    (2.0, np.inf, "extremely uncomfortable"),
)


def comfort_band(a_w: float) -> str:
    """Comfort reaction of ISO 2631-1 Annex C for a weighted RMS acceleration.

    Parameters
    ----------
    a_w : float
        Weighted RMS acceleration [m/s²], finite and >= 0.

    Returns
    -------
    str
        The band label.  The standard's bands overlap; in an overlap the two labels are
        joined by ``" / "``, lower band first, e.g. ``"a little uncomfortable / fairly
        uncomfortable"`` for 0.5 <= a_w < 0.63 m/s².

    Raises
    ------
    ParameterError
        If ``a_w`` is negative, not finite or not a number.

    Notes
    -----
    Bands in m/s² (docs/theory/equations.md §8), each closed below and open above: < 0.315 not
    uncomfortable; 0.315–0.63 a little uncomfortable; 0.5–1 fairly uncomfortable;
    0.8–1.6 uncomfortable; 1.25–2.5 very uncomfortable; > 2 extremely uncomfortable.
    """
    try:
        value = float(a_w)
    except (TypeError, ValueError):
        raise ParameterError(f"a_w: got {shown(a_w)}; must be a real number in m/s²") from None
    if not np.isfinite(value) or value < 0.0:
        raise ParameterError(f"a_w: got {shown(a_w)} m/s²; must be finite and >= 0")
    labels = [label for lo, hi, label in _COMFORT_BANDS if lo <= value < hi]
    return " / ".join(labels)


def _as_matrix(x: object, what: str, n: int, m: int) -> np.ndarray:
    """Validate a finite real array of shape (n, m)."""
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"{what}: got a non-numeric value; must be a real array") from None
    if arr.shape != (n, m):
        raise ParameterError(f"{what}: got shape {arr.shape}; must have shape ({n}, {m})")
    bad = ~np.isfinite(arr)
    if bad.any():
        i, j = (int(v) for v in np.argwhere(bad)[0])
        raise ParameterError(
            f"{what}: got non-finite value {shown(arr[i, j])} at [{i}, {j}]; all entries must be "
            "finite"
        )
    return arr


_UNIFORM_RTOL = 1e-6
"""Relative spread of time steps accepted as uniform: a time vector built as k*dt or by
repeated addition in double precision deviates by far less than 1e-6 of dt."""


def _sampling_rate(time: object) -> tuple[np.ndarray, float]:
    """Validate a uniformly spaced time vector and return it with its rate [Hz]."""
    t = _as_signal(time, "time")
    if t.size < 2:
        raise ParameterError(f"time: got {t.size} sample; needs at least 2 samples")
    dt = np.diff(t)
    if np.any(dt <= 0.0):
        i = int(np.flatnonzero(dt <= 0.0)[0])
        raise ParameterError(
            f"time: got a non-increasing step {shown(dt[i])} s at index {i}; must be strictly "
            "increasing"
        )
    mean_dt = (t[-1] - t[0]) / (t.size - 1)
    spread = float(np.max(np.abs(dt - mean_dt)))
    if spread > _UNIFORM_RTOL * mean_dt:
        raise ParameterError(
            f"time: step deviates by {shown(spread)} s from the mean step {shown(mean_dt)} s; "
            f"must be uniform to {_UNIFORM_RTOL:g} relative"
        )
    return t, 1.0 / mean_dt


def ride_metrics(
    time: np.ndarray,
    body_acc: np.ndarray,
    strokes: np.ndarray,
    tyre_loads: np.ndarray,
    static_tyre_loads: np.ndarray,
    forces: np.ndarray,
    *,
    pressure_margin: np.ndarray | None = None,
    step_times: np.ndarray | None = None,
) -> dict[str, float | None]:
    """All docs/conventions.md metrics of one closed-loop run.

    Parameters
    ----------
    time : array_like, shape (n,)
        Sample times [s], strictly increasing and uniformly spaced; 1/Δt >= 400 Hz (needed
        by the Wk filter).
    body_acc : array_like, shape (n, 3)
        Body accelerations [z̈ in m/s², θ̈ in rad/s², φ̈ in rad/s²].
    strokes : array_like, shape (n, 4)
        Suspension deflections z_i − z_ui [m], corners 1..4.
    tyre_loads : array_like, shape (n, 4)
        Dynamic tyre loads k_ti (q_i − z_ui) [N], deviation from the static load.
    static_tyre_loads : array_like, shape (4,)
        Static tyre loads [N], each > 0.
    forces : array_like, shape (n, 4)
        Actuator forces U_i [N].
    pressure_margin : array_like, shape (n, 4), optional
        P_s − |P_L| [Pa] for EH actuators; ``None`` for ideal actuators.
    step_times : array_like, shape (m,), optional
        Wall times of single controller evaluations [s], each >= 0; ``None`` if not timed.

    Returns
    -------
    dict of str to float or None
        Keys exactly :data:`METRIC_NAMES`, in that order:

        - ``peak_*_acc``: max |x| of each body acceleration;
        - ``rms_*_acc``: RMS over the whole record;
        - ``iso2631_awz`` [m/s²]: Wk-weighted RMS of heave over the whole record, the
          filter starting from rest;
        - ``max_stroke`` [m]: max |z_i − z_ui| over time and corners;
        - ``max_tyre_load_ratio`` [-]: max over time and corners of |dynamic load_i| /
          static load_i;
        - ``max_tyre_unload_ratio`` [-]: max over time and corners of −dynamic load_i /
          static load_i, the road-holding figure: at 1 the wheel would leave the ground
          (an extra key beside :data:`METRIC_NAMES`);
        - ``rms_tyre_load_ratio`` [-]: max over corners of RMS(dynamic load_i) / static
          load_i, the road-holding figure of a random road (an extra key);
        - ``max_actuator_force`` [N]: max |U_i|;
        - ``min_pressure_margin`` [Pa]: min over time and corners, or ``None``;
        - ``control_step_time_median`` [s]: median of ``step_times``, or ``None``.

        ``None`` means "not applicable" (never NaN); the JSON writer prints it as ``null``.

    Raises
    ------
    ParameterError
        If any argument has the wrong shape, a non-finite entry, a non-uniform time base,
        a sampling rate below 400 Hz, a non-positive static load or a negative step time.
        The message names the argument.
    """
    t, fs = _sampling_rate(time)
    n = t.size
    acc = _as_matrix(body_acc, "body_acc", n, 3)
    stroke = _as_matrix(strokes, "strokes", n, 4)
    tyre = _as_matrix(tyre_loads, "tyre_loads", n, 4)
    static = _as_signal(static_tyre_loads, "static_tyre_loads")
    if static.shape != (4,):
        raise ParameterError(
            f"static_tyre_loads: got shape {static.shape}; must have shape (4,)"
        )
    if np.any(static <= 0.0):
        j = int(np.flatnonzero(static <= 0.0)[0])
        raise ParameterError(
            f"static_tyre_loads: got {shown(static[j])} N at corner {j + 1}; each must be > 0"
        )
    force = _as_matrix(forces, "forces", n, 4)
    if fs < MIN_FS_FACTOR * weighting_parameters("Wk").f2:
        raise ParameterError(
            f"time: sampling rate 1/dt = {shown(fs)} Hz; iso2631_awz needs >= "
            f"{MIN_FS_FACTOR * weighting_parameters('Wk').f2:g} Hz"
        )

    margin: float | None = None
    if pressure_margin is not None:
        margin = float(np.min(_as_matrix(pressure_margin, "pressure_margin", n, 4)))
    step_median: float | None = None
    if step_times is not None:
        st = _as_signal(step_times, "step_times")
        if np.any(st < 0.0):
            i = int(np.flatnonzero(st < 0.0)[0])
            raise ParameterError(
                f"step_times: got {shown(st[i])} s at index {i}; wall times must be >= 0"
            )
        step_median = float(np.median(st))

    abs_acc = np.abs(acc)
    rms_acc = np.sqrt(np.mean(acc * acc, axis=0))
    values: dict[str, float | None] = {
        "peak_heave_acc": float(abs_acc[:, 0].max()),
        "peak_pitch_acc": float(abs_acc[:, 1].max()),
        "peak_roll_acc": float(abs_acc[:, 2].max()),
        "rms_heave_acc": float(rms_acc[0]),
        "rms_pitch_acc": float(rms_acc[1]),
        "rms_roll_acc": float(rms_acc[2]),
        "iso2631_awz": weighted_rms(acc[:, 0], fs, "Wk"),
        "max_stroke": float(np.abs(stroke).max()),
        "max_tyre_load_ratio": float((np.abs(tyre) / static).max()),
        "max_actuator_force": float(np.abs(force).max()),
        "min_pressure_margin": margin,
        "control_step_time_median": step_median,
    }
    out = {key: values[key] for key in METRIC_NAMES}
    out["max_tyre_unload_ratio"] = float(max((-tyre / static).max(), 0.0))
    out["rms_tyre_load_ratio"] = float((np.sqrt(np.mean(tyre * tyre, axis=0)) / static).max())
    return out


def percent_change(value: float, reference: float) -> float:
    """Relative change in percent, 100·(value − reference)/reference.

    Parameters
    ----------
    value : float
        The metric of the controller under test (any unit).
    reference : float
        The same metric of the reference (e.g. passive), same unit, non-zero.

    Returns
    -------
    float
        Change [%]; negative means a reduction.

    Raises
    ------
    ParameterError
        If ``reference`` is zero, or either argument is ``None`` (not applicable), not a
        number or not finite.
    """
    vals = []
    for label, v in (("value", value), ("reference", reference)):
        try:
            f = float(v)
        except (TypeError, ValueError):
            raise ParameterError(
                f"percent_change {label}: got {shown(v)}; must be a finite real number"
            ) from None
        if not np.isfinite(f):
            raise ParameterError(f"percent_change {label}: got {shown(v)}; must be finite")
        vals.append(f)
    if vals[1] == 0.0:
        raise ParameterError(
            "percent_change reference: got 0; the relative change is undefined, the reference "
            "must be non-zero"
        )
    return 100.0 * (vals[0] - vals[1]) / vals[1]
