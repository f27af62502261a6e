"""Road inputs of the full-car model: ISO 8608 random roads, the bump test and CSV profiles.

Every road is returned as a :class:`RoadProfile`: the road height under each of the four
wheels, sampled on a uniform time grid, in the corner order of the full-car model
(1 front-left, 2 front-right, 3 rear-left, 4 rear-right).  Wheels 1 and 3 run on the left
track, wheels 2 and 4 on the right track, and the rear wheels see their track delayed by
``wheelbase / speed``.

Distance convention
-------------------
Distances along the road are measured from the position of the front axle at ``t = 0``.
At time ``t`` the front wheels are at ``x = v t`` and the rear wheels at ``x = v t - L``,
with ``L`` the wheelbase (``a + b``) and ``v`` the constant forward speed.

Time grid
---------
Every generator samples ``t_k = k dt`` for ``k = 0 .. floor(duration/dt)``, so the last
sample is at or just below ``duration``.

Sources: docs/theory/equations.md §3 (paper eqs. 11-15 and the bump of Fig. 7), ISO 8608:2016.
"""

from __future__ import annotations

import csv
import math
import re
import types
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ehas.errors import ParameterError
from ehas.validation import non_negative, positive, shown

__all__ = [
    "ISO8608_CLASSES",
    "N0",
    "N00",
    "TRACK_MODES",
    "RoadProfile",
    "Iso8608Road",
    "BumpTest",
    "iso8608_class_bounds",
    "iso8608_psd",
    "road_psd",
    "ou_coefficients",
    "iso8608_road",
    "bump_road",
    "PAPER_BUMP",
    "paper_bump_road",
    "load_road_csv",
]

N0: float = 0.1
"""Reference spatial frequency of ISO 8608, n_0 [1/m]."""

N00: float = 0.011
"""Spatial cut-off frequency of the road filter, n_00 [1/m] (the paper's f_0)."""

ISO8608_CLASSES: Mapping[str, float] = types.MappingProxyType(
    {
        "A": 16e-6,
        "B": 64e-6,
        "C": 256e-6,
        "D": 1024e-6,
        "E": 4096e-6,
        "F": 16384e-6,
        "G": 65536e-6,
        "H": 262144e-6,
    }
)
"""Geometric-mean displacement PSD G_d(n_0) of each ISO 8608 class [m^3] (read-only)."""

TRACK_MODES: tuple[str, ...] = ("independent", "coherent", "partial")
"""Allowed left/right track relations of a random road."""

# Padding of the partial-coherence FFT filter, in decay lengths 1/(2 pi n_c) of its kernel:
# exp(-10) ~ 5e-5 of the wrap-around of the circular convolution reaches the kept part.
_PAD_DECAY_LENGTHS = 10.0


