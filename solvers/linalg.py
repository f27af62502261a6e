r"""Linear algebra of sampled linear systems, written once for every layer.

- :func:`zoh`: exact zero-order-hold discretisation of :math:`\dot x = A x + B u`;
- :func:`van_loan`: the same, together with the exact sampled quadratic cost (Van Loan 1978);
- :func:`lqr` (continuous, CARE) and :func:`dlqr` (discrete, DARE), both with a cross term;
- :func:`continuous_lyapunov` and :func:`discrete_lyapunov`, in the stability convention.

Every solver is ``scipy.linalg``'s; these functions fix one convention for each, check the
result (a stabilising gain, a finite solution) and raise :class:`~ehas.errors.DesignError`
with what failed.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.linalg as sla

from ehas.errors import DesignError, ParameterError
from ehas.validation import positive

__all__ = [
    "zoh",
    "van_loan",
    "lqr",
    "dlqr",
    "continuous_lyapunov",
    "discrete_lyapunov",
]


def _square(name: str, a: object) -> np.ndarray:
    m = np.asarray(a, dtype=float)
    if m.ndim != 2 or m.shape[0] != m.shape[1] or not np.all(np.isfinite(m)):
        raise ParameterError(f"{name}: got shape {m.shape}; allowed: a finite square matrix")
    return m


def _rows(name: str, b: object, n: int) -> np.ndarray:
    m = np.asarray(b, dtype=float)
    if m.ndim != 2 or m.shape[0] != n or not np.all(np.isfinite(m)):
        raise ParameterError(f"{name}: got shape {m.shape}; allowed: a finite ({n}, m) matrix")
    return m


def zoh(A: object, B: object, dt: float) -> tuple[np.ndarray, np.ndarray]:
    r"""Exact zero-order-hold discretisation of :math:`\dot x = A x + B u`.

    .. math::

        \exp\left(\begin{bmatrix} A & B \\ 0 & 0 \end{bmatrix} dt\right)
        = \begin{bmatrix} A_d & B_d \\ 0 & I \end{bmatrix},\qquad
        A_d = e^{A\,dt},\; B_d = \int_0^{dt} e^{A s}\,ds\; B

    Several input groups (forces and road, say) are discretised together by stacking their
    columns in ``B`` and splitting ``B_d`` the same way.

    Parameters
    ----------
    A : (n, n) array_like
        State matrix [1/s].
    B : (n, m) array_like
        Input matrix (state units per input unit per s).
    dt : float
        Sample time [s], > 0.

    Returns
    -------
    Ad : (n, n) ndarray
    Bd : (n, m) ndarray
        With u held constant over each sample.
    """
    a = _square("A", A)
    n = a.shape[0]
    b = _rows("B", B, n)
    h = positive("", "dt", dt, unit="s")
    m = b.shape[1]
    big = np.zeros((n + m, n + m))
    big[:n, :n], big[:n, n:] = a, b
    e = sla.expm(big * h)
    return e[:n, :n].copy(), e[:n, n:].copy()


def van_loan(A: object, B: object, Q: object, R: object, S: object | None,
             dt: float) -> tuple[np.ndarray, ...]:
    r"""Exact ZOH discretisation of dynamics and of a quadratic cost (Van Loan 1978).

    With :math:`F = [A\;B;\,0\;0]` and :math:`W = [Q\;S;\,S^T\;R]`,

    .. math::

        \exp\left(\begin{bmatrix} -F^T & W \\ 0 & F \end{bmatrix} dt\right)
        = \begin{bmatrix} \cdot & \Phi^{-T} W_d \\ 0 & \Phi \end{bmatrix},\qquad
        W_d = \int_0^{dt} e^{F^T s} W e^{F s}\, ds,

    so :math:`\sum_k [x_k; u_k]^T W_d [x_k; u_k]` equals :math:`\int [x; u]^T W [x; u]\,dt`
    along the sampled-and-held trajectory.

    Returns
    -------
    Ad, Bd, Qd, Rd, Sd : ndarray
        The discrete model (as :func:`zoh`) and the blocks of the symmetric :math:`W_d`.
    """
    a = _square("A", A)
    n = a.shape[0]
    b = _rows("B", B, n)
    m = b.shape[1]
    q = np.asarray(Q, dtype=float)
    r = np.asarray(R, dtype=float)
    s = np.zeros((n, m)) if S is None else np.asarray(S, dtype=float)
    if q.shape != (n, n) or r.shape != (m, m) or s.shape != (n, m):
        raise ParameterError(f"Q, R, S: got shapes {q.shape}, {r.shape}, {s.shape}; allowed: "
                             f"({n}, {n}), ({m}, {m}), ({n}, {m})")
    h = positive("", "dt", dt, unit="s")
    f = np.zeros((n + m, n + m))
    f[:n, :n], f[:n, n:] = a, b
    w = np.block([[q, s], [s.T, r]])
    big = np.block([[-f.T, w], [np.zeros_like(f), f]])
    e = sla.expm(big * h)
    phi = e[n + m:, n + m:]
    wd = phi.T @ e[:n + m, n + m:]
    wd = 0.5 * (wd + wd.T)
    return phi[:n, :n], phi[:n, n:], wd[:n, :n], wd[n:, n:], wd[:n, n:]


def _arrays(A: object, B: object, Q: object, R: object,
            S: object | None) -> tuple[np.ndarray, ...]:
    a, b = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    q, r = np.asarray(Q, dtype=float), np.asarray(R, dtype=float)
    s = np.zeros_like(b) if S is None else np.asarray(S, dtype=float)
    return a, b, q, r, s


def _riccati(solver: Any, name: str, *args: np.ndarray) -> np.ndarray:
    a, b, q, r, s = args
    try:
        return solver(a, b, q, r, s=s)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"{name}: the Riccati equation has no stabilising "
                          f"solution ({exc})") from exc


def lqr(A: object, B: object, Q: object, R: object, S: object | None = None, *,
        name: str = "continuous LQR") -> tuple[np.ndarray, np.ndarray]:
    r"""Continuous infinite-horizon LQR with a cross term.

    Minimises :math:`\int x^TQx + 2x^TSu + u^TRu\,dt` subject to :math:`\dot x = Ax + Bu`:
    :math:`P` solves the CARE (``scipy.linalg.solve_continuous_are`` with ``s=S``) and
    :math:`K = R^{-1}(B^TP + S^T)`, :math:`u = -Kx`.

    Returns
    -------
    K : (m, n) ndarray
    P : (n, n) ndarray
        The cost-to-go :math:`x^TPx`.

    Raises
    ------
    DesignError
        If the CARE has no solution, or its gain does not make every eigenvalue of
        :math:`A - BK` have a negative real part (the message starts with ``name``).
    """
    a, b, q, r, s = _arrays(A, B, Q, R, S)
    p = _riccati(sla.solve_continuous_are, name, a, b, q, r, s)
    k = np.linalg.solve(r, b.T @ p + s.T)
    abscissa = (float(np.max(np.linalg.eigvals(a - b @ k).real)) if np.all(np.isfinite(k))
                else math.inf)
    if not abscissa < 0.0:
        raise DesignError(f"{name}: the Riccati equation has no stabilising solution "
                          f"(closed-loop spectral abscissa {abscissa:.6g}, must be < 0)")
    return k, p


def dlqr(Ad: object, Bd: object, Q: object, R: object, S: object | None = None, *,
         name: str = "discrete LQR") -> tuple[np.ndarray, np.ndarray]:
    r"""Discrete infinite-horizon LQR with a cross term.

    Minimises :math:`\sum_k x_k^TQx_k + 2x_k^TSu_k + u_k^TRu_k` subject to
    :math:`x_{k+1} = A_dx_k + B_du_k`: :math:`P` solves the DARE
    (``scipy.linalg.solve_discrete_are`` with ``s=S``) and

    .. math:: K = (R + B_d^TPB_d)^{-1}(B_d^TPA_d + S^T),\qquad u_k = -Kx_k.

    Returns
    -------
    K : (m, n) ndarray
    P : (n, n) ndarray
        Symmetric; the cost-to-go :math:`x^TPx`.

    Raises
    ------
    DesignError
        If the DARE has no solution, or its gain does not make the spectral radius of
        :math:`A_d - B_dK` smaller than 1 (the message starts with ``name``).
    """
    a, b, q, r, s = _arrays(Ad, Bd, Q, R, S)
    p = _riccati(sla.solve_discrete_are, name, a, b, q, r, s)
    p = 0.5 * (p + p.T)
    k = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a + s.T)
    radius = (float(np.max(np.abs(np.linalg.eigvals(a - b @ k)))) if np.all(np.isfinite(k))
              else math.inf)
    if not radius < 1.0:
        raise DesignError(f"{name}: the Riccati equation has no stabilising solution "
                          f"(closed-loop spectral radius {radius:.6g}, must be < 1)")
    return k, p


def continuous_lyapunov(A: object, Q: object) -> np.ndarray:
    r""":math:`P` of :math:`A^TP + PA = -Q` (for Hurwitz A and Q ≻ 0, P ≻ 0).

    For the covariance form :math:`A\Sigma + \Sigma A^T + GG^T = 0`, pass ``A.T`` and
    :math:`GG^T`.
    """
    a = _square("A", A)
    q = np.asarray(Q, dtype=float)
    p = sla.solve_continuous_lyapunov(a.T, -q)
    return 0.5 * (p + p.T)


def discrete_lyapunov(A: object, Q: object) -> np.ndarray:
    r""":math:`P` of :math:`A^TPA - P = -Q` (for Schur-stable A and Q ≻ 0, P ≻ 0)."""
    a = _square("A", A)
    q = np.asarray(Q, dtype=float)
    p = sla.solve_discrete_lyapunov(a.T, q)
    return 0.5 * (p + p.T)
