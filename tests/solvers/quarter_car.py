"""The quarter-car test system shared by the MPC tests (built by hand, not by ehas)."""

from __future__ import annotations

import numpy as np

MS, MU, K, C, KT = 375.0, 45.0, 14.0e3, 1.6e3, 240.0e3
G = 9.81


def quarter_car() -> dict[str, np.ndarray]:
    """Quarter car, x = [z_s, z_u, ż_s, ż_u]; u pushes the body up and the wheel down."""
    A = np.array(
        [
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [-K / MS, K / MS, -C / MS, C / MS],
            [K / MU, -(K + KT) / MU, C / MU, -C / MU],
        ]
    )
    B = np.array([[0.0], [0.0], [1.0 / MS], [-1.0 / MU]])
    E = np.array([[0.0], [0.0], [0.0], [KT / MU]])
    # z = [body acceleration, stroke, tyre deflection]
    C_z = np.vstack([A[2], [1.0, -1.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
    D_zu = np.vstack([B[2], [0.0], [0.0]])
    D_zq = np.array([[0.0], [0.0], [-1.0]])
    # c = [stroke, dynamic tyre load]
    C_c = np.array([[1.0, -1.0, 0.0, 0.0], [0.0, KT, 0.0, 0.0]])
    D_cq = np.array([[0.0], [-KT]])
    c_max = np.array([0.08, (MS + MU) * G])
    return dict(A=A, B=B, E=E, C_z=C_z, D_zu=D_zu, D_zq=D_zq, C_c=C_c, D_cq=D_cq, c_max=c_max)