# ---------------------------------------------------------------------------------------
# validation helpers
# ---------------------------------------------------------------------------------------
def _seed(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise ParameterError(f"seed must be an integer >= 0, got {value!r}")
    return int(value)


def _road_class(name: Any) -> float:
    if not isinstance(name, str) or name not in ISO8608_CLASSES:
        raise ParameterError(
            f"road_class must be one of {', '.join(ISO8608_CLASSES)}, got {name!r}"
        )
    return ISO8608_CLASSES[name]


def _time_grid(duration: float, dt: float) -> NDArray[np.float64]:
    """Uniform grid ``k dt`` for ``k = 0 .. floor(duration/dt)`` (at least two samples)."""
    if dt > duration:
        raise ParameterError(
            f"dt must be <= duration ({duration!r} s) so that the road has two samples, "
            f"got {dt!r} s"
        )
    # The 1e-9 guards against duration/dt = 999.9999999 for a nominal integer ratio.
    n = int(math.floor(duration / dt + 1e-9)) + 1
    return np.arange(n, dtype=float) * dt


# ---------------------------------------------------------------------------------------
# ISO 8608 classes and spectra
# ---------------------------------------------------------------------------------------
def iso8608_class_bounds(name: str) -> tuple[float, float]:
    """Lower and upper bound of an ISO 8608 class, G_d(n_0) in m^3.

    The bounds are the log-scale midpoints between neighbouring class means, i.e. half
    and twice the class mean (class C: 128e-6 .. 512e-6 m^3).  As in ISO 8608, class A
    has no lower limit (returned as 0.0) and class H no upper limit (returned as ``inf``).

    Parameters
    ----------
    name : str
        Class letter, ``"A"`` .. ``"H"``.

    Returns
    -------
    (low, high) : tuple of float
        Bounds of G_d(n_0) [m^3].
    """
    g = _road_class(name)
    low = 0.0 if name == "A" else g / 2.0
    high = math.inf if name == "H" else 2.0 * g
    return low, high


def iso8608_psd(n: ArrayLike, road_class: str, *, n0: float = N0) -> NDArray[np.float64]:
    """ISO 8608 one-sided displacement PSD of a class, ``G_d(n) = G_d(n0) (n/n0)^-2``.

    Parameters
    ----------
    n : array_like
        Spatial frequency [1/m], > 0.
    road_class : str
        ISO 8608 class, ``"A"`` .. ``"H"``.
    n0 : float
        Reference spatial frequency [1/m].

    Returns
    -------
    numpy.ndarray
        G_d(n) [m^3].
    """
    g = _road_class(road_class)
    n0 = positive("", "n0", n0, unit="1/m")
    n = np.asarray(n, dtype=float)
    if not np.all(np.isfinite(n)) or np.any(n <= 0):
        raise ParameterError("n must hold finite spatial frequencies > 0 1/m")
    return g * (n / n0) ** -2


def road_psd(
    n: ArrayLike, road_class: str, *, n0: float = N0, n00: float = N00
) -> NDArray[np.float64]:
    """One-sided displacement PSD of the road that :func:`iso8608_road` generates.

    .. math:: G_d(n) = G_d(n_0)\\,\\frac{n_0^2 + n_{00}^2}{n^2 + n_{00}^2}

    It equals the class value at ``n0`` exactly and follows the ISO slope -2 for
    ``n >> n00``, with a level ``1 + (n00/n0)^2`` (1.2 % for the defaults) above the ISO
    line away from ``n0``.

    Parameters
    ----------
    n : array_like
        Spatial frequency [1/m], >= 0.
    road_class : str
        ISO 8608 class, ``"A"`` .. ``"H"``.
    n0, n00 : float
        Reference and cut-off spatial frequency [1/m].

    Returns
    -------
    numpy.ndarray
        G_d(n) [m^3].
    """
    g = _road_class(road_class)
    n0 = positive("", "n0", n0, unit="1/m")
    n00 = positive("", "n00", n00, unit="1/m")
    n = np.asarray(n, dtype=float)
    if not np.all(np.isfinite(n)) or np.any(n < 0):
        raise ParameterError("n must hold finite spatial frequencies >= 0 1/m")
    return g * (n0**2 + n00**2) / (n**2 + n00**2)


def ou_coefficients(
    g_n0: float, speed: float, *, n0: float = N0, n00: float = N00
) -> tuple[float, float]:
    """Drift and noise gain of the road filter ``q' = -a q + b w(t)``, matched to ISO 8608.

    docs/theory/equations.md §3 gives ``q' = -2 pi n00 v q + 2 pi n0 sqrt(G_q(n0) v) w(t)``.
    With ``w`` white noise of unit intensity, ``E[w(t) w(s)] = delta(t - s)``, its two-sided PSD in
    Hz is 1 and the two-sided PSD of ``q`` over temporal frequency ``f`` is
    ``S_q(f) = b^2 / (a^2 + (2 pi f)^2)``.  The one-sided PSD is twice that, and a temporal
    PSD becomes a spatial one through ``f = n v``, ``G_d(n) = v G_q(f)``:

    .. math::

        G_d(n) = \\frac{2 v b^2}{a^2 + (2\\pi n v)^2}
               = \\frac{2 v b^2}{(2\\pi v)^2 (n_{00}^2 + n^2)} .

    With ``a = 2 pi n00 v`` and the paper's ``b = 2 pi n0 sqrt(G v)`` this is
    ``2 G n0^2 / (n^2 + n00^2)``: twice the ISO one-sided PSD.  ehas halves the intensity
    and also absorbs the cut-off factor so that ``G_d(n0)`` equals the class value exactly:

    .. math:: a = 2\\pi n_{00} v, \\qquad
              b = 2\\pi \\sqrt{\\tfrac{1}{2}(n_0^2 + n_{00}^2)\\, G_d(n_0)\\, v} ,

    which gives :func:`road_psd`.  The stationary variance is
    ``b^2 / (2 a) = pi G_d(n0) (n0^2 + n00^2) / (2 n00)`` [m^2], independent of speed.

    Parameters
    ----------
    g_n0 : float
        Displacement PSD at ``n0`` [m^3], > 0.
    speed : float
        Forward speed [m/s], > 0.
    n0, n00 : float
        Reference and cut-off spatial frequency [1/m], > 0.

    Returns
    -------
    (a, b) : tuple of float
        Drift rate ``a`` [1/s] and noise gain ``b`` [m/sqrt(s)].
    """
    g_n0 = positive("", "g_n0", g_n0, unit="m^3")
    speed = positive("", "speed", speed, unit="m/s")
    n0 = positive("", "n0", n0, unit="1/m")
    n00 = positive("", "n00", n00, unit="1/m")
    a = 2.0 * math.pi * n00 * speed
    b = 2.0 * math.pi * math.sqrt(0.5 * (n0**2 + n00**2) * g_n0 * speed)
    return a, b


def _ou_track(
    rng: np.random.Generator, n: int, a: float, b: float, dt: float
) -> NDArray[np.float64]:
    """Stationary Ornstein-Uhlenbeck samples, discretised exactly over each step.

    ``x_0 ~ N(0, b^2/(2a))`` and ``x_{k+1} = e^{-a dt} x_k + sigma_d xi_k`` with the exact
    discrete variance ``sigma_d^2 = b^2 (1 - e^{-2 a dt}) / (2 a)``.
    """
    phi = math.exp(-a * dt)
    var_stat = b * b / (2.0 * a)
    sigma_d = math.sqrt(var_stat * -math.expm1(-2.0 * a * dt))
    drive = rng.standard_normal(n)
    drive[0] *= math.sqrt(var_stat)
    drive[1:] *= sigma_d
    from scipy.signal import lfilter  # imported on use: ~1 s, random roads only

    return lfilter([1.0], [1.0, -phi], drive)


# ---------------------------------------------------------------------------------------
# road profile container
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class RoadProfile:
    """Road heights under the four wheels on a time grid.

    Arrays are stored as read-only float copies.
    """

    time: NDArray[np.float64]
    """Sample times, shape (n,), strictly increasing, n >= 2 [s]."""
    heights: NDArray[np.float64]
    """Road height under each wheel, shape (n, 4), corner order FL, FR, RL, RR [m]."""
    speed: float
    """Constant forward speed of the vehicle [m/s], > 0."""
    description: str = ""
    """Human-readable origin of the profile."""

    def __post_init__(self) -> None:
        time = np.array(self.time, dtype=float)
        heights = np.array(self.heights, dtype=float)
        if time.ndim != 1 or time.size < 2:
            raise ParameterError(
                f"time must be a 1-D array of at least 2 samples, got shape {time.shape}"
            )
        if not np.all(np.isfinite(time)):
            bad = int(np.flatnonzero(~np.isfinite(time))[0])
            raise ParameterError(f"time must be finite, got {shown(time[bad])} at index {bad}")
        steps = np.diff(time)
        if np.any(steps <= 0):
            bad = int(np.flatnonzero(steps <= 0)[0]) + 1
            raise ParameterError(
                f"time must be strictly increasing, got {shown(time[bad])} s at index {bad} "
                f"after {shown(time[bad - 1])} s"
            )
        if heights.shape != (time.size, 4):
            raise ParameterError(
                f"heights must have shape ({time.size}, 4) (samples x corners FL, FR, RL, RR), "
                f"got {heights.shape}"
            )
        if not np.all(np.isfinite(heights)):
            k, c = (int(i) for i in np.argwhere(~np.isfinite(heights))[0])
            raise ParameterError(
                f"heights must be finite, got {shown(heights[k, c])} at sample {k}, corner {c + 1}"
            )
        speed = positive("", "speed", self.speed, unit="m/s")
        if not isinstance(self.description, str):
            raise ParameterError(
                f"description must be a str, got {type(self.description).__name__}"
            )
        time.setflags(write=False)
        heights.setflags(write=False)
        object.__setattr__(self, "time", time)
        object.__setattr__(self, "heights", heights)
        object.__setattr__(self, "speed", speed)

    @property
    def duration(self) -> float:
        """Time span ``time[-1] - time[0]`` [s]."""
        return float(self.time[-1] - self.time[0])

    def _check_t(self, t: ArrayLike) -> NDArray[np.float64]:
        t = np.asarray(t, dtype=float)
        if not np.all(np.isfinite(t)):
            raise ParameterError("t must be finite [s], got a non-finite time")
        return t

    def at(self, t: ArrayLike) -> NDArray[np.float64]:
        """Road heights at times ``t`` by linear interpolation.

        Outside ``[time[0], time[-1]]`` the end values are held.

        Parameters
        ----------
        t : array_like
            Time(s) [s], any shape, finite.

        Returns
        -------
        numpy.ndarray
            Heights [m], shape ``t.shape + (4,)``.
        """
        t = self._check_t(t)
        flat = t.ravel()
        out = np.empty((flat.size, 4))
        for c in range(4):
            out[:, c] = np.interp(flat, self.time, self.heights[:, c])
        return out.reshape(t.shape + (4,))

    def rate(self, t: ArrayLike) -> NDArray[np.float64]:
        """Time derivative of the interpolant of :meth:`at` [m/s].

        Piecewise constant: on ``[time[k], time[k+1])`` it is the slope of that segment;
        it is zero outside the sampled span, where :meth:`at` holds the end values.

        Parameters
        ----------
        t : array_like
            Time(s) [s], any shape, finite.

        Returns
        -------
        numpy.ndarray
            Height rates [m/s], shape ``t.shape + (4,)``.
        """
        t = self._check_t(t)
        flat = t.ravel()
        slopes = np.diff(self.heights, axis=0) / np.diff(self.time)[:, None]
        k = np.clip(np.searchsorted(self.time, flat, side="right") - 1, 0, self.time.size - 2)
        out = slopes[k]
        outside = (flat < self.time[0]) | (flat >= self.time[-1])
        out[outside] = 0.0
        return out.reshape(t.shape + (4,))

    def save_csv(self, path: str | Path) -> None:
        """Write the front-axle tracks as a CSV that :func:`load_road_csv` reads back.

        Columns ``distance_m, left_m, right_m``: the distance ``v (t - time[0])`` travelled
        by the front axle and the heights under wheels 1 (left) and 2 (right).  The rear
        wheels are not written; on loading they are rebuilt from the same tracks.

        Parameters
        ----------
        path : str or pathlib.Path
            File to write (overwritten).
        """
        distance = self.speed * (self.time - self.time[0])
        with open(path, "w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh)
            writer.writerow(["distance_m", "left_m", "right_m"])
            for x, hl, hr in zip(distance, self.heights[:, 0], self.heights[:, 1], strict=True):
                writer.writerow([repr(float(x)), repr(float(hl)), repr(float(hr))])


# ---------------------------------------------------------------------------------------
# ISO 8608 random road
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Iso8608Road:
    """Settings of an ISO 8608 random road (docs/theory/equations.md §3)."""

    road_class: str = "C"
    """ISO 8608 class, "A" .. "H"; sets G_d(n0) from ISO8608_CLASSES."""
    speed: float = 20.0
    """Constant forward speed [m/s], > 0."""
    duration: float = 10.0
    """Length of the record [s], > 0."""
    seed: int = 0
    """Seed of numpy.random.default_rng, integer >= 0."""
    coherence: str = "independent"
    """Left/right relation: "independent" realisations, "coherent" (identical tracks) or
    "partial" (coherence n_c^2/(n_c^2 + n^2))."""
    coherence_cutoff: float = 0.01
    """n_c of the partial-coherence model [1/m], > 0; used only for "partial"."""
    cutoff: float = N00
    """Spatial cut-off n00 of the road filter [1/m], > 0."""
    n0: float = N0
    """Reference spatial frequency n0 [1/m], > 0."""

    def __post_init__(self) -> None:
        _road_class(self.road_class)
        positive("", "speed", self.speed, unit="m/s")
        positive("", "duration", self.duration, unit="s")
        _seed(self.seed)
        if self.coherence not in TRACK_MODES:
            raise ParameterError(
                f"coherence must be one of {', '.join(TRACK_MODES)}, got {self.coherence!r}"
            )
        positive("", "coherence_cutoff", self.coherence_cutoff, unit="1/m")
        positive("", "cutoff", self.cutoff, unit="1/m")
        positive("", "n0", self.n0, unit="1/m")

    def generate(self, dt: float, wheelbase: float) -> RoadProfile:
        """Sample the road under the four wheels.

        The filter ``q' = -a q + b w`` of :func:`ou_coefficients` is sampled exactly
        (Ornstein-Uhlenbeck step per sample) and started in its stationary distribution,
        so the heights at ``t = 0`` are random with the stationary variance.  Each track is
        generated ``D = round(wheelbase / (speed dt))`` samples longer than the record, so
        that the rear wheels, which see the track delayed by ``D`` samples, have road from
        ``t = 0``.

        Left and right tracks:

        - ``"independent"``: two independent realisations from the same generator.
        - ``"coherent"``: one realisation used for both tracks.
        - ``"partial"``: three independent realisations C, I_L, I_R are mixed in the
          spatial-frequency domain by FFT filtering,
          ``L = c(n) C + s(n) I_L``, ``R = c(n) C + s(n) I_R``, with the real, zero-phase
          weights ``c(n)^2 = gamma(n) = n_c / sqrt(n_c^2 + n^2)`` and
          ``s(n)^2 = 1 - c(n)^2``.  Then ``|S_LR|^2 / (S_L S_R) = c^4 = gamma^2`` and each
          marginal PSD is ``(c^2 + s^2) G_d = G_d``.  FFT filtering rather than a causal
          filter: ``c(n)`` is irrational, so no finite-order filter realises it, and a
          causal (rational) filter would add a phase between the tracks, i.e. a spurious
          lag, whereas the cross-spectrum of a real road is real.  The tracks are padded
          by ten decay lengths ``1/(2 pi n_c)`` at each end before filtering, to keep the
          wrap-around of the circular convolution out of the record.

        Parameters
        ----------
        dt : float
            Sample step [s], > 0 and <= duration.
        wheelbase : float
            Distance between the axles, a + b [m], > 0.

        Returns
        -------
        RoadProfile
        """
        dt = positive("", "dt", dt, unit="s")
        wheelbase = positive("", "wheelbase", wheelbase, unit="m")
        time = _time_grid(float(self.duration), dt)
        n = time.size
        v = float(self.speed)
        delay = int(round(wheelbase / (v * dt)))
        a, b = ou_coefficients(
            ISO8608_CLASSES[self.road_class], v, n0=float(self.n0), n00=float(self.cutoff)
        )
        rng = np.random.default_rng(self.seed)
        m = n + delay
        if self.coherence == "coherent":
            left = _ou_track(rng, m, a, b, dt)
            right = left
        elif self.coherence == "independent":
            left = _ou_track(rng, m, a, b, dt)
            right = _ou_track(rng, m, a, b, dt)
        else:
            n_c = float(self.coherence_cutoff)
            pad = int(math.ceil(_PAD_DECAY_LENGTHS / (2.0 * math.pi * n_c) / (v * dt)))
            total = m + 2 * pad
            common, ind_l, ind_r = (_ou_track(rng, total, a, b, dt) for _ in range(3))
            nfreq = np.fft.rfftfreq(total, dt) / v
            c = (n_c**2 / (n_c**2 + nfreq**2)) ** 0.25
            s = np.sqrt(1.0 - c**2)
            fc = c * np.fft.rfft(common)
            left = np.fft.irfft(fc + s * np.fft.rfft(ind_l), total)[pad : pad + m]
            right = np.fft.irfft(fc + s * np.fft.rfft(ind_r), total)[pad : pad + m]
        heights = np.column_stack(
            (left[delay:], right[delay:], left[:n], right[:n])
        )
        desc = (
            f"ISO 8608 class {self.road_class} road at {v:g} m/s, {self.coherence} tracks"
            + (f" (n_c = {self.coherence_cutoff:g} 1/m)" if self.coherence == "partial" else "")
            + f", seed {self.seed}, wheelbase {wheelbase:g} m"
        )
        return RoadProfile(time=time, heights=heights, speed=v, description=desc)


def iso8608_road(
    road_class: str,
    speed: float,
    duration: float,
    dt: float,
    wheelbase: float,
    *,
    seed: int = 0,
    track: str = "independent",
    n_c: float = 0.01,
) -> RoadProfile:
    """ISO 8608 random road under the four wheels.

    Shorthand for ``Iso8608Road(road_class, speed, duration, seed, track, n_c)
    .generate(dt, wheelbase)``; see :meth:`Iso8608Road.generate` and
    :func:`ou_coefficients` for the model and the intensity convention (the one-sided
    displacement PSD equals the class value ``G_d(n0)`` at ``n0 = 0.1 1/m``).

    Parameters
    ----------
    road_class : str
        ISO 8608 class, "A" .. "H".
    speed : float
        Forward speed [m/s], > 0.
    duration : float
        Record length [s], > 0.
    dt : float
        Sample step [s], > 0 and <= duration.
    wheelbase : float
        Axle distance a + b [m], > 0.
    seed : int
        Seed of ``numpy.random.default_rng``.
    track : str
        "independent", "coherent" or "partial".
    n_c : float
        Coherence cut-off of "partial" [1/m].

    Returns
    -------
    RoadProfile
    """
    settings = Iso8608Road(
        road_class=road_class,
        speed=speed,
        duration=duration,
        seed=seed,
        coherence=track,
        coherence_cutoff=n_c,
    )
    return settings.generate(dt, wheelbase)


# ---------------------------------------------------------------------------------------
# bump test
# ---------------------------------------------------------------------------------------
def _triangle(x: NDArray[np.float64], start: float, height: float, length: float) -> NDArray:
    """Triangular bump beginning at ``start``: up over length/2, down over length/2."""
    half = 0.5 * length
    return height * np.clip(1.0 - np.abs(x - (start + half)) / half, 0.0, None)


@dataclass(frozen=True)
class BumpTest:
    """Settings of the bump test (docs/theory/equations.md §3): one triangular bump per track."""

    height: float = 0.03
    """Bump height [m], >= 0."""
    length: float = 0.5
    """Bump length along the road [m], > 0; it rises over length/2 and falls over length/2."""
    speed: float = 20.0 / 3.6
    """Crossing speed [m/s], > 0 (default 20 km/h)."""
    start_distance: float = 2.0
    """Distance from the front axle at t = 0 to the start of the left-track bump [m], >= 0."""
    stagger: bool = True
    """Place the right-track bump one wheelbase after the left one (else side by side)."""
    duration: float = 4.0
    """Record length [s], > 0."""
    right_height: float | None = None
    """Height of the right-track bump [m], >= 0; None: ``height`` (both tracks alike)."""
    right_offset: float | None = None
    """Distance from the left-track bump to the right-track one along the road [m] (may be
    negative: the right bump first); None: one wheelbase if ``stagger`` else 0."""

    def __post_init__(self) -> None:
        if self.right_height is not None:
            non_negative("", "right_height", self.right_height, unit="m")
        if self.right_offset is not None:
            try:
                ok = math.isfinite(float(self.right_offset))
            except (TypeError, ValueError):
                ok = False
            if not ok or isinstance(self.right_offset, bool):
                raise ParameterError(f"right_offset must be a finite distance in m or None, "
                                     f"got {self.right_offset!r}")
        non_negative("", "height", self.height, unit="m")
        positive("", "length", self.length, unit="m")
        positive("", "speed", self.speed, unit="m/s")
        non_negative("", "start_distance", self.start_distance, unit="m")
        if not isinstance(self.stagger, bool | np.bool_):
            raise ParameterError(f"stagger must be True or False, got {self.stagger!r}")
        positive("", "duration", self.duration, unit="s")

    def generate(self, dt: float, wheelbase: float) -> RoadProfile:
        """Sample the bump road under the four wheels.

        The left bump starts at ``start_distance``; the right bump at
        ``start_distance + wheelbase`` if ``stagger`` else at ``start_distance``.  Heights
        are evaluated exactly at each wheel position (front ``v t``, rear ``v t - L``), so
        the rear delay is exact, not rounded to a sample.

        Parameters
        ----------
        dt : float
            Sample step [s], > 0 and <= duration.
        wheelbase : float
            Axle distance a + b [m], > 0.

        Returns
        -------
        RoadProfile
        """
        dt = positive("", "dt", dt, unit="s")
        wheelbase = positive("", "wheelbase", wheelbase, unit="m")
        time = _time_grid(float(self.duration), dt)
        v = float(self.speed)
        h, ln = float(self.height), float(self.length)
        h_right = h if self.right_height is None else float(self.right_height)
        x_left = float(self.start_distance)
        if self.right_offset is not None:
            x_right = x_left + float(self.right_offset)
        else:
            x_right = x_left + wheelbase if self.stagger else x_left
        front = v * time
        rear = front - wheelbase
        heights = np.column_stack(
            (
                _triangle(front, x_left, h, ln),
                _triangle(front, x_right, h_right, ln),
                _triangle(rear, x_left, h, ln),
                _triangle(rear, x_right, h_right, ln),
            )
        )
        size = f"{h:g} m" if h_right == h else f"{h:g} m (left) / {h_right:g} m (right)"
        desc = (
            f"triangular bump {size} x {ln:g} m at {v:g} m/s, left at {x_left:g} m, "
            f"right at {x_right:g} m, wheelbase {wheelbase:g} m"
        )
        return RoadProfile(time=time, heights=heights, speed=v, description=desc)


def bump_road(
    speed: float,
    duration: float,
    dt: float,
    wheelbase: float,
    *,
    height: float = 0.03,
    length: float = 0.5,
    start_distance: float = 2.0,
    stagger: bool = True,
) -> RoadProfile:
    """Triangular-bump road under the four wheels; see :class:`BumpTest`.

    Parameters
    ----------
    speed : float
        Crossing speed [m/s], > 0.
    duration : float
        Record length [s], > 0.
    dt : float
        Sample step [s], > 0 and <= duration.
    wheelbase : float
        Axle distance a + b [m], > 0.
    height : float
        Bump height [m], >= 0.
    length : float
        Bump length [m], > 0.
    start_distance : float
        Front axle at t = 0 to the start of the left bump [m], >= 0.
    stagger : bool
        Right bump one wheelbase after the left one.

    Returns
    -------
    RoadProfile
    """
    settings = BumpTest(
        height=height,
        length=length,
        speed=speed,
        start_distance=start_distance,
        stagger=stagger,
        duration=duration,
    )
    return settings.generate(dt, wheelbase)


PAPER_BUMP = BumpTest(height=0.0131, right_height=0.0275, length=0.30, right_offset=0.0,
                      speed=20.0 / 3.6, start_distance=2.0, duration=3.0)
"""The ``bump-paper`` geometry: side-by-side triangular bumps 0.30 m long, 1.31 cm high on
the left track and 2.75 cm on the right, crossed at 20 km/h.  Fitted by
``benchmarks/fit_bump_paper.py`` so that the passive car's peak body accelerations match the
passive column of the seed paper's Table 4 (2.375 m/s², 2.759 rad/s², 2.090 rad/s²): the
simulator gives 2.285, 2.868 and 2.090 (−3.8, +4.0, 0.0 %).  The paper gives no geometry and
its vehicle test cannot pin one down: heave and pitch follow the mean of the two tracks'
heights, roll their difference, and length, speed and left/right timing trade against
height (``docs/design/rmpc-paper.md``).  ``speed`` and ``duration`` are replaced by the
caller's."""


def paper_bump_road(speed: float, duration: float, dt: float, wheelbase: float, *,
                    geometry: BumpTest = PAPER_BUMP) -> RoadProfile:
    """The ``bump-paper`` road (:data:`PAPER_BUMP`, or another two-track ``geometry``).

    Parameters
    ----------
    speed : float
        Crossing speed [m/s], > 0 (the fit used 20 km/h).
    duration : float
        Record length [s], > 0.
    dt : float
        Sample step [s].
    wheelbase : float
        Axle distance a + b [m].
    geometry : BumpTest
        Heights, length, offset and start; its speed and duration are replaced.

    Returns
    -------
    RoadProfile
    """
    if not isinstance(geometry, BumpTest):
        raise ParameterError(f"geometry must be a BumpTest, got {type(geometry).__name__}")
    settings = BumpTest(height=geometry.height, right_height=geometry.right_height,
                        length=geometry.length, right_offset=geometry.right_offset,
                        speed=speed, start_distance=geometry.start_distance,
                        stagger=geometry.stagger, duration=duration)
    return settings.generate(dt, wheelbase)


# ---------------------------------------------------------------------------------------
# measured profiles from CSV
# ---------------------------------------------------------------------------------------
_CSV_LAYOUTS = (("distance_m", "left_m", "right_m"), ("distance_m", "height_m"))


_DECIMAL = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?"
                      r"|[+-]?(?:nan|inf|infinity)", re.IGNORECASE)
"""A CSV number: plain ASCII decimal (``1_0``, ``١٠``, ``0x10`` are not numbers; NaN and
infinity are matched here so that they are refused as not finite)."""


def _read_csv(path: Path) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray]:
    if not path.is_file():
        raise ParameterError(f"road CSV file {str(path)!r} does not exist or is not a file")
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            reader = csv.reader(fh)
            rows: list[tuple[int, list[str]]] = []
            first_line = 1  # the file line a row starts on: a quoted cell may span lines
            for row in reader:
                rows.append((first_line, row))
                first_line = reader.line_num + 1
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ParameterError(f"road CSV file {str(path)!r} cannot be read: {exc}") from exc
    # Keep line numbers (1-based); skip blank lines and lines starting with '#'.
    numbered = [
        (line, [cell.strip() for cell in row])
        for line, row in rows
        if row and any(cell.strip() for cell in row) and not row[0].lstrip().startswith("#")
    ]
    allowed = " or ".join(", ".join(layout) for layout in _CSV_LAYOUTS)
    if not numbered:
        raise ParameterError(f"{path}: empty file, expected a header {allowed}")
    header_line, header = numbered[0]
    names = tuple(name.lower() for name in header)
    if names not in _CSV_LAYOUTS:
        raise ParameterError(
            f"{path}: line {header_line}: header {', '.join(header)!r} is not allowed; "
            f"expected the header {allowed}"
        )
    data = numbered[1:]
    if len(data) < 2:
        raise ParameterError(
            f"{path}: {len(data)} data row(s), at least 2 are needed to interpolate"
        )
    values = np.empty((len(data), len(names)))
    for r, (line, row) in enumerate(data):
        if len(row) != len(names):
            raise ParameterError(
                f"{path}: line {line}: {len(row)} cells, the header has {len(names)}"
            )
        for c, cell in enumerate(row):
            try:
                if not _DECIMAL.fullmatch(cell):
                    raise ValueError(cell)
                val = float(cell)
            except ValueError:
                raise ParameterError(
                    f"{path}: line {line}, column {c + 1} ({names[c]}): {cell!r} is not a number"
                ) from None
            if not math.isfinite(val):
                raise ParameterError(
                    f"{path}: line {line}, column {c + 1} ({names[c]}): {cell!r} is not "
                    f"finite; NaN and infinity are not allowed"
                )
            values[r, c] = val
    distance = values[:, 0]
    steps = np.diff(distance)
    if np.any(steps <= 0):
        r = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise ParameterError(
            f"{path}: line {data[r][0]}, column 1 (distance_m): {shown(distance[r])} m follows "
            f"{shown(distance[r - 1])} m; the distance must be strictly increasing"
        )
    left = values[:, 1]
    right = values[:, 2] if len(names) == 3 else values[:, 1]
    return distance, left, right


