"""Stability of the classical RK4 step on a linear(ised) system.

RK4 applied to ``xdot = λ x`` with step ``h`` multiplies ``x`` by
``R(z) = 1 + z + z²/2 + z³/6 + z⁴/24`` with ``z = λ h``; the step is stable where
``|R(z)| <= 1``.  On the negative real axis this holds for ``|z| <= 2.785`` (the root of
``R(z) = -1`` near -2.7853).  :func:`rk4_max_step` gives, for a set of eigenvalues, the
largest step for which every *decaying* mode (``Re λ < 0``) stays decaying under RK4; a
mode that grows in the continuous system (``Re λ >= 0``) is a property of the plant, not
of the integrator, and is left out.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["RK4_REAL_AXIS_LIMIT", "rk4_amplification", "rk4_max_step"]

RK4_REAL_AXIS_LIMIT = 2.785293563405282
"""|λ h| limit of RK4 on the negative real axis (root of 1 + z + z²/2 + z³/6 + z⁴/24 = -1)."""


def rk4_amplification(z: ArrayLike) -> np.ndarray:
    """|R(z)| of RK4 at ``z = λ h`` (complex allowed)."""
    z = np.asarray(z, dtype=complex)
    return np.abs(1 + z + z ** 2 / 2 + z ** 3 / 6 + z ** 4 / 24)


def rk4_max_step(eigenvalues: ArrayLike, *, tol: float = 1e-9) -> tuple[float, complex | None]:
    """Largest RK4 step [s] for which every decaying mode is integrated stably.

    Parameters
    ----------
    eigenvalues : array_like
        Continuous-time eigenvalues λ [1/s] of the linearised plant.
    tol : float
        Allowed excess of |R| over 1 (rounding of the eigenvalues).

    Returns
    -------
    h_max : float
        The step [s] (``inf`` when no mode decays).
    limiting : complex or None
        The eigenvalue that sets it.
    """
    lam = np.asarray(eigenvalues, dtype=complex).reshape(-1)
    lam = lam[lam.real < 0]
    best, which = np.inf, None
    for value in lam:
        # |R(λ h)| <= 1 holds on [0, h*] for the RK4 region along a ray from the origin
        # (the region is star-shaped about 0 in the left half-plane); bisect for h*
        lo, hi = 0.0, 4.0 / abs(value)
        while rk4_amplification(value * hi) <= 1 + tol:
            hi *= 2
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if rk4_amplification(value * mid) <= 1 + tol:
                lo = mid
            else:
                hi = mid
        if lo < best:
            best, which = lo, complex(value)
    return float(best), which
