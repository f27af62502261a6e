r"""Fractional operators and the fractional-order PID (FOPID) controller.

This module holds everything fractional in ehas (docs/theory/equations.md §7):

* Grünwald–Letnikov (GL) weights and a short-memory GL differintegrator for sampled signals;
* the Oustaloup recursive approximation of :math:`s^\alpha` (the standard
  :math:`k=-N\dots N` form) and Xue's refined variant, both returned as zeros, poles and gain
  in the ``scipy.signal`` convention, for any real order :math:`|\alpha| \le 5` (the integer
  part is split off and realised exactly);
* frequency responses evaluated in factored form and a zpk discretiser (Tustin with
  pre-warping, or matched pole-zero);
* :class:`FOPID`, the controller
  :math:`G(s) = K_P + K_I s^{-\lambda} + K_D s^{\mu} F(s)`, realised as two cascades of
  second-order sections (direct-form II transposed) with output saturation and anti-windup,
  vectorised over channels (the four corners of the force loop) and exported as a CasADi
  ``Function`` for the compiled simulator and for C;
* :class:`PID`, the integer-order baseline with the same realisation.

The tuned force-loop controllers of the EH corners built from these (``default_force_fopid``,
``default_force_pid``, ``force_gains``) live in :mod:`ehas.design.fullcar.force_fopid`.

No filter is ever expanded into polynomial coefficients of order higher than two: the
approximations stay in zpk form until :func:`scipy.signal.zpk2sos` pairs them into
quadratic sections.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ehas.errors import ParameterError
from ehas.solvers.block import CasadiBlock, Signal
from ehas.validation import finite, in_range, integer_at_least, non_negative, positive

__all__ = [
    "MAX_OPERATOR_ORDER",
    "MAX_FOPID_ORDER",
    "gl_weights",
    "gl_derivative",
    "GLDifferintegrator",
    "oustaloup",
    "oustaloup_refined",
    "zpk_freqresp",
    "sos_freqresp",
    "discretize_zpk",
    "FOPIDGains",
    "FOPIDSettings",
    "FOPID",
    "PID",
]

MAX_OPERATOR_ORDER = 5.0
"""Largest :math:`|\\alpha|` accepted by :func:`oustaloup` and :func:`oustaloup_refined`."""

MAX_FOPID_ORDER = 2.0
"""Largest integral order :math:`\\lambda` and derivative order :math:`\\mu` of :class:`FOPID`."""

ZPK = tuple[np.ndarray, np.ndarray, float]


# --------------------------------------------------------------------------- validation
def _check_band(w_low: Any, w_high: Any) -> tuple[float, float]:
    wl = positive("", "w_low", w_low)
    wh = finite("", "w_high", w_high)
    if wh <= wl:
        raise ParameterError(f"w_high must be > w_low = {wl!r} rad/s, got {w_high!r}")
    return wl, wh


def _check_alpha(alpha: Any) -> float:
    a = finite("", "alpha", alpha)
    if abs(a) > MAX_OPERATOR_ORDER:
        raise ParameterError(
            f"alpha must satisfy |alpha| <= {MAX_OPERATOR_ORDER}, got {alpha!r}"
        )
    return a


# ------------------------------------------------------------------- Grünwald–Letnikov
def gl_weights(alpha: float, n: int) -> np.ndarray:
    r"""Grünwald–Letnikov weights of :math:`D^\alpha`.

    .. math:: w_0 = 1, \qquad w_j = \Bigl(1 - \frac{\alpha + 1}{j}\Bigr) w_{j-1}

    which equals :math:`(-1)^j \binom{\alpha}{j}`.

    Parameters
    ----------
    alpha : float
        Order of the operator [-]; any finite real (negative for integration).
    n : int
        Number of weights, ``n >= 1``.

    Returns
    -------
    numpy.ndarray
        ``w_0 … w_{n-1}``, shape ``(n,)``.

    Raises
    ------
    ParameterError
        If ``alpha`` is not finite or ``n < 1``.
    """
    a = finite("", "alpha", alpha)
    n = integer_at_least("", "n", n, 1)
    w = np.empty(n)
    w[0] = 1.0
    for j in range(1, n):
        w[j] = (1.0 - (a + 1.0) / j) * w[j - 1]
    return w


def _scale_by_step(y: np.ndarray, alpha: float, h: float) -> np.ndarray:
    # Divide by h**alpha for alpha >= 0 and multiply by h**(-alpha) otherwise, so that the
    # integer cases (alpha = +1: backward difference, alpha = -1: rectangle rule) are
    # reproduced without the extra rounding of a reciprocal.
    if alpha >= 0.0:
        return y / h**alpha
    return y * h ** (-alpha)


def gl_derivative(
    signal: np.ndarray, alpha: float, h: float, memory: int | None = None
) -> np.ndarray:
    r"""Short-memory Grünwald–Letnikov differintegral of a sampled signal.

    .. math:: D^\alpha x_k \approx h^{-\alpha} \sum_{j=0}^{\min(k, L-1)} w_j\, x_{k-j}

    The signal is taken as zero before its first sample (the lower terminal is the time of
    sample 0).  The error is :math:`O(h)` for smooth signals with full memory.

    Parameters
    ----------
    signal : array_like
        Samples ``x_0 … x_{n-1}`` along axis 0 (shape ``(n,)`` or ``(n, channels)``).
    alpha : float
        Order [-] (``alpha < 0`` integrates).
    h : float
        Sample step [s], > 0.
    memory : int or None
        Memory length ``L`` (number of weights, ``>= 1``); ``None`` uses the full history.

    Returns
    -------
    numpy.ndarray
        :math:`D^\alpha x` at every sample, same shape as ``signal`` [unit of x / s^alpha].
    """
    x = np.asarray(signal, dtype=float)
    if x.ndim not in (1, 2) or x.shape[0] < 1:
        raise ParameterError(f"signal must have shape (n,) or (n, channels), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ParameterError("signal must be finite, got NaN or inf samples")
    a = finite("", "alpha", alpha)
    h = positive("", "h", h)
    n = x.shape[0]
    L = n if memory is None else min(integer_at_least("", "memory", memory, 1), n)
    w = gl_weights(a, L)
    import scipy.signal as sps  # imported on use: ~1 s, needed by few runs

    y = sps.lfilter(w, [1.0], x, axis=0)
    return _scale_by_step(y, a, h)


def _channel_samples(name: str, value: Any, n_channels: int) -> np.ndarray:
    """``value`` as ``n_channels`` finite floats (a scalar is one channel), else a
    ParameterError that shows the value as a list (``[1.0, nan]``).  Booleans, strings,
    complex numbers and ``None`` are refused, as everywhere in ehas (:mod:`ehas.validation`);
    other real numbers (a ``Fraction``) are read as floats."""
    arr = np.asarray(value)
    samples = None
    if arr.dtype.kind in "iuf":
        samples = arr.astype(float, copy=False).reshape(-1)  # as np.asarray(x, float)
    elif arr.dtype.kind == "O":
        try:
            samples = np.array([float(v) for v in arr.reshape(-1)
                                if not isinstance(v, (bool, str, bytes))])
        except (TypeError, ValueError):
            samples = None
        if samples is not None and samples.size != arr.size:
            samples = None
    if samples is None:
        raise ParameterError(f"{name} must be {n_channels} finite value(s), got {value!r}")
    if samples.shape != (n_channels,) or not np.all(np.isfinite(samples)):
        raise ParameterError(
            f"{name} must be {n_channels} finite value(s), got {samples.tolist()}")
    return samples


class GLDifferintegrator:
    r"""Real-time short-memory Grünwald–Letnikov operator :math:`D^\alpha`.

    Each call of :meth:`step` takes the newest sample and returns
    :math:`h^{-\alpha} \sum_{j=0}^{L-1} w_j x_{k-j}` over the last ``L`` samples (samples
    before the first are zero), i.e. the same numbers as :func:`gl_derivative`.

    Parameters
    ----------
    alpha : float
        Order [-].
    h : float
        Sample step [s].
    memory : int
        Memory length ``L`` (number of weights kept), ``>= 1``.
    n_channels : int
        Number of independent channels handled at once.
    """

    def __init__(self, alpha: float, h: float, memory: int, n_channels: int = 1) -> None:
        self.alpha = finite("", "alpha", alpha)
        self.h = positive("", "h", h)
        self.memory = integer_at_least("", "memory", memory, 1)
        self.n_channels = integer_at_least("", "n_channels", n_channels, 1)
        self._w = gl_weights(self.alpha, self.memory)
        self._hist = np.zeros((self.n_channels, self.memory))
        self._head = 0

    def reset(self) -> None:
        """Forget the history (all past samples zero)."""
        self._hist[:] = 0.0
        self._head = 0

    def step(self, x: float | np.ndarray) -> float | np.ndarray:
        """Feed one sample per channel and return :math:`D^\\alpha x` at that sample.

        Parameters
        ----------
        x : float or array_like, shape (n_channels,)
            Newest sample.

        Returns
        -------
        float or numpy.ndarray
            A float for one channel, else an array of shape ``(n_channels,)``.
        """
        xv = _channel_samples("x", x, self.n_channels)
        L = self.memory
        self._head = (self._head - 1) % L
        self._hist[:, self._head] = xv
        # Newest sample at self._head: index of x_{k-j} is (head + j) mod L.
        idx = (self._head + np.arange(L)) % L
        y = _scale_by_step(self._hist[:, idx] @ self._w, self.alpha, self.h)
        return float(y[0]) if self.n_channels == 1 else y


# --------------------------------------------------------------------------- Oustaloup
def _standard_fractional(beta: float, wl: float, wh: float, n: int) -> ZPK:
    ratio = wh / wl
    k = np.arange(-n, n + 1)
    zeros_w = wl * ratio ** ((k + n + 0.5 * (1.0 - beta)) / (2 * n + 1))
    poles_w = wl * ratio ** ((k + n + 0.5 * (1.0 + beta)) / (2 * n + 1))
    return -zeros_w, -poles_w, wh**beta


def _with_integer_part(z: np.ndarray, p: np.ndarray, k: float, m: int) -> ZPK:
    """Multiply a zpk by s**m: m zeros (m > 0) or -m poles (m < 0) at the origin."""
    z = np.asarray(z, dtype=complex)
    p = np.asarray(p, dtype=complex)
    if m > 0:
        z = np.concatenate([z, np.zeros(m)])
    elif m < 0:
        # Cancel origin zeros first (the refined filter carries one), then add poles.
        origin = np.flatnonzero(z == 0.0)
        n_cancel = min(len(origin), -m)
        z = np.delete(z, origin[:n_cancel])
        p = np.concatenate([p, np.zeros(-m - n_cancel)])
    return _tidy(z), _tidy(p), float(k)


def _tidy(r: np.ndarray) -> np.ndarray:
    """Return real roots as a float array, keep complex ones complex."""
    r = np.asarray(r, dtype=complex)
    if np.all(r.imag == 0.0):
        return r.real.copy()
    return r


def oustaloup(alpha: float, w_low: float, w_high: float, order: int) -> ZPK:
    r"""Oustaloup's recursive approximation of :math:`s^\alpha` (docs/theory/equations.md §7).

    For :math:`|\beta| < 1`,

    .. math::

        s^\beta \approx K \prod_{k=-N}^{N} \frac{s + \omega'_k}{s + \omega_k},\quad
        \omega'_k = \omega_b r^{(k + N + (1-\beta)/2)/(2N+1)},\quad
        \omega_k = \omega_b r^{(k + N + (1+\beta)/2)/(2N+1)},\quad K = \omega_h^\beta

    with :math:`r = \omega_h/\omega_b` (2N+1 zero/pole pairs).  Any other order
    :math:`|\alpha| \le 5` is split as :math:`s^\alpha = s^m s^{\alpha - m}`,
    :math:`m = \operatorname{trunc}(\alpha)`, and the integer part is realised exactly
    (``m`` zeros, or ``-m`` poles, at the origin).  ``alpha = 0`` gives gain 1.

    The zeros and poles are log-symmetric about :math:`\omega_c = \sqrt{\omega_b\omega_h}`
    (:math:`\omega'_k \omega_{-k} = \omega_c^2`), so the magnitude at :math:`\omega_c` is
    exactly :math:`\omega_c^\alpha`.

    Parameters
    ----------
    alpha : float
        Order [-], :math:`|\alpha| \le` :data:`MAX_OPERATOR_ORDER`.
    w_low, w_high : float
        Approximation band :math:`[\omega_b, \omega_h]` [rad/s], ``0 < w_low < w_high``.
    order : int
        N >= 1.

    Returns
    -------
    zeros, poles : numpy.ndarray
        Roots in rad/s (``scipy.signal`` convention: the zeros are :math:`-\omega'_k`).
    gain : float
        K.
    """
    a = _check_alpha(alpha)
    wl, wh = _check_band(w_low, w_high)
    n = integer_at_least("", "order", order, 1)
    m = int(math.trunc(a))
    beta = a - m
    if beta == 0.0:
        return _with_integer_part(np.empty(0), np.empty(0), 1.0, m)
    z, p, k = _standard_fractional(beta, wl, wh, n)
    return _with_integer_part(z, p, k, m)


def _quadratic_roots(c2: float, c1: float, c0: float) -> np.ndarray:
    """Roots of c2 s^2 + c1 s + c0 without cancellation (c1 > 0)."""
    disc = c1 * c1 - 4.0 * c2 * c0
    if disc >= 0.0:
        q = -0.5 * (c1 + math.sqrt(disc))
        return np.array([q / c2, c0 / q], dtype=complex)
    re = -c1 / (2.0 * c2)
    im = math.sqrt(-disc) / (2.0 * c2)
    return np.array([re + 1j * im, re - 1j * im])


def oustaloup_refined(
    alpha: float,
    w_low: float,
    w_high: float,
    order: int,
    b: float = 10.0,
    d: float = 9.0,
) -> ZPK:
    r"""Xue's refined Oustaloup approximation of :math:`s^\alpha`.

    For :math:`0 < \beta < 1` (Xue, Chen & Atherton, *Linear Feedback Control*, SIAM 2007,
    §8; the same formula as ``new_fod`` of the FOTF/FOMCON toolboxes):

    .. math::

        s^\beta \approx \Bigl(\frac{d\,\omega_h}{b}\Bigr)^\beta
        \frac{d s^2 + b\,\omega_h s}{d(1-\beta)s^2 + b\,\omega_h s + d\beta}
        \prod_{k=-N}^{N} \frac{s + \omega'_k}{s + \omega_k}

    with :math:`\omega'_k, \omega_k` those of :func:`oustaloup`.  Any other order
    :math:`|\alpha| \le 5` is split as :math:`s^\alpha = s^m s^\beta` with
    :math:`m = \lfloor\alpha\rfloor`, :math:`\beta = \alpha - m \in [0, 1)` (the formula
    needs :math:`\beta > 0` for a stable denominator).  For :math:`m < 0` the zero at the
    origin of the correction factor cancels one of the origin poles of :math:`s^m` exactly,
    so e.g. :math:`s^{-0.5}` has no pole at the origin.

    Properties worth knowing (checked in the tests):

    * the correction factor behaves like :math:`s` below :math:`d\beta/(b\,\omega_h)`, a
      corner that sits just below :math:`\omega_b` only when :math:`\omega_b\omega_h = 1`
      rad²/s², the case the formula was built for.  There it cuts the inner-band phase error
      of the standard filter about tenfold; on bands with :math:`\omega_b\omega_h \gg 1`
      it brings little;
    * mid-band the factor is ≈ 1, so the magnitude sits :math:`(d/b)^\beta` below the
      ideal one (−0.46 dB for β = 0.5 with b = 10, d = 9): it trades magnitude for phase.

    Parameters
    ----------
    alpha : float
        Order [-], :math:`|\alpha| \le` :data:`MAX_OPERATOR_ORDER`.
    w_low, w_high : float
        Band [rad/s], ``0 < w_low < w_high``.
    order : int
        N >= 1.
    b, d : float
        Xue's weighting constants (> 0); the recommended values are 10 and 9.

    Returns
    -------
    zeros, poles : numpy.ndarray
        Roots in rad/s.
    gain : float
        Gain of the factored form.
    """
    a = _check_alpha(alpha)
    wl, wh = _check_band(w_low, w_high)
    n = integer_at_least("", "order", order, 1)
    b = positive("", "b", b)
    d = positive("", "d", d)
    m = int(math.floor(a))
    beta = a - m
    if beta == 0.0:
        return _with_integer_part(np.empty(0), np.empty(0), 1.0, m)
    z, p, k = _standard_fractional(beta, wl, wh, n)
    # d s^2 + b wh s = d s (s + b wh / d);  denominator d(1-beta) s^2 + b wh s + d beta.
    z = np.concatenate([z, [0.0, -b * wh / d]]).astype(complex)
    p = np.concatenate([p.astype(complex), _quadratic_roots(d * (1.0 - beta), b * wh, d * beta)])
    k = (d * wh / b) ** beta * d / (d * (1.0 - beta))
    return _with_integer_part(z, p, k, m)


# ------------------------------------------------------------------ frequency responses
def zpk_freqresp(
    z: np.ndarray, p: np.ndarray, k: float, w: np.ndarray, dt: float | None = None
) -> np.ndarray:
    r"""Frequency response of a zpk model, evaluated factor by factor.

    .. math:: H = k \prod_i \frac{x - z_i}{x - p_i}, \qquad
              x = j\omega \ \text{(analogue)}, \quad x = e^{j\omega\,dt} \ \text{(discrete)}

    Zeros and poles are taken in pairs so that no intermediate product overflows; no
    polynomial is ever formed.

    Parameters
    ----------
    z, p : array_like
        Zeros and poles [rad/s for analogue, dimensionless for discrete].
    k : float
        Gain.
    w : array_like
        Angular frequencies [rad/s].
    dt : float or None
        Sample time [s] of a discrete model; ``None`` for an analogue one.

    Returns
    -------
    numpy.ndarray
        Complex response, same shape as ``w``.
    """
    w = np.asarray(w, dtype=float)
    x = 1j * w if dt is None else np.exp(1j * w * positive("", "dt", dt))
    z = np.asarray(z, dtype=complex).reshape(-1)
    p = np.asarray(p, dtype=complex).reshape(-1)
    h = np.full(w.shape, complex(k))
    n_pair = min(len(z), len(p))
    for i in range(n_pair):
        h = h * ((x - z[i]) / (x - p[i]))
    for zi in z[n_pair:]:
        h = h * (x - zi)
    for pi in p[n_pair:]:
        h = h / (x - pi)
    return h


def sos_freqresp(sos: np.ndarray, w: np.ndarray, dt: float) -> np.ndarray:
    """Frequency response of discrete second-order sections at ``z = exp(j w dt)``.

    Parameters
    ----------
    sos : array_like, shape (n_sections, 6)
        Rows ``[b0, b1, b2, 1, a1, a2]`` in powers of :math:`z^{-1}`.
    w : array_like
        Angular frequencies [rad/s].
    dt : float
        Sample time [s].

    Returns
    -------
    numpy.ndarray
        Complex response, same shape as ``w``.
    """
    w = np.asarray(w, dtype=float)
    zi = np.exp(-1j * w * positive("", "dt", dt))
    h = np.ones(w.shape, dtype=complex)
    for b0, b1, b2, a0, a1, a2 in np.asarray(sos, dtype=float):
        h = h * ((b0 + zi * (b1 + zi * b2)) / (a0 + zi * (a1 + zi * a2)))
    return h


def discretize_zpk(
    z: np.ndarray,
    p: np.ndarray,
    k: float,
    dt: float,
    method: str = "tustin",
    warp_frequency: float | None = None,
) -> ZPK:
    r"""Discretise a proper analogue zpk model, staying in zpk form.

    ``"tustin"``: bilinear map with pre-warping at :math:`\omega_p`,
    :math:`s = c\,(z-1)/(z+1)`, :math:`c = \omega_p / \tan(\omega_p\,dt/2)`.  The discrete
    response at :math:`\omega` equals the analogue one at
    :math:`\omega' = c \tan(\omega\,dt/2)`; at :math:`\omega_p` both agree exactly.

    ``"matched"``: matched pole-zero map :math:`z_i = e^{s_i dt}`; each zero at infinity
    (relative degree) goes to :math:`z = -1`, and the gain is chosen so that the magnitudes
    agree at :math:`\omega_p`.

    Parameters
    ----------
    z, p : array_like
        Analogue zeros and poles [rad/s], ``len(z) <= len(p)``.
    k : float
        Analogue gain.
    dt : float
        Sample time [s].
    method : {"tustin", "matched"}
        Discretisation method.
    warp_frequency : float or None
        :math:`\omega_p` [rad/s] in :math:`(0, \pi/dt)`; ``None`` means :math:`1/dt`.

    Returns
    -------
    zeros, poles : numpy.ndarray
        Discrete roots (as many zeros as poles).
    gain : float
    """
    dt = positive("", "dt", dt)
    nyq = math.pi / dt
    wp = 1.0 / dt if warp_frequency is None else positive("", "warp_frequency", warp_frequency)
    if wp >= nyq:
        raise ParameterError(f"warp_frequency must be < pi/dt = {nyq:.6g} rad/s, got {wp!r}")
    z = np.asarray(z, dtype=complex).reshape(-1)
    p = np.asarray(p, dtype=complex).reshape(-1)
    k = finite("", "k", k)
    if len(z) > len(p):
        raise ParameterError(
            f"the model must be proper: got {len(z)} zeros and {len(p)} poles "
            "(allowed: zeros <= poles)"
        )
    if method == "tustin":
        import scipy.signal as sps  # imported on use: ~1 s, needed by few runs

        fs_eff = wp / (2.0 * math.tan(0.5 * wp * dt))
        zd, pd, kd = sps.bilinear_zpk(z, p, k, fs_eff)
        return _tidy(zd), _tidy(pd), float(np.real(kd))
    if method == "matched":
        zd = np.concatenate([np.exp(z * dt), -np.ones(len(p) - len(z))])
        pd = np.exp(p * dt)
        hc = zpk_freqresp(z, p, 1.0, np.array([wp]))[0]
        hd = zpk_freqresp(zd, pd, 1.0, np.array([wp]), dt=dt)[0]
        return _tidy(zd), _tidy(pd), float(k * abs(hc) / abs(hd))
    raise ParameterError(f"method must be 'tustin' or 'matched', got {method!r}")


# ------------------------------------------------------------------------------ FOPID
@dataclass(frozen=True)
class FOPIDGains:
    r"""Gains and orders of :math:`G(s) = K_P + K_I s^{-\lambda} + K_D s^{\mu}`."""

    kp: float = 1.0
    """Proportional gain K_P [unit of u / unit of e], finite, >= 0."""
    ki: float = 0.0
    """Integral gain K_I [u / (e s^λ)], finite, >= 0."""
    kd: float = 0.0
    """Derivative gain K_D [u s^μ / e], finite, >= 0."""
    lam: float = 1.0
    """Integral order λ [-], 0 < λ <= 2 (integers are realised exactly)."""
    mu: float = 1.0
    """Derivative order μ [-], 0 < μ <= 2 (integers are realised exactly)."""

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd"):
            non_negative("FOPIDGains", name, getattr(self, name))
        for name in ("lam", "mu"):
            in_range("FOPIDGains", name, getattr(self, name), 0.0, MAX_FOPID_ORDER,
                     low_open=True)


_APPROXIMATIONS = ("oustaloup", "refined")
_DISCRETIZATIONS = ("tustin", "matched")
_ANTI_WINDUPS = ("back-calculation", "clamping", "none")


@dataclass(frozen=True)
class FOPIDSettings:
    r"""Realisation settings of :class:`FOPID`.

    Nyquist rule: ``w_high``, ``rolloff_frequency`` and the pre-warp frequency must all lie
    strictly below the Nyquist frequency :math:`\pi/dt`.  The discrete filters follow the
    analogue approximation closely only well below it (see the tests: to 0.3 Nyquist).
    """

    dt: float = 1e-3
    """Controller sample time [s], > 0 (1 kHz by default, docs/conventions.md)."""
    w_low: float = 0.1
    """Lower edge ω_b of the fractional approximation band [rad/s], > 0."""
    w_high: float = 1000.0
    """Upper edge ω_h of the approximation band [rad/s], w_low < w_high < π/dt."""
    order: int = 4
    """Oustaloup order N >= 1 (2N+1 zero/pole pairs per fractional operator)."""
    approximation: str = "oustaloup"
    """"oustaloup" (standard, :func:`oustaloup`) or "refined" (:func:`oustaloup_refined`)."""
    rolloff_frequency: float = 1000.0
    """Corner ω_f of the derivative roll-off F(s) = (ω_f/(s+ω_f))^m, m = max(1, ceil(μ))
    [rad/s], 0 < ω_f < π/dt."""
    discretization: str = "tustin"
    """"tustin" (bilinear, pre-warped at warp_frequency) or "matched" (matched pole-zero,
    magnitude matched at warp_frequency)."""
    warp_frequency: float | None = None
    """Pre-warp (Tustin) / gain-match (matched) frequency [rad/s] in (0, π/dt);
    None means the band centre sqrt(w_low w_high)."""
    u_min: float = -math.inf
    """Lower output limit [unit of u]; -inf for none."""
    u_max: float = math.inf
    """Upper output limit [unit of u], > u_min; +inf for none."""
    anti_windup: str = "back-calculation"
    """"back-calculation": the integral path is fed K_I e + k_aw (u_sat - u) of the previous
    sample; "clamping": the integral path (states and output) is held while the output is
    saturated and K_I e pushes further into saturation; "none"."""
    aw_gain: float = 100.0
    """Back-calculation gain k_aw [1/s^λ], >= 0 (100 → 10 ms tracking time for λ = 1);
    keep k_aw·dt^λ below about 1 for a well-damped tracking loop."""

    def __post_init__(self) -> None:
        dt = positive("FOPIDSettings", "dt", self.dt)
        nyq = math.pi / dt
        wl = positive("FOPIDSettings", "w_low", self.w_low)
        wh = finite("FOPIDSettings", "w_high", self.w_high)
        if wh <= wl:
            raise ParameterError(
                f"FOPIDSettings.w_high must be > w_low = {wl!r} rad/s, got {self.w_high!r}"
            )
        if wh >= nyq:
            raise ParameterError(
                f"FOPIDSettings.w_high must be < Nyquist pi/dt = {nyq:.6g} rad/s, "
                f"got {self.w_high!r}"
            )
        integer_at_least("FOPIDSettings", "order", self.order, 1)
        if self.approximation not in _APPROXIMATIONS:
            raise ParameterError(
                f"FOPIDSettings.approximation must be one of {_APPROXIMATIONS}, "
                f"got {self.approximation!r}"
            )
        wf = positive("FOPIDSettings", "rolloff_frequency", self.rolloff_frequency)
        if wf >= nyq:
            raise ParameterError(
                f"FOPIDSettings.rolloff_frequency must be < pi/dt = {nyq:.6g} rad/s, "
                f"got {self.rolloff_frequency!r}"
            )
        if self.discretization not in _DISCRETIZATIONS:
            raise ParameterError(
                f"FOPIDSettings.discretization must be one of {_DISCRETIZATIONS}, "
                f"got {self.discretization!r}"
            )
        if self.warp_frequency is not None:
            wp = positive("FOPIDSettings", "warp_frequency", self.warp_frequency)
            if wp >= nyq:
                raise ParameterError(
                    f"FOPIDSettings.warp_frequency must be < pi/dt = {nyq:.6g} rad/s, "
                    f"got {self.warp_frequency!r}"
                )
        for name in ("u_min", "u_max"):
            v = getattr(self, name)
            if (isinstance(v, bool) or not isinstance(v, int | float | np.floating)
                    or math.isnan(float(v))):
                raise ParameterError(f"FOPIDSettings.{name} must be a real number, got {v!r}")
        if not float(self.u_min) < float(self.u_max):
            raise ParameterError(
                f"FOPIDSettings.u_max must be > u_min = {self.u_min!r}, got {self.u_max!r}"
            )
        if self.anti_windup not in _ANTI_WINDUPS:
            raise ParameterError(
                f"FOPIDSettings.anti_windup must be one of {_ANTI_WINDUPS}, "
                f"got {self.anti_windup!r}"
            )
        kaw = finite("FOPIDSettings", "aw_gain", self.aw_gain)
        if kaw < 0.0:
            raise ParameterError(f"FOPIDSettings.aw_gain must be >= 0, got {self.aw_gain!r}")

    @property
    def warp(self) -> float:
        """The pre-warp / gain-match frequency in use [rad/s]."""
        if self.warp_frequency is None:
            return math.sqrt(self.w_low * self.w_high)
        return float(self.warp_frequency)


class _FloatOps:
    """Element-wise operations of the step kernel on Python floats (one channel)."""

    minimum = staticmethod(min)
    maximum = staticmethod(max)

    @staticmethod
    def where(c: Any, a: Any, b: Any) -> Any:
        return a if c else b

    @staticmethod
    def logical_and(a: Any, b: Any) -> Any:
        return a and b

    @staticmethod
    def logical_or(a: Any, b: Any) -> Any:
        return a or b


class _CasadiOps:
    """The same operations on CasADi SX scalars."""

    minimum = staticmethod(ca.fmin)
    maximum = staticmethod(ca.fmax)
    logical_and = staticmethod(ca.logic_and)
    logical_or = staticmethod(ca.logic_or)

    @staticmethod
    def where(c: Any, a: Any, b: Any) -> Any:
        return ca.if_else(c, a, b)


class FOPID:
    r"""Discrete fractional-order PID with saturation and anti-windup.

    .. math:: G(s) = K_P + K_I\, s^{-\lambda} + K_D\, s^{\mu}\,
              \Bigl(\frac{\omega_f}{s + \omega_f}\Bigr)^{m},\qquad m = \max(1, \lceil\mu\rceil)

    The fractional operators are replaced by the Oustaloup approximation selected in
    ``settings`` (integer orders are realised exactly: :math:`s^{-1}` is an ideal
    integrator, :math:`s` an ideal differentiator), discretised by the stated method and
    paired into second-order sections.  The command is

    .. math:: u_k = \operatorname{sat}_{[u_{min}, u_{max}]}\bigl(K_P e_k + y^I_k + y^D_k\bigr)

    where :math:`y^D = K_D H_\mu F\,e` and :math:`y^I = H_{-\lambda} v` with
    :math:`v_k = K_I e_k + k_{aw}(u_{k-1} - \bar u_{k-1})` under back-calculation
    (:math:`\bar u` the unsaturated command; the one-sample delay avoids an algebraic
    loop).  Under clamping (conditional integration) the integral path keeps its states
    and its previous output on every sample where the tentative command lies beyond a
    limit and :math:`K_I e_k` pushes further out, so the command may rest just inside the
    limit.  Each section runs in direct form II transposed; the Python :meth:`step` and
    :meth:`casadi_step` perform the same floating-point operations in the same order.

    Integer orders (λ or μ equal to 1 or 2) use no approximation: :math:`s^{-1}` is an
    ideal integrator (a pole at z = 1 after discretisation) and :math:`s` an ideal
    differentiator under the roll-off, so λ = μ = 1 is exactly the textbook PID with a
    first-order derivative filter (see :class:`PID`).  Fractional orders above 1 keep
    their integer part exact (e.g. :math:`s^{-1.5} = s^{-1} s^{-0.5}`).

    State layout (per channel, channel-major in the flat vector): the two states of every
    integral-path section, then of every derivative-path section, then one anti-windup
    memory (previous saturation excess :math:`u - \bar u`, or the held integral output
    under clamping).

    Parameters
    ----------
    gains : FOPIDGains
        Gains and orders.
    settings : FOPIDSettings or None
        Realisation; ``None`` for the defaults.
    n_channels : int
        Number of identical, independent channels (4 for the four corners).

    Attributes
    ----------
    name : str
        ``"fopid"`` (``"pid"`` for :class:`PID`): with :meth:`initial_state` and
        :meth:`casadi_step` this makes the controller a
        :class:`~ehas.design.fullcar.force_loop.ForceFeedback` of the EH force loop.
    """

    name = "fopid"

    def __init__(
        self,
        gains: FOPIDGains,
        settings: FOPIDSettings | None = None,
        n_channels: int = 1,
    ) -> None:
        if not isinstance(gains, FOPIDGains):
            raise ParameterError(f"gains must be a FOPIDGains, got {type(gains).__name__}")
        settings = FOPIDSettings() if settings is None else settings
        if not isinstance(settings, FOPIDSettings):
            raise ParameterError(
                f"settings must be a FOPIDSettings, got {type(settings).__name__}"
            )
        self.gains = gains
        self.settings = settings
        self.n_channels = integer_at_least("", "n_channels", n_channels, 1)
        s = settings
        self.rolloff_order = max(1, math.ceil(gains.mu))
        self._zpk_i = self._operator(-gains.lam)
        z, p, k = self._operator(gains.mu)
        wf = s.rolloff_frequency
        p = np.concatenate([np.asarray(p, dtype=complex), -wf * np.ones(self.rolloff_order)])
        self._zpk_d = (np.asarray(z), _tidy(p), gains.kd * k * wf**self.rolloff_order)
        self._dzpk_i = discretize_zpk(*self._zpk_i, s.dt, s.discretization, s.warp)
        self._dzpk_d = discretize_zpk(*self._zpk_d, s.dt, s.discretization, s.warp)
        import scipy.signal as sps  # imported on use: ~1 s, needed by few runs

        self.sos_i = sps.zpk2sos(*self._dzpk_i)
        self.sos_d = sps.zpk2sos(*self._dzpk_d)
        # The input scaling of the integral path is folded into the b-coefficients of its
        # first section (as CasADi folds constant products), so that the NumPy and CasADi
        # kernels perform identical floating-point operations.
        self._sos_i_ki = self.sos_i.copy()
        self._sos_i_ki[0, :3] *= gains.ki
        self._sos_i_kaw = self.sos_i.copy()
        self._sos_i_kaw[0, :3] *= settings.aw_gain
        self._rows = {
            key: tuple(tuple(float(c) for c in row) for row in sos)
            for key, sos in (
                ("i", self.sos_i),
                ("i_ki", self._sos_i_ki),
                ("i_kaw", self._sos_i_kaw),
                ("d", self.sos_d),
            )
        }
        self._n_i = 2 * len(self.sos_i)
        self._n_d = 2 * len(self.sos_d)
        self._state = np.zeros((self.n_channels, self.states_per_channel))

    # ----------------------------------------------------------------- realisation
    def _operator(self, alpha: float) -> ZPK:
        s = self.settings
        if float(alpha).is_integer():
            return oustaloup(alpha, s.w_low, s.w_high, s.order)  # exact s^m
        if s.approximation == "refined":
            return oustaloup_refined(alpha, s.w_low, s.w_high, s.order)
        return oustaloup(alpha, s.w_low, s.w_high, s.order)

    @property
    def states_per_channel(self) -> int:
        """Number of filter and anti-windup states of one channel."""
        return self._n_i + self._n_d + 1

    @property
    def n_states(self) -> int:
        """Length of the flat state vector (all channels)."""
        return self.n_channels * self.states_per_channel

    @property
    def state(self) -> np.ndarray:
        """Copy of the flat state vector, channel-major, shape ``(n_states,)``."""
        return self._state.ravel().copy()

    def initial_state(self) -> np.ndarray:
        """Initial flat state of the compiled step (all filters at rest): zeros (n_states,)."""
        return np.zeros(self.n_states)

    def reset(self, state: np.ndarray | None = None) -> None:
        """Zero the state, or set it to a given flat vector of length :attr:`n_states`."""
        if state is None:
            self._state[:] = 0.0
            return
        x = np.asarray(state, dtype=float).reshape(-1)
        if x.shape != (self.n_states,) or not np.all(np.isfinite(x)):
            raise ParameterError(
                f"state must be {self.n_states} finite values, got shape {x.shape}"
            )
        self._state[:] = x.reshape(self.n_channels, self.states_per_channel)

    def integral_zpk(self, discrete: bool = False) -> ZPK:
        """Zpk of the unit-gain integral operator H_{-λ} (analogue or discrete)."""
        return self._dzpk_i if discrete else self._zpk_i

    def derivative_zpk(self, discrete: bool = False) -> ZPK:
        """Zpk of the derivative path K_D H_μ F (analogue or discrete)."""
        return self._dzpk_d if discrete else self._zpk_d

    # ---------------------------------------------------------------- frequency responses
    def continuous_freqresp(self, w: np.ndarray, rolloff: bool = False) -> np.ndarray:
        r"""Ideal fractional response :math:`K_P + K_I (j\omega)^{-\lambda} + K_D (j\omega)^\mu`.

        Parameters
        ----------
        w : array_like
            Angular frequencies [rad/s], > 0.
        rolloff : bool
            Multiply the derivative term by the roll-off F(jω).
        """
        w = np.asarray(w, dtype=float)
        if not np.all(w > 0.0):
            raise ParameterError("w must be > 0 rad/s for the ideal fractional response")
        g = self.gains
        jw = 1j * w
        d = g.kd * np.exp(g.mu * np.log(jw))
        if rolloff:
            wf = self.settings.rolloff_frequency
            d = d * (wf / (jw + wf)) ** self.rolloff_order
        return g.kp + g.ki * np.exp(-g.lam * np.log(jw)) + d

    def approx_freqresp(self, w: np.ndarray) -> np.ndarray:
        """Response of the analogue zpk realisation (Oustaloup and roll-off) [rad/s]."""
        g = self.gains
        return (
            g.kp
            + g.ki * zpk_freqresp(*self._zpk_i, w)
            + zpk_freqresp(*self._zpk_d, w)
        )

    def discrete_freqresp(self, w: np.ndarray) -> np.ndarray:
        """Response of the realised second-order sections at ``z = exp(j w dt)`` [rad/s]."""
        g = self.gains
        dt = self.settings.dt
        return g.kp + g.ki * sos_freqresp(self.sos_i, w, dt) + sos_freqresp(self.sos_d, w, dt)

    # ------------------------------------------------------------------------- stepping
    @staticmethod
    def _cascade(sos: tuple, states: list, x: Any) -> tuple[Any, list]:
        new = []
        for i, (b0, b1, b2, _a0, a1, a2) in enumerate(sos):
            s1, s2 = states[2 * i], states[2 * i + 1]
            y = b0 * x + s1
            new.append((b1 * x - a1 * y) + s2)
            new.append(b2 * x - a2 * y)
            x = y
        return x, new

    def _kernel(self, states: list, e: Any, ops: Any) -> tuple[list, Any]:
        g, s = self.gains, self.settings
        st_i = states[: self._n_i]
        st_d = states[self._n_i : self._n_i + self._n_d]
        mem = states[-1]
        rows = self._rows
        y_d, new_d = self._cascade(rows["d"], st_d, e)
        # Integral-path input v = K_I e (+ k_aw * memory under back-calculation).  A single
        # scaled term is fed through pre-scaled first-section coefficients (see __init__).
        back_calc = s.anti_windup == "back-calculation" and s.aw_gain != 0.0
        if back_calc and g.ki != 0.0:
            y_i, new_i = self._cascade(rows["i"], st_i, g.ki * e + s.aw_gain * mem)
        elif back_calc:
            y_i, new_i = self._cascade(rows["i_kaw"], st_i, mem)
        else:
            y_i, new_i = self._cascade(rows["i_ki"], st_i, e)
        if s.anti_windup == "clamping":
            u_try = (g.kp * e + y_i) + y_d
            v = g.ki * e
            hold = ops.logical_or(
                ops.logical_and(u_try > s.u_max, v > 0.0),
                ops.logical_and(u_try < s.u_min, v < 0.0),
            )
            y_i = ops.where(hold, mem, y_i)
            new_i = [ops.where(hold, old, nw) for old, nw in zip(st_i, new_i, strict=True)]
        u_lin = (g.kp * e + y_i) + y_d
        u = ops.minimum(ops.maximum(u_lin, s.u_min), s.u_max)
        new_mem = y_i if s.anti_windup == "clamping" else u - u_lin
        return [*new_i, *new_d, new_mem], u

    def step(self, error: float | np.ndarray) -> float | np.ndarray:
        """Advance one sample.

        Parameters
        ----------
        error : float or array_like, shape (n_channels,)
            Control error e_k of every channel [unit of e].

        Returns
        -------
        float or numpy.ndarray
            Saturated command u_k (a float for one channel) [unit of u].
        """
        e = _channel_samples("error", error, self.n_channels)
        # One channel at a time on Python floats: for these small filters this is faster
        # than NumPy arrays over four channels, and it is the arithmetic of casadi_step.
        u = np.empty(self.n_channels)
        for c in range(self.n_channels):
            new, u[c] = self._kernel(self._state[c].tolist(), float(e[c]), _FloatOps)
            self._state[c] = new
        return float(u[0]) if self.n_channels == 1 else u

    def casadi_step(self, name: str = "fopid_step") -> ca.Function:
        """The step as a CasADi SX function ``(state, error) -> (state_next, command)``.

        The same arithmetic as :meth:`step` (sections, saturation, anti-windup), with the
        filter states explicit in ``state`` (layout of :attr:`state`), so it can be
        embedded in a compiled simulation loop or exported to C.

        Returns
        -------
        casadi.Function
            Inputs ``state`` (n_states) and ``error`` (n_channels); outputs ``state_next``
            (n_states) and ``command`` (n_channels).
        """
        n = self.states_per_channel
        x = ca.SX.sym("state", self.n_states)
        e = ca.SX.sym("error", self.n_channels)
        x_next, u = [], []
        for c in range(self.n_channels):
            states = [x[c * n + j] for j in range(n)]
            new, uc = self._kernel(states, e[c], _CasadiOps)
            x_next.extend(new)
            u.append(uc)
        return ca.Function(
            name,
            [x, e],
            [ca.vertcat(*x_next), ca.vertcat(*u)],
            ["state", "error"],
            ["state_next", "command"],
            {"cse": True},
        )


    def block(self, *, error: Signal | None = None, command: Signal | None = None,
              name: str | None = None) -> CasadiBlock:
        """The controller as a block ``error -> command`` sampled at ``settings.dt``, its
        state the filter states (layout of :attr:`state`, initially :meth:`initial_state`).

        ``error`` and ``command`` default to ports of ``n_channels`` elements in ``"-"``;
        give your own to carry units (the EH force loop uses ``force_error`` [N] and
        ``feedback`` [A]).
        """
        error = error or Signal("error", self.n_channels, "-")
        command = command or Signal("command", self.n_channels, "-")
        return CasadiBlock(self.casadi_step(), [error], [command], self.settings.dt,
                           x0=self.initial_state(), name=name or self.name)


class PID(FOPID):
    """Integer PID baseline: :class:`FOPID` with λ = μ = 1 (exact integrator and
    differentiator with first-order roll-off, no approximation).

    Parameters
    ----------
    kp, ki, kd : float
        Gains [u/e], [u/(e s)], [u s/e], >= 0.
    settings : FOPIDSettings or None
        Realisation (the band and order are not used).
    n_channels : int
        Number of channels.
    """

    name = "pid"

    def __init__(
        self,
        kp: float,
        ki: float,
        kd: float,
        settings: FOPIDSettings | None = None,
        n_channels: int = 1,
    ) -> None:
        super().__init__(FOPIDGains(kp=kp, ki=ki, kd=kd, lam=1.0, mu=1.0), settings, n_channels)