def load_road_csv(
    path: str | Path, speed: float, duration: float, dt: float, wheelbase: float
) -> RoadProfile:
    """Measured road profile from a CSV file, resampled under the four wheels.

    The file has a header and one row per sample: either ``distance_m, left_m, right_m``
    (one height per track) or ``distance_m, height_m`` (the same height for both tracks).
    Distances [m] are measured from the front axle at ``t = 0`` and must be strictly
    increasing; heights are in m.  Header names are case-insensitive, cells may be padded
    with spaces, a UTF-8 byte-order mark is accepted, and blank lines and lines starting
    with ``#`` are skipped.

    The car moves at constant ``speed``: the front wheels are at ``x = v t``, the rear
    wheels at ``x = v t - wheelbase``, and the heights are linearly interpolated in
    distance.  Before the first and after the last sample the end heights are held, so a
    rear wheel that starts behind the first sample sees the first height.

    Parameters
    ----------
    path : str or pathlib.Path
        CSV file.
    speed : float
        Forward speed [m/s], > 0.
    duration : float
        Record length [s], > 0.
    dt : float
        Sample step [s], > 0 and <= duration.
    wheelbase : float
        Axle distance a + b [m], > 0.

    Returns
    -------
    RoadProfile

    Raises
    ------
    ParameterError
        For a missing file, a missing or unknown header, a non-numeric or non-finite cell,
        a distance column that is not strictly increasing, or fewer than two data rows; the
        message names the file, the line and column and the value.
    """
    path = Path(path)
    speed = positive("", "speed", speed, unit="m/s")
    duration = positive("", "duration", duration, unit="s")
    dt = positive("", "dt", dt, unit="s")
    wheelbase = positive("", "wheelbase", wheelbase, unit="m")
    distance, left, right = _read_csv(path)
    time = _time_grid(duration, dt)
    front = speed * time
    rear = front - wheelbase
    heights = np.column_stack(
        (
            np.interp(front, distance, left),
            np.interp(front, distance, right),
            np.interp(rear, distance, left),
            np.interp(rear, distance, right),
        )
    )
    desc = f"measured profile {path.name} at {speed:g} m/s, wheelbase {wheelbase:g} m"
    return RoadProfile(time=time, heights=heights, speed=speed, description=desc)
